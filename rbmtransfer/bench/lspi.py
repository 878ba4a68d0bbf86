"""`rbmtransfer bench lspi`: the jitted LSPI against a plain NumPy LSPI of the same math.

Both solve the same LSTDQ systems (sample-count-normalised `A`, the same ridge, the same
stopping rule) on 10,000 random Cart-Pole transitions with the experiments' Cart-Pole basis
(`cartpole_basis`, 82 features per action, 3 actions). The NumPy reference is the textbook
dense form in float64: `A = Phi^T (Phi - gamma Phi') / N`, with the features computed once.
The JAX solve is float32 and uses the block-grouped product of `rbmtransfer.rl.lspi`, with
the default Cholesky factorisation (headline keys) and, single solve only, the QR one
(`qr_*` keys; its vmapped batch takes minutes to compile on CPU). Timings
are after compilation, the median of several repetitions, measured in the same run; the batch
figure is 32 independent sample sets solved as one vmapped call, divided by 32. The report
also gives the float32 LSTDQ weights' relative error against the float64 reference.
"""
from __future__ import annotations

import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime
from rbmtransfer.bench.timing import write_json
from rbmtransfer.rl.basis import CARTPOLE_CENTRES, CARTPOLE_SIGMA2, cartpole_basis, grid_centres
from rbmtransfer.rl.lspi import LSPIConfig, lspi, lstdq
from rbmtransfer.tasks import make, random_transitions

NUM_SAMPLES = 10_000
BATCH = 32


def numpy_rbf_features(s: np.ndarray, centres: np.ndarray, sigma2, constant: bool = True):
    """[n, d] states -> [n, k] float64 Gaussian RBF features (NumPy twin of `rbf_basis`)."""
    s = np.asarray(s, np.float64)
    centres = np.asarray(centres, np.float64)
    inv = 1.0 / (2.0 * np.broadcast_to(np.asarray(sigma2, np.float64), (centres.shape[1],)))
    rbf = np.exp(-(((s[:, None, :] - centres[None, :, :]) ** 2) * inv).sum(-1))
    return np.concatenate([np.ones((s.shape[0], 1)), rbf], axis=1) if constant else rbf


def numpy_lstdq(x_tm1, a_tm1, r_t, x_t, terminated_t, mask, weights_policy, num_actions,
                gamma, ridge):
    """Plain dense float64 LSTDQ on precomputed state features.

    Args:
        x_tm1: [n, k] phi(s_tm1).
        a_tm1: [n] int actions.
        r_t: [n] rewards.
        x_t: [n, k] phi(s_t).
        terminated_t: [n] bool.
        mask: [n] bool.
        weights_policy: [num_actions * k].
        num_actions: A.
        gamma: discount.
        ridge: diagonal term on the normalised A.

    Returns:
        [num_actions * k] float64 weights.
    """
    n, k = x_tm1.shape
    m = np.asarray(mask, np.float64)
    eye = np.eye(num_actions)
    phi = (eye[np.asarray(a_tm1)][:, :, None] * x_tm1[:, None, :]).reshape(n, -1)
    pi = np.argmax(x_t @ np.asarray(weights_policy, np.float64).reshape(num_actions, k).T, 1)
    phi_next = (eye[pi][:, :, None] * x_t[:, None, :]).reshape(n, -1)
    boot = (m * (1.0 - np.asarray(terminated_t, np.float64)))[:, None]
    big_n = max(m.sum(), 1.0)
    a_mat = (phi * m[:, None]).T @ (phi - gamma * boot * phi_next) / big_n
    b = (phi * m[:, None]).T @ np.asarray(r_t, np.float64) / big_n
    return np.linalg.solve(a_mat + ridge * np.eye(a_mat.shape[0]), b)


def numpy_lspi(x_tm1, a_tm1, r_t, x_t, terminated_t, mask, num_actions, config: LSPIConfig):
    """Plain NumPy LSPI (same stopping rule as `lspi`); returns (weights, iterations)."""
    w = np.zeros(num_actions * x_tm1.shape[1])
    for i in range(config.max_iterations):
        w_new = numpy_lstdq(x_tm1, a_tm1, r_t, x_t, terminated_t, mask, w, num_actions,
                            config.gamma, config.ridge)
        delta = np.linalg.norm(w_new - w)
        w = w_new
        if delta < config.epsilon:
            return w, i + 1
    return w, config.max_iterations


