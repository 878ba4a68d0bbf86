"""`rbmtransfer bench rbm`: the Parallel CD epoch against plain NumPy, and a whole training run.

Size: the paper's IP->CP setting, 3000 source triplets of 5 dims, 2000 target triplets of 9
dims, 80 hidden units, 25 factors, batch 100, CD-1; an epoch is 30 learning steps (3000 random
pairs, see `rbmtransfer.rbm.parallel_cd`). The data are synthetic standardised triplets of those
sizes (the cost of an epoch does not depend on the values).

- numpy: `numpy_ftrrbm_epoch` below, a plain float32 NumPy FTrRBM CD-1 epoch with the same
  pairing, sampling, SGD+momentum and weight decay.
- jax single seed: `rbmtransfer.rbm.train_core` jitted, running a fixed number of epochs
  (no early stop); per-epoch time = run time / epochs, compile excluded (reported apart).
- jax sweep32: the same for 32 seeds in one jitted call through `rbmtransfer.sweep` (vmapped
  over seeds, sharded over all local devices: under the `rbmtransfer` program one XLA host
  device per CPU core, see `rbmtransfer.cli`); reported per seed. Also measured on the first
  device alone (`jax_sweep32_one_device_per_seed_epoch_ms`: one core's worth, as the NumPy
  peer, which runs these small products on one core).
- trrbm: the full-tensor model's epoch (single seed).
- train to plateau: `rbmtransfer.rbm.fit` with the default `TrainConfig` (standardise, init,
  train until the reconstruction-error plateau), compile included; it is measured first, in
  a fresh process state for its shapes.

All JAX and NumPy timings are taken in the same process, interleaved over `REPEATS`
repetitions of at least `MIN_SECONDS` each (`rbmtransfer.bench.time_interleaved`); the ratios
use each runner's fastest repetition (the machine is shared: other load only ever adds time, so
the minimum is the least disturbed estimate, for every runner alike), and the medians are
reported too (`median_epoch_ms`), as is process CPU time (`cpu_epoch_ms`, median; it counts
every core a runner keeps busy).
"""
from __future__ import annotations

import functools
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime, rbm, sweep
from rbmtransfer.bench.timing import job_output, load_average, time_interleaved, write_json
from rbmtransfer.rbm import standardise

M_SOURCE, N_TARGET, D_SOURCE, D_TARGET = 3000, 2000, 5, 9
N_HIDDEN, N_FACTORS, BATCH = 80, 25, 100
EPOCHS = 20       # epochs per timed JAX call
SWEEP = 32
REPEATS = 7
MIN_SECONDS = 1.0
GOALS = {"ratio_single": 1.0, "ratio_sweep32": 3.0, "train_to_plateau_s": 5.0}


