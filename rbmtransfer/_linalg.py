"""Linear algebra that cannot deadlock XLA:CPU's thread pool.

jaxlib's CPU LAPACK kernels split a batch of matrices over XLA's intra-op thread pool and block
the calling pool worker until the pieces are done (`ParallelBatchMap`). When every worker does
that at once (two batched solves running concurrently on the 2-core CPU) no worker is left to
run the pieces, and the program hangs with every thread waiting and no error (in gdb, jaxlib
0.10.2: both `tf_XLAEigen` workers in `lapack_strsm_ffi` -> `ParallelBatchMap` ->
`BlockingCounter::Wait`). A kernel given one matrix runs inline, so:

- `cholesky`, `qr`, `solve`, `eigvalsh`: the LAPACK routines applied one matrix per call.
  Leading axes and `jax.vmap` both become loops (`jax.lax.map`,
  `jax.custom_batching.sequential_vmap`). Not reverse-mode differentiable (custom_vmap); for
  code that takes no gradient (LSPI, the sparse-coding dictionary update).
- `cholesky_xla`, `lower_inverse`: plain-XLA loops (no LAPACK at all), differentiable; for the
  sparse GP, whose hyperparameters are fitted by gradient descent through them.
"""
import jax
import jax.numpy as jnp


def _one_matrix_per_call(fn):
    """`fn(a, *rest)` for one matrix `a` [m, k], looped over `a`'s leading axes and over vmap."""
    single = jax.custom_batching.sequential_vmap(fn)

    def apply(a, *rest):
        lead = a.shape[:-2]
        if not lead:
            return single(a, *rest)
        out = jax.lax.map(lambda x: single(x, *rest), a.reshape((-1,) + a.shape[-2:]))
        return jax.tree.map(lambda o: o.reshape(lead + o.shape[1:]), out)

    return apply


# (lambdas: custom_vmap would pass the jnp functions' keyword defaults as array arguments)
cholesky = _one_matrix_per_call(lambda a: jnp.linalg.cholesky(a))
cholesky.__doc__ = "`jnp.linalg.cholesky` of [..., k, k], one matrix per LAPACK call."
qr = _one_matrix_per_call(lambda a: jnp.linalg.qr(a))
qr.__doc__ = "`jnp.linalg.qr` (reduced) of [..., m, k], one matrix per LAPACK call."
solve = _one_matrix_per_call(lambda a, b: jnp.linalg.solve(a, b))
solve.__doc__ = "`jnp.linalg.solve(a, b)` for a [..., k, k] (b shared), one system per call."
eigvalsh = _one_matrix_per_call(lambda a: jnp.linalg.eigvalsh(a))
eigvalsh.__doc__ = "`jnp.linalg.eigvalsh` of [..., k, k], one matrix per LAPACK call."


def lower_inverse(low):
    """[..., k, k] inverses of lower-triangular `low` by forward substitution (plain XLA).

    A `fori_loop` over the k rows: also faster than LAPACK's triangular solve inside the
    jitted LSPI on the 2-core CPU (~30 ms for 3 x 82 x 82 there, 0.2 ms alone).

    >>> x = lower_inverse(jnp.array([[2.0, 0.0], [1.0, 4.0]]))
    >>> x.round(4).tolist()
    [[0.5, 0.0], [-0.125, 0.25]]
    """
    k = low.shape[-1]
    eye = jnp.eye(k, dtype=low.dtype)

    def row(i, x):   # x_i = (e_i - L[i, :i] x[:i]) / L[i, i]; rows >= i of x are still 0
        e_i = jnp.broadcast_to(eye[i], low.shape[:-1])
        xi = (e_i - jnp.einsum("...j,...jm->...m", low[..., i, :], x)) / low[..., i, i, None]
        return x.at[..., i, :].set(xi)

    return jax.lax.fori_loop(0, k, row, jnp.zeros_like(low))


def cholesky_xla(a):
    """Lower Cholesky factor of symmetric positive-definite [k, k] `a` (plain XLA, column by
    column; differentiable).

    >>> cholesky_xla(jnp.array([[4.0, 2.0], [2.0, 5.0]])).tolist()
    [[2.0, 0.0], [1.0, 2.0]]
    """
    k = a.shape[-1]
    idx = jnp.arange(k)

    def column(j, low):
        # Column j of L: (a[:, j] - L[:, :j] L[j, :j]) / L[j, j] on and below the diagonal
        # (columns >= j of `low` are still zero, so the full product sums over m < j only).
        v = a[:, j] - low @ low[j]
        return low.at[:, j].set(jnp.where(idx >= j, v / jnp.sqrt(v[j]), 0.0))

    return jax.lax.fori_loop(0, k, column, jnp.zeros_like(a))
