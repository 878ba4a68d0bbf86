"""LSTDQ and Least-Squares Policy Iteration (Lagoudakis & Parr, JMLR 2003), jitted and vmappable.

LSTDQ evaluates a greedy policy `pi` from a fixed sample set by solving `A w = b` with

    A = 1/N sum_i m_i phi(s_i, a_i) (phi(s_i, a_i) - gamma (1 - terminated_i) phi(s'_i, pi(s'_i)))^T
        + ridge I,
    b = 1/N sum_i m_i phi(s_i, a_i) r_i,

where `m_i` is the sample mask (padding to a fixed size is how sweeps over sample counts avoid
recompiling) and `N = sum_i m_i`. Normalising by `N` makes the ridge term independent of the
sample count; the ridge keeps `A` invertible when an action has few samples. It is a real
regulariser whose best value depends on the task: the default 1e-3 suits Cart-Pole with the
experiments' basis (measured, 10,000 random samples, 8 seeds: 1e-4..1e-3 gave greedy policies
balancing ~600-1900 steps, 1e-8..1e-6 only 20-230), while the L&P pendulum needs 1e-8
(`rbmtransfer validate lspi`). Accuracy against a float64 NumPy reference is checked in the
tests and in `rbmtransfer bench lspi`. Bootstrapping stops only on
`terminated_t`: a truncated (horizon) transition still bootstraps.

Square-root form. `phi(s, a) = e_a (x) phi(s)` is block-sparse, so `A = C - gamma D` with `C =
blockdiag_a(C_a) + ridge I` fixed over the iterations and `D` made of `(a, pi(s'))` blocks of
`sum phi(s) phi(s')^T / N`. `C_a = R_a^T R_a` is factored once per sample set
(`solver="cholesky"`, the default: Cholesky of `C` from the fast grouped product, with the
normal-equation float32 accuracy `eps * cond(Phi)^2`; or `solver="qr"`: Householder QR of the
feature rows stacked on `sqrt(ridge) I`, error about `eps * cond(Phi)`, which is what lets
float32 LSPI reproduce the L&P pendulum at a tiny ridge, but slow on XLA's CPU backend). Each
iteration then solves `(R - gamma R^{-T} D) w = R^{-T} b`, which is exactly `A w = b`. The
blocks of `R^{-T} D` come from `_segment_outer_sum` (for "cholesky" on the raw features, then
multiplied by the explicit `L_a^{-1} = R_a^{-T}` with one refinement step, all in XLA ops:
LAPACK triangular solves inside the jitted loop were the slow part on CPU): each sample
contributes to one block, so a counting sort with static shapes groups samples by block into
chunks and one batched matmul forms them all, about `2 n k^2` flops per iteration instead of
the `2 n (num_actions k)^2` of the dense product (9x fewer for 3 actions).

LSPI repeats LSTDQ with the greedy policy of the last weights inside `lax.while_loop` until
the L2 norm of the weight change falls below `epsilon` or `max_iterations` is reached. When
the greedy actions on the samples stop changing, the next solve sees the same `A` and `b`, so
the change is exactly 0.
"""
from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _checks, _linalg
from rbmtransfer._checks import check_array, check_choice, check_positive
from rbmtransfer._config import check, field, in_range, one_of, positive_int, record
from rbmtransfer._types import Transitions
from rbmtransfer.rl.basis import Basis

Array = jax.Array


_SOLVERS = ("cholesky", "qr")