def _data(seed: int = 0):
    rng = np.random.default_rng(seed)

    def triplets(m, d):
        s, a = rng.uniform(-1, 1, (m, d)), rng.uniform(-1, 1, (m, 1))
        s2 = s + 0.1 * np.tanh(s @ rng.normal(size=(d, d))) + 0.1 * a
        return np.concatenate([s, a, s2], 1).astype(np.float32)

    return triplets(M_SOURCE, (D_SOURCE - 1) // 2), triplets(N_TARGET, (D_TARGET - 1) // 2)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def numpy_ftrrbm_epoch(rng, params, velocity, source, target, lr=1e-2, momentum=0.9,
                       weight_decay=1e-4, batch=BATCH):
    """One plain-NumPy FTrRBM CD-1 epoch (sigma = 1), the peer of the JAX trainer.

    Args:
        rng: `np.random.Generator`. params: dict of float32 arrays `ws [F, ns]`, `wh [F, nh]`,
            `wt [F, nt]`, `a [ns]`, `c [nt]`, `b [nh]` (updated in place). velocity: dict of
            the same shapes (momentum buffers, updated in place).
        source: [m, ns]. target: [n, nt] standardised triplets.

    Returns:
        The epoch's mean reconstruction error.
    """
    m, n = len(source), len(target)
    big = max(m, n)
    idx_s, idx_t = rng.permutation(big) % m, rng.permutation(big) % n
    ws, wh, wt, a, c, b = (params[k] for k in ("ws", "wh", "wt", "a", "c", "b"))
    errs = []
    for i in range(big // batch):
        sl = slice(i * batch, (i + 1) * batch)
        vs0, vt0 = source[idx_s[sl]], target[idx_t[sl]]
        fs0, ft0 = vs0 @ ws.T, vt0 @ wt.T
        p0 = _sigmoid(b + (fs0 * ft0) @ wh)
        h = (rng.random(p0.shape, dtype=np.float32) < p0).astype(np.float32)
        fh = h @ wh.T
        vs1 = a + (fh * ft0) @ ws
        fs1 = vs1 @ ws.T
        vt1 = c + (fs1 * fh) @ wt
        ft1 = vt1 @ wt.T
        p1 = _sigmoid(b + (fs1 * ft1) @ wh)
        fh0, fh1 = p0 @ wh.T, p1 @ wh.T
        k = 1.0 / batch
        grads = {  # positive minus negative statistics (ascent direction)
            "ws": k * ((fh0 * ft0).T @ vs0 - (fh1 * ft1).T @ vs1),
            "wh": k * ((fs0 * ft0).T @ p0 - (fs1 * ft1).T @ p1),
            "wt": k * ((fs0 * fh0).T @ vt0 - (fs1 * fh1).T @ vt1),
            "a": (vs0 - vs1).mean(0), "c": (vt0 - vt1).mean(0), "b": (p0 - p1).mean(0),
        }
        for name, g in grads.items():
            if name in ("ws", "wh", "wt"):
                g = g - weight_decay * params[name]
            velocity[name] *= momentum
            velocity[name] += lr * g
            params[name] += velocity[name]
        errs.append(np.mean(np.sum((vs0 - vs1) ** 2, 1) + np.sum((vt0 - vt1) ** 2, 1)))
    return float(np.mean(errs))


def _numpy_runner(source, target):
    rng = np.random.default_rng(0)
    std = 0.1
    params = {"ws": std * rng.standard_normal((N_FACTORS, D_SOURCE), np.float32),
              "wh": std * rng.standard_normal((N_FACTORS, N_HIDDEN), np.float32),
              "wt": std * rng.standard_normal((N_FACTORS, D_TARGET), np.float32),
              "a": np.zeros(D_SOURCE, np.float32), "c": np.zeros(D_TARGET, np.float32),
              "b": np.zeros(N_HIDDEN, np.float32)}
    velocity = {k: np.zeros_like(v) for k, v in params.items()}

    def run():
        for _ in range(EPOCHS):
            numpy_ftrrbm_epoch(rng, params, velocity, source, target)

    return run


def _jax_runner(model, params, source, target, sweep_devices=None):
    """A runner for `EPOCHS` epochs of one seed, or of `SWEEP` seeds over `sweep_devices`."""
    cfg = rbm.TrainConfig(max_epochs=EPOCHS, patience=EPOCHS + 1, min_rel_improvement=-1e9)
    core = functools.partial(rbm.train_core, model=model, params=params, source=source,
                             target=target, config=cfg)
    if sweep_devices is None:
        fn, args = _runtime.jit(core), (jax.random.key(0),)
    else:  # what `sweep.run(core, SWEEP, devices=...)` runs, compiled ahead to time it apart
        fn, sharding = sweep._sweep_fn(core, tuple(sweep_devices))
        args = (jax.device_put(np.arange(SWEEP, dtype=np.uint32), sharding),)
    t = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t

    def run():
        out = compiled(*args)
        jax.block_until_ready(out)
        assert int(np.min(np.asarray(out[1].epochs_run))) == EPOCHS

    return run, compile_s


def _train_to_plateau(source, target):
    t = time.perf_counter()
    state = rbm.fit(jax.random.key(0), rbm.ftrrbm, source, target, N_HIDDEN, N_FACTORS)
    jax.block_until_ready(state)
    seconds = time.perf_counter() - t
    h = state.history
    r = np.asarray(h.recon_error)
    return seconds, int(h.epochs_run), int(h.best_epoch), float(r[0]), float(np.nanmin(r))


def measure(log=lambda msg: None) -> dict:
    """Runs all the measurements; returns the JSON-able result dict."""
    load_before = load_average()
    src_raw, tgt_raw = _data()
    log("training to plateau (compile included)...")
    plateau_s, epochs, best_epoch, r0, rbest = _train_to_plateau(src_raw, tgt_raw)
    source = np.asarray(standardise.transform(standardise.fit(src_raw), src_raw))
    target = np.asarray(standardise.transform(standardise.fit(tgt_raw), tgt_raw))
    src_j, tgt_j = jnp.asarray(source), jnp.asarray(target)
    key = jax.random.key(0)
    fp = rbm.ftrrbm.init(key, D_SOURCE, D_TARGET, N_HIDDEN, N_FACTORS)
    tp = rbm.trrbm.init(key, D_SOURCE, D_TARGET, N_HIDDEN)
    log("compiling...")
    runners = {"numpy": _numpy_runner(source, target)}
    runners["jax"], c1 = _jax_runner(rbm.ftrrbm, fp, src_j, tgt_j)
    devices = jax.local_devices()
    runners["sweep"], c32 = _jax_runner(rbm.ftrrbm, fp, src_j, tgt_j, devices)
    runners["sweep_1dev"], _ = _jax_runner(rbm.ftrrbm, fp, src_j, tgt_j, devices[:1])
    runners["trrbm"], ct = _jax_runner(rbm.trrbm, tp, src_j, tgt_j)
    for run in runners.values():  # warm-up
        run()
    timed = time_interleaved(runners, REPEATS, min_seconds=MIN_SECONDS, log=log)
    times, cpu = timed["seconds"], timed["cpu_seconds"]
    ms = {name: 1e3 * float(np.min(v)) / EPOCHS for name, v in times.items()}
    median_ms = {name: 1e3 * float(np.median(v)) / EPOCHS for name, v in times.items()}
    # CPU time too: on a shared machine wall time includes waiting for a core.
    cpu_ms = {name: 1e3 * float(np.median(v)) / EPOCHS for name, v in cpu.items()}
    sweep_per_seed = ms["sweep"] / SWEEP
    return {
        "size": {"source": [M_SOURCE, D_SOURCE], "target": [N_TARGET, D_TARGET],
                 "hidden": N_HIDDEN, "factors": N_FACTORS, "batch": BATCH, "k": 1},
        "device": jax.devices()[0].device_kind, "sweep_devices": len(devices),
        "repeats": REPEATS, "epochs_per_call": EPOCHS,
        "statistic": f"fastest of {REPEATS} interleaved repetitions of >= {MIN_SECONDS} s",
        "calls_per_repetition": timed["calls"],
        "numpy_epoch_ms": ms["numpy"],
        "jax_epoch_ms": ms["jax"],
        "jax_sweep32_per_seed_epoch_ms": sweep_per_seed,
        "jax_sweep32_one_device_per_seed_epoch_ms": ms["sweep_1dev"] / SWEEP,
        "jax_trrbm_epoch_ms": ms["trrbm"],
        "ratio_single": ms["numpy"] / ms["jax"],
        "ratio_sweep32": ms["numpy"] / sweep_per_seed,
        "ratio_sweep32_one_device": ms["numpy"] * SWEEP / ms["sweep_1dev"],
        "median_epoch_ms": {"numpy": median_ms["numpy"], "jax": median_ms["jax"],
                            "jax_sweep32_per_seed": median_ms["sweep"] / SWEEP,
                            "jax_sweep32_one_device_per_seed": median_ms["sweep_1dev"] / SWEEP,
                            "jax_trrbm": median_ms["trrbm"]},
        "cpu_epoch_ms": {"numpy": cpu_ms["numpy"], "jax": cpu_ms["jax"],
                         "jax_sweep32_per_seed": cpu_ms["sweep"] / SWEEP,
                         "jax_sweep32_one_device_per_seed": cpu_ms["sweep_1dev"] / SWEEP,
                         "jax_trrbm": cpu_ms["trrbm"]},
        "compile_s": {"ftrrbm": c1, "ftrrbm_sweep32": c32, "trrbm": ct},
        "train_to_plateau_s": plateau_s,
        "epochs_to_plateau": epochs,
        "best_epoch": best_epoch,
        "recon_error_first_epoch": r0,
        "recon_error_best": rbest,
        "goals": GOALS,
        "cpu_count": os.cpu_count(),
        "load_average_1_5_15min": {"before": load_before, "after": load_average()},
    }


def job(args) -> dict:
    """The CLI job: measures, prints a short report (unless --json/--quiet), writes --out."""
    quiet, log = job_output(args)
    r = measure(log=log)
    if not quiet:
        print(f"FTrRBM parallel-CD epoch, IP->CP size, CD-1, {r['statistic']} "
              f"({r['device']}, sweep over {r['sweep_devices']} device(s)):")
        print(f"  numpy               {r['numpy_epoch_ms']:8.2f} ms/epoch")
        print(f"  jax, 1 seed         {r['jax_epoch_ms']:8.2f} ms/epoch -> ratio "
              f"{r['ratio_single']:.2f}x (goal >= {GOALS['ratio_single']}x)")
        print(f"  jax, 32-seed sweep  {r['jax_sweep32_per_seed_epoch_ms']:8.2f} ms/epoch/seed -> "
              f"ratio {r['ratio_sweep32']:.2f}x (goal >= {GOALS['ratio_sweep32']}x)")
        print(f"    on one device     {r['jax_sweep32_one_device_per_seed_epoch_ms']:8.2f} "
              f"ms/epoch/seed -> ratio {r['ratio_sweep32_one_device']:.2f}x")
        print(f"  jax TrRBM, 1 seed   {r['jax_trrbm_epoch_ms']:8.2f} ms/epoch")
        print(f"  train to plateau    {r['train_to_plateau_s']:8.2f} s incl. compile, "
              f"{r['epochs_to_plateau']} epochs, recon {r['recon_error_first_epoch']:.2f} -> "
              f"{r['recon_error_best']:.2f} (goal <= {GOALS['train_to_plateau_s']} s)")
        print(f"  load average before/after {r['load_average_1_5_15min']}")
    return write_json(args, "rbm", r)