def _median_time(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


class _Reference(NamedTuple):
    """The float64 NumPy reference: its LSPI timing and the LSTDQ solve the JAX one is
    measured against (policy = the NumPy LSPI solution)."""
    solve_s: float
    iterations: int
    x_t: np.ndarray
    w_pol: np.ndarray
    w_ref: np.ndarray


def _numpy_reference(tr, num_actions: int, config: LSPIConfig, reps: int) -> _Reference:
    """Times the NumPy LSPI (features and solve, float64) on `tr` and solves its LSTDQ once
    more with the LSPI solution as the policy."""
    centres = grid_centres(CARTPOLE_CENTRES)
    np_tr = jax.tree.map(np.asarray, tr)
    mask = np.ones(np_tr.s_tm1.shape[0], bool)

    def numpy_solve():
        x_tm1 = numpy_rbf_features(np_tr.s_tm1, centres, CARTPOLE_SIGMA2)
        x_t = numpy_rbf_features(np_tr.s_t, centres, CARTPOLE_SIGMA2)
        return numpy_lspi(x_tm1, np_tr.a_tm1, np_tr.r_t, x_t, np_tr.terminated_t, mask,
                          num_actions, config)

    w_np, it_np = numpy_solve()
    numpy_s = _median_time(numpy_solve, reps)
    x_tm1 = numpy_rbf_features(np_tr.s_tm1, centres, CARTPOLE_SIGMA2)
    x_t = numpy_rbf_features(np_tr.s_t, centres, CARTPOLE_SIGMA2)
    w_pol = np.asarray(w_np)
    w_ref = numpy_lstdq(x_tm1, np_tr.a_tm1, np_tr.r_t, x_t, np_tr.terminated_t, mask, w_pol,
                        num_actions, config.gamma, config.ridge)
    return _Reference(numpy_s, it_np, x_t, w_pol, w_ref)


def _jax_figures(solver: str, tr, batched, basis, num_actions: int, config: LSPIConfig,
                 ref: _Reference, reps: int, batch: int) -> dict:
    """The jitted LSPI's figures with `solver` (keys prefixed `qr_` etc. unless it is the
    default solver): timings against the reference, compile times and LSTDQ accuracy."""
    num_samples = tr.s_tm1.shape[0]
    numpy_s = ref.solve_s
    cfg = config._replace(solver=solver)
    single = _runtime.jit(lambda t, cfg=cfg: lspi(t, basis, num_actions, cfg))
    many = _runtime.jit(jax.vmap(lambda t, cfg=cfg: lspi(t, basis, num_actions, cfg)))
    t0 = time.perf_counter()
    res = jax.block_until_ready(single(tr))
    compile_single = time.perf_counter() - t0
    jax_s = _median_time(lambda: jax.block_until_ready(single(tr)), reps)
    if solver == config.solver:
        t0 = time.perf_counter()
        res_b = jax.block_until_ready(many(batched))
        compile_batch = time.perf_counter() - t0
        batch_s = _median_time(lambda: jax.block_until_ready(many(batched)), 2)
    else:   # the QR batch compiles for minutes on CPU; report the single solve only
        res_b, compile_batch, batch_s = res, float("nan"), float("nan")
    # Accuracy of one float32 LSTDQ solve (policy = the NumPy solution) vs float64.
    w_f32 = np.asarray(lstdq(tr, jnp.ones(num_samples, bool),
                             jnp.asarray(ref.w_pol, jnp.float32), basis, num_actions,
                             config.gamma, config.ridge, solver=solver))
    rel_err = float(np.linalg.norm(w_f32 - ref.w_ref) / np.linalg.norm(ref.w_ref))
    same = float(np.mean(np.argmax(ref.x_t @ w_f32.reshape(num_actions, -1).T, 1)
                         == np.argmax(ref.x_t @ ref.w_ref.reshape(num_actions, -1).T, 1)))
    it_jax = int(res.iterations)
    prefix = "" if solver == config.solver else f"{solver}_"
    figures = {
        f"{prefix}jax_solve_ms": 1e3 * jax_s,
        f"{prefix}jax_batch32_per_solve_ms": 1e3 * batch_s / batch,
        f"{prefix}ratio_single": numpy_s / jax_s,
        f"{prefix}ratio_batch32": numpy_s / (batch_s / batch),
        f"{prefix}jax_iterations": it_jax,
        f"{prefix}jax_batch32_mean_iterations": float(np.mean(np.asarray(res_b.iterations))),
        f"{prefix}jax_ms_per_iteration": 1e3 * jax_s / max(it_jax, 1),
        f"{prefix}compile_single_s": compile_single,
        f"{prefix}compile_batch32_s": compile_batch,
        f"{prefix}lstdq_float32_rel_error": rel_err,
        f"{prefix}lstdq_float32_same_greedy_action_fraction": same,
    }
    if prefix:   # no batch measured for the non-default solver (JSON has no NaN)
        for key in ("jax_batch32_per_solve_ms", "ratio_batch32", "jax_batch32_mean_iterations",
                    "compile_batch32_s"):
            figures[prefix + key] = None
    return figures


def _print_report(out: dict, config: LSPIConfig, batch: int) -> None:
    """Prints the figures in a few lines (the CLI's output without --quiet)."""
    print(f"LSPI, {out['num_samples']} Cart-Pole samples, {out['num_features']} weights, ridge "
          f"{config.ridge:g} ({jax.devices()[0].platform})")
    print(f"  NumPy float64 dense  : {out['numpy_solve_ms']:8.1f} ms/solve "
          f"({out['numpy_iterations']} iterations, {out['numpy_ms_per_iteration']:.1f} ms each)")
    for solver in ("qr", "cholesky"):
        p = "" if solver == config.solver else f"{solver}_"
        print(f"  JAX float32 {solver:9s}: {out[p + 'jax_solve_ms']:8.1f} ms/solve "
              f"({out[p + 'jax_iterations']} iterations) x{out[p + 'ratio_single']:.1f};"
              f" LSTDQ rel. error vs float64 {out[p + 'lstdq_float32_rel_error']:.1e}")
        if not p:
            print(f"  JAX vmapped batch {batch} ({solver}): "
                  f"{out['jax_batch32_per_solve_ms']:.1f} ms/solve x{out['ratio_batch32']:.1f}")


def run(num_samples: int = NUM_SAMPLES, batch: int = BATCH, reps: int = 5, seed: int = 0,
        quiet: bool = True) -> dict:
    """Runs the benchmark; returns the figures (see the module docstring)."""
    task, params = make("cartpole")
    num_actions = int(params.action_values.shape[0])
    basis = cartpole_basis()
    config = LSPIConfig()
    keys = jax.random.split(jax.random.key(seed), batch)
    sets = [random_transitions(k, task, params, num_samples) for k in keys]
    batched = jax.tree.map(lambda *xs: jnp.stack(xs), *sets)
    tr = sets[0]
    ref = _numpy_reference(tr, num_actions, config, reps)
    out = {"num_samples": num_samples, "num_features": num_actions * basis.num_features,
           "numpy_solve_ms": 1e3 * ref.solve_s, "numpy_iterations": int(ref.iterations),
           "numpy_ms_per_iteration": 1e3 * ref.solve_s / ref.iterations, "ridge": config.ridge,
           "default_solver": config.solver, "device": jax.devices()[0].device_kind}
    for solver in ("qr", "cholesky"):
        out.update(_jax_figures(solver, tr, batched, basis, num_actions, config, ref, reps,
                                batch))
    if not quiet:
        _print_report(out, config, batch)
    return out


def job(args) -> dict:
    """CLI entry: `rbmtransfer bench lspi [--json] [--quiet] [--out DIR]`."""
    return write_json(args, "lspi", run(quiet=bool(args.quiet or args.json)))


if __name__ == "__main__":  # pragma: no cover
    run(quiet=False)
    sys.exit(0)