@record
class LSPIConfig:
    """LSPI settings: a pytree whose numbers (`gamma`, `epsilon`, `ridge`) may be traced.

    `max_iterations`, `chunk` and `solver` are its static structure; pass the config to
    `jax.jit` as an ordinary argument (or vmap over a ridge or gamma) and a new number
    reuses the compiled program.

    Attributes:
        gamma: discount factor (0.95, the paper's value for its Cart-Pole target).
        max_iterations: policy-iteration cap (the length of `LSPIResult.weight_deltas`).
        epsilon: stop when `||w_new - w||_2 < epsilon`.
        ridge: added to the diagonal of the sample-count-normalised `A`.
        chunk: rows per chunk of the block-grouped product (speed only, not results).
        solver: how the fixed part `C = sum phi phi^T / N + ridge I` is factored:
          "cholesky" (the default: Cholesky of C formed by the fast grouped product; float32
          error ~ eps * cond(Phi)^2, measured 4e-5 relative on the Cart-Pole bench at ridge
          1e-3) or "qr" (Householder QR of the feature rows: error ~ eps * cond(Phi), 2e-6 on
          the same bench, but XLA's CPU QR made the solve ~20x slower there; needed for the
          nearly singular L&P pendulum system at ridge 1e-8).
    """
    gamma: float = field(0.95, in_range(0.0, 1.0))
    max_iterations: int = field(20, positive_int, static=True)
    epsilon: float = field(1e-3, in_range(0.0))
    ridge: float = field(1e-3, in_range(0.0))
    chunk: int = field(128, positive_int, static=True)
    solver: str = field("cholesky", one_of(*_SOLVERS), static=True)


class LSPIResult(NamedTuple):
    """What `lspi` returns (add a leading axis per vmapped dimension).

    Attributes:
        weights: [num_actions * k] final weights (block per action).
        iterations: [] int32 LSTDQ solves done.
        converged: [] bool, True when the last weight change was below epsilon.
        weight_deltas: [max_iterations] `||w_i - w_{i-1}||_2` per iteration; NaN for the
          iterations not run.
    """
    weights: Array
    iterations: Array
    converged: Array
    weight_deltas: Array


def check_basis(basis, state_dim: int) -> None:
    if not isinstance(basis, Basis):
        raise ValueError(f"basis must be a Basis (e.g. rbf_basis(...)), got {type(basis).__name__}")
    check_positive("basis.num_features", basis.num_features, integer=True)
    _checks.check_features("basis.features", basis.features, state_dim)
    out = jax.eval_shape(basis.features, jax.ShapeDtypeStruct((state_dim,), jnp.float32))
    if out.shape != (basis.num_features,):
        raise ValueError(f"basis.features returns shape {out.shape}, but basis.num_features is "
                         f"{basis.num_features}")


def _check_inputs(transitions, mask, basis, num_actions, gamma, ridge, chunk, solver) -> int:
    """Host checks shared by `lstdq`, `lspi` (shapes always; values when concrete)."""
    check_positive("num_actions", num_actions, integer=True)
    n = _checks.check_transitions("transitions", transitions, num_actions=num_actions,
                                    mask=mask, min_len=1)
    check_basis(basis, transitions.s_tm1.shape[1])
    _checks.check_in_range("gamma", gamma, 0.0, 1.0)
    _checks.check_in_range("ridge", ridge, 0.0)
    check_positive("chunk", chunk, integer=True)
    check_choice("solver", solver, _SOLVERS)
    return n


def _segment_outer_sum(keys: Array, x: Array, y: Array, num_segments: int,
                       chunk: int) -> Array:
    """`out[q] = sum_{i: keys_i = q} x_i y_i^T` for `q < num_segments`, in O(n kx ky) flops.

    Samples whose key is `num_segments` (or more) are dropped. A counting sort places each
    segment's rows in whole chunks of `chunk` rows (zero-padded), so every chunk belongs to one
    segment; a batched matmul forms one `kx x ky` product per chunk and a segment sum adds the
    chunks up. The number of chunks is static: `ceil(n / chunk) + num_segments`.

    Args:
        keys: [n] int segment of each row.
        x: [n, kx].
        y: [n, ky].
        num_segments: S.
        chunk: rows per chunk.

    Returns:
        [S, kx, ky].
    """
    chex.assert_rank([keys, x, y], [1, 2, 2])
    n = keys.shape[0]
    s = num_segments
    keys = jnp.minimum(keys, s)
    onehot = jax.nn.one_hot(keys, s + 1, dtype=jnp.int32)            # [n, S+1]
    counts = onehot.sum(axis=0)[:s]                                   # [S]
    rank = jnp.take_along_axis(jnp.cumsum(onehot, axis=0), keys[:, None], axis=1)[:, 0] - 1
    chunks_per_seg = (counts + chunk - 1) // chunk
    chunk_end = jnp.cumsum(chunks_per_seg)                            # [S]
    chunk_start = chunk_end - chunks_per_seg
    num_chunks = -(-n // chunk) + s
    rows = num_chunks * chunk
    start_of_key = jnp.concatenate([chunk_start, jnp.full((1,), num_chunks, jnp.int32)])
    pos = jnp.where(keys < s, start_of_key[keys] * chunk + rank, rows)   # rows = dropped
    # Invert the placement with a 1-d int scatter, then gather the rows (row n = zeros):
    # gathers vectorise better than row scatters, also under vmap.
    src = jnp.full((rows,), n, jnp.int32).at[pos].set(jnp.arange(n, dtype=jnp.int32),
                                                      mode="drop")
    xb = jnp.concatenate([x, jnp.zeros((1, x.shape[1]), x.dtype)])[src]
    yb = jnp.concatenate([y, jnp.zeros((1, y.shape[1]), y.dtype)])[src]
    g = jnp.einsum("jci,jcl->jil", xb.reshape(num_chunks, chunk, -1),
                   yb.reshape(num_chunks, chunk, -1))                 # [J, kx, ky]
    seg_of_chunk = jnp.sum(jnp.arange(num_chunks)[:, None] >= chunk_end[None, :], axis=1)
    return jax.ops.segment_sum(g, seg_of_chunk, num_segments=s + 1)[:s]


def _lower_solve(low: Array, low_inv: Array, b: Array) -> Array:
    """`L_a^{-1} b_a` per action by matmuls with the explicit inverse and one refinement step.

    The refinement step (`x += L^{-1} (b - L x)`) brings the float32 error back to that of a
    triangular solve (measured on the Cart-Pole bench: 1.3e-4 relative LSTDQ error without it,
    4e-5 with it and with LAPACK's solve); matmuls avoid a LAPACK call per LSPI iteration,
    whose time on the shared 2-core CPU had long tails (up to 4x the median solve).

    Args:
        low: [A, k, k] lower-triangular L_a.
        low_inv: [A, k, k] its inverse.
        b: [A, k, m].

    Returns:
        [A, k, m].
    """
    chex.assert_rank([low, low_inv, b], 3)
    x = jnp.einsum("aij,ajm->aim", low_inv, b)
    return x + jnp.einsum("aij,ajm->aim", low_inv, b - jnp.einsum("aij,ajm->aim", low, x))


class _Stats(NamedTuple):
    """Policy-independent LSTDQ pieces of one sample set (square-root form)."""
    q_tm1: Array      # [n, k] rows of Q (qr) or the scaled features phi(s) / sqrt(N) (cholesky)
    x_t: Array        # [n, k] phi(s_t) * m * (1 - terminated)  (bootstrap weight folded in)
    a_tm1: Array      # [n] int32, num_actions where masked out
    r_blocks: Array   # [A, k, k] upper-triangular R_a, R_a^T R_a = C_a + ridge I
    beta: Array       # [A * k] R^{-T} b
    scale: Array      # [] sqrt(1 / N)
    low: Array | None = None       # [A, k, k] Cholesky L_a = R_a^T (cholesky only)
    low_inv: Array | None = None   # [A, k, k] L_a^{-1} = R_a^{-T} (cholesky only)


_WIDE = 1024


def _rows_first(n: int, num_actions: int, k: int) -> bool:
    """Whether `_prepare` applies `L_a^{-1}` to the n feature rows once (6 A n k^2 flops)
    rather than `_solve` to the `k x A k` blocks of every iteration (6 A^2 k^3 flops each).

    Yes for a wide basis (`A k >= _WIDE`: the 626-feature Mountain Car 3D and Acrobot
    learners, where the blocks cost about as much as the dense solve) with fewer than `2 A k`
    rows: the rows then cost at most two iterations' blocks (LSPI from zero weights takes at
    least two) and their `[A, k, n]` product at most twice the blocks' memory. Otherwise the
    blocks: on a narrow basis either order takes about a millisecond.
    """
    width = num_actions * k
    return width >= _WIDE and n < 2 * width


def _prepare(transitions: Transitions, mask: Array, basis: Basis, num_actions: int,
             ridge, solver: str = "cholesky", chunk: int = 128) -> _Stats:
    chex.assert_rank([transitions.s_tm1, transitions.a_tm1, transitions.r_t, mask],
                     [2, 1, 1, 1])
    chex.assert_equal_shape_prefix([transitions.s_tm1, transitions.a_tm1, transitions.r_t,
                                    transitions.s_t, transitions.terminated_t, mask], 1)
    x_tm1 = jax.vmap(basis.features)(transitions.s_tm1)
    n, k = x_tm1.shape
    dtype = x_tm1.dtype
    m = mask.astype(dtype)
    scale = jnp.sqrt(1.0 / jnp.maximum(m.sum(), 1.0))
    boot = m * (1.0 - transitions.terminated_t.astype(dtype))
    x_t = jax.vmap(basis.features)(transitions.s_t) * boot[:, None]
    a = jnp.where(mask, transitions.a_tm1.astype(jnp.int32), num_actions)
    onehot = jax.nn.one_hot(a, num_actions, dtype=dtype)               # masked rows are 0
    # Householder QR of each action's scaled feature rows, stacked on sqrt(ridge) I:
    # R_a^T R_a = C_a + ridge I exactly, and working with Q instead of C keeps the float32
    # error at eps * cond(Phi) rather than the eps * cond(Phi)^2 of the normal equations
    # (the RBF features are nearly collinear, so this decides whether float32 LSPI works).
    if solver == "qr":
        xa = onehot.T[:, :, None] * (x_tm1 * scale)[None, :, :]        # [A, n, k]
        ridge_rows = jnp.sqrt(jnp.asarray(ridge, dtype)) * jnp.eye(k, dtype=dtype)
        aug = jnp.concatenate([xa, jnp.broadcast_to(ridge_rows, (num_actions, k, k))], axis=1)
        q, r = _linalg.qr(aug)                                         # [A, n+k, k], [A, k, k]
        q_tm1 = jnp.einsum("na,ank->nk", onehot, q[:, :n])
    elif solver == "cholesky":
        xs = x_tm1 * scale
        c = (_segment_outer_sum(a, xs, xs, num_actions, chunk)
             + ridge * jnp.eye(k, dtype=dtype)[None, :, :])
        low = _linalg.cholesky(c)                                      # C_a = L L^T, R = L^T
        r = jnp.swapaxes(low, 1, 2)
        # R^{-T} = L^{-1} goes onto the k x (A k) blocks in `_solve` unless `_rows_first`,
        # by matmuls with the explicit inverse (`_lower_solve`), not LAPACK's triangular solve.
        low_inv = _linalg.lower_inverse(low)
        b_a = jnp.einsum("na,nk->ak", onehot, xs * (transitions.r_t.astype(dtype) * scale)[:, None])
        beta = _lower_solve(low, low_inv, b_a[:, :, None])[:, :, 0]
        if _rows_first(n, num_actions, k):
            # q_i = L_{a_i}^{-1} phi(s_i) / sqrt(N), as the QR's rows of Q: each action's
            # inverse on every row, the row's own action kept (masked rows are 0).
            rows = _lower_solve(low, low_inv, onehot.T[:, None, :] * xs.T[None, :, :])
            return _Stats(jnp.einsum("akn->nk", rows), x_t, a, r, beta.reshape(-1), scale)
        return _Stats(xs, x_t, a, r, beta.reshape(-1), scale, low, low_inv)
    else:
        raise ValueError(f"unknown solver {solver!r}; expected 'qr' or 'cholesky'")
    beta = jnp.einsum("na,nk->ak", onehot, q_tm1 * (transitions.r_t.astype(dtype) * scale)[:, None])
    return _Stats(q_tm1, x_t, a, r, beta.reshape(-1), scale)


def _solve(stats: _Stats, weights_policy: Array, num_actions: int, gamma,
           chunk: int) -> Array:
    k = stats.q_tm1.shape[1]
    q_t = stats.x_t @ weights_policy.reshape(num_actions, k).T.astype(stats.x_t.dtype)
    pi_t = jnp.argmax(q_t, axis=1).astype(jnp.int32)                  # [n]
    valid = stats.a_tm1 < num_actions
    keys = jnp.where(valid, stats.a_tm1 * num_actions + pi_t, num_actions * num_actions)
    # E = R^{-T} D / N, block (a, b) = sum_{a_i = a, pi(s'_i) = b} q_i phi(s'_i)^T / sqrt(N)
    # (qr: q_i = R_a^{-T} phi(s_i) / sqrt(N) already; cholesky: L_a^{-1} applied below).
    e = _segment_outer_sum(keys, stats.q_tm1, stats.x_t, num_actions * num_actions, chunk)
    e = (e * stats.scale).reshape(num_actions, num_actions, k, k).transpose(0, 2, 1, 3)
    if stats.low is not None:   # cholesky: q_tm1 holds the features; E_a = L_a^{-1} D_a
        e = _lower_solve(stats.low, stats.low_inv, e.reshape(num_actions, k, num_actions * k)
                         ).reshape(num_actions, k, num_actions, k)
    eye_a = jnp.eye(num_actions, dtype=e.dtype)
    r = jnp.einsum("ab,aij->aibj", eye_a, stats.r_blocks)
    size = num_actions * k
    # A w = b  <=>  R^T (R - gamma E) w = R^T beta  <=>  (R - gamma E) w = beta.
    return _linalg.solve((r - gamma * e).reshape(size, size), stats.beta)


def lstdq(transitions: Transitions, mask: Array, weights_policy: Array, basis: Basis,
          num_actions: int, gamma, ridge=1e-3, chunk: int = 128, solver: str = "cholesky") -> Array:
    """One LSTDQ solve: the weights of Q for the greedy policy of `weights_policy`.

    Args:
        transitions: `Transitions` with n samples (`s_tm1` [n, d], `a_tm1` [n], `r_t` [n],
          `s_t` [n, d], `terminated_t` [n]; `truncated_t` is not used).
        mask: [n] bool, False for padding rows (they change nothing).
        weights_policy: [num_actions * k] weights whose greedy policy is evaluated.
        basis: state basis (k features).
        num_actions: number of actions.
        gamma: discount.
        ridge: diagonal term added to the normalised `A`.
        chunk: rows per chunk of the grouped product (speed only).
        solver: "cholesky" or "qr" (see `LSPIConfig`).

    Returns:
        [num_actions * k] weights.

    Raises:
        ValueError: (before any computation) inconsistent or empty transitions, a mask or
          weights of the wrong shape, a basis that does not fit the states, `gamma` outside
          [0, 1], a negative `ridge`, an unknown `solver`; for concrete arrays also
          non-finite samples and action indices outside [0, num_actions) in unmasked rows.
          Under `jit`/`vmap` only the static checks run (they cost nothing at run time).

    >>> from rbmtransfer.rl.basis import rbf_basis
    >>> b = rbf_basis(jnp.zeros((1, 1)), 1.0, constant=False)
    >>> tr = Transitions(jnp.zeros((2, 1)), jnp.array([0, 1]), jnp.array([1.0, 0.0]),
    ...                  jnp.zeros((2, 1)), jnp.array([True, True]), jnp.zeros(2, bool))
    >>> w = lstdq(tr, jnp.ones(2, bool), jnp.zeros(2), b, 2, 0.9, ridge=0.0)
    >>> [round(float(v), 3) + 0.0 for v in w]   # Q(s, 0) = 1, Q(s, 1) = 0
    [1.0, 0.0]
    """
    _check_inputs(transitions, mask, basis, num_actions, gamma, ridge, chunk, solver)
    check_array("mask", mask, ndim=1, finite=False)
    check_array("weights_policy", weights_policy, shape=(num_actions * basis.num_features,))
    stats = _prepare(transitions, mask, basis, num_actions, ridge, solver, chunk)
    return _solve(stats, weights_policy, num_actions, gamma, chunk)


def check_config(cfg) -> LSPIConfig:
    """`cfg` checked by its fields' rules (`rbmtransfer._config.check`)."""
    return check(cfg, LSPIConfig, "config")


def lspi(transitions: Transitions, basis: Basis, num_actions: int, config: LSPIConfig,
         mask: Array | None = None, init_weights: Array | None = None) -> LSPIResult:
    """Least-squares policy iteration on a fixed (optionally padded) sample set.

    Jittable (with `basis`, `num_actions` and `config` static) and vmappable over sample
    sets, masks and initial weights; the loop is a `lax.while_loop`.

    Args:
        transitions: n samples (see `lstdq`).
        basis: state basis (k features).
        num_actions: number of actions.
        config: `LSPIConfig`.
        mask: [n] bool, default all True.
        init_weights: [num_actions * k] weights of the first policy evaluated; default zeros
          (the greedy policy of zeros takes action 0 everywhere).

    Returns:
        `LSPIResult`.

    Raises:
        ValueError: as `lstdq`, and `config.max_iterations` not a positive integer or a
          negative `config.epsilon` (names the `config.` field).

    >>> from rbmtransfer.rl.basis import rbf_basis
    >>> b = rbf_basis(jnp.zeros((1, 1)), 1.0, constant=False)
    >>> tr = Transitions(jnp.zeros((2, 1)), jnp.array([0, 1]), jnp.array([0.0, 1.0]),
    ...                  jnp.zeros((2, 1)), jnp.array([True, True]), jnp.zeros(2, bool))
    >>> res = lspi(tr, b, 2, LSPIConfig(gamma=0.9))
    >>> bool(res.converged), int(res.iterations)
    (True, 2)
    """
    check_config(config)
    _check_inputs(transitions, mask, basis, num_actions, config.gamma, config.ridge,
                  config.chunk, config.solver)
    n = transitions.a_tm1.shape[0]
    size = num_actions * basis.num_features
    if init_weights is not None:
        check_array("init_weights", init_weights, shape=(size,))
    if mask is None:
        mask = jnp.ones((n,), bool)
    stats = _prepare(transitions, mask, basis, num_actions, config.ridge, config.solver,
                     config.chunk)
    w0 = jnp.zeros((size,), stats.q_tm1.dtype) if init_weights is None else init_weights
    chex.assert_shape(w0, (size,))
    w0 = w0.astype(stats.q_tm1.dtype)
    deltas0 = jnp.full((config.max_iterations,), jnp.nan, w0.dtype)

    def cond(carry):
        i, _, delta, _ = carry
        return jnp.logical_and(i < config.max_iterations, delta >= config.epsilon)

    def body(carry):
        i, w, _, deltas = carry
        w_new = _solve(stats, w, num_actions, config.gamma, config.chunk)
        delta = jnp.linalg.norm(w_new - w)
        return i + 1, w_new, delta, deltas.at[i].set(delta)

    init = (jnp.zeros((), jnp.int32), w0, jnp.asarray(jnp.inf, w0.dtype), deltas0)
    i, w, delta, deltas = jax.lax.while_loop(cond, body, init)
    return LSPIResult(weights=w, iterations=i, converged=delta < config.epsilon,
                      weight_deltas=deltas)

