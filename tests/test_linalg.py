"""rbmtransfer._linalg: deadlock-safe linear algebra (one LAPACK call per matrix; plain XLA)."""
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import _linalg

K = 6  # the test matrices' size


def _spd(key, batch=(4,), k=K):
    a = jax.random.normal(key, batch + (3 * k, k))
    return jnp.einsum("...nj,...nk->...jk", a, a) + jnp.broadcast_to(jnp.eye(k), batch + (k, k))


_LAPACK_PRIMITIVES = ("cholesky", "lu", "qr", "householder_product", "geqrf", "eigh",
                      "triangular_solve")


def _lapack_operand_ranks(fn, *args):
    """Ranks of the matrix operands of the LAPACK primitives in fn's jaxpr (all sub-jaxprs)."""
    ranks = []

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            if eqn.primitive.name in _LAPACK_PRIMITIVES:
                ranks.append(eqn.invars[0].aval.ndim)
            for p in eqn.params.values():
                for j in (p if isinstance(p, (list, tuple)) else [p]):
                    if hasattr(j, "jaxpr"):
                        walk(j.jaxpr if hasattr(j.jaxpr, "eqns") else j.jaxpr.jaxpr)
                    elif hasattr(j, "eqns"):
                        walk(j)

    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return ranks


def test_looped_lapack_wrappers_equal_jnp_linalg_on_batches_and_under_vmap_and_jit(key):
    # The wrappers run LAPACK's routine one matrix per call, jnp.linalg the batched custom
    # call: two programs (the kernels may split, align or order their sums differently), so
    # they agree to the rounding of the factorisation. The matrices are well conditioned
    # (18 x 6 Gaussian Gram + I: eigenvalues about 4 to 46).
    c = _spd(key)
    b = jnp.arange(1.0, 7.0)
    # Cholesky: each entry a K-term dot of the previous columns, chained through K columns.
    chol_terms = K * K
    tol.same_math(_linalg.cholesky(c), jnp.linalg.cholesky(c), terms=chol_terms)
    tol.same_math(jax.jit(jax.vmap(_linalg.cholesky))(c), jnp.linalg.cholesky(c),
                  terms=chol_terms)
    q, r = jax.vmap(_linalg.qr)(c)
    q_ref, r_ref = jnp.linalg.qr(c)
    # Householder QR: K reflections, each applied with K-term dots; q @ r adds a K-term sum.
    qr_terms = K * K
    tol.same_math(q @ r, c, terms=qr_terms + K)
    tol.same_math(r, r_ref, terms=qr_terms)
    # LU (K-term updates chained through K pivots), then two K-term triangular solves.
    tol.same_math(jax.vmap(_linalg.solve, (0, None))(c, b),
                  jnp.linalg.solve(c, jnp.broadcast_to(b, (4, 6))[..., None])[..., 0],
                  terms=K * K + 2 * K)
    # Tridiagonalisation (K reflections of K-term dots) and about K implicit QR sweeps over
    # K rows; an eigenvalue's error is absolute, at the scale of the largest (the default).
    tol.same_math(_linalg.eigvalsh(c), jnp.linalg.eigvalsh(c), terms=2 * K * K)


@pytest.mark.parametrize("name", ["cholesky", "qr", "eigvalsh", "solve"])
def test_every_lapack_call_gets_one_matrix_even_when_batched_twice(key, name):
    fn = getattr(_linalg, name)
    c = _spd(key, batch=(3, 2))
    args = (c, jnp.ones(6)) if name == "solve" else (c,)
    ranks = _lapack_operand_ranks(jax.vmap(fn, (0,) + (None,) * (len(args) - 1)), *args)
    assert ranks and all(r == 2 for r in ranks), ranks


def test_lower_inverse_and_cholesky_xla_match_lapack_and_differentiate(key):
    c = _spd(key)
    low = jnp.linalg.cholesky(c)
    # Column by column: each entry a K-term dot of the previous columns, through K columns.
    tol.same_math(jax.vmap(_linalg.cholesky_xla)(c), low, terms=K * K)
    inv = _linalg.lower_inverse(low)
    eye = jnp.broadcast_to(jnp.eye(K), c.shape)
    # Forward substitution (each row a K-term dot of the previous rows, through K rows), then
    # the K-term product with `low`. The off-diagonal sums cancel to 0: their terms' scale is
    # the largest entry of |inv| |low|.
    tol.same_math(inv @ low, eye, terms=K * K + K,
                  scale=float(np.max(np.abs(np.asarray(inv)) @ np.abs(np.asarray(low)))))
    f_xla = lambda a: jnp.sum(jnp.sin(_linalg.lower_inverse(_linalg.cholesky_xla(a))))  # noqa: E731
    f_ref = lambda a: jnp.sum(jnp.sin(jnp.linalg.inv(jnp.linalg.cholesky(a))))  # noqa: E731
    g_xla, g_ref = jax.grad(f_xla)(c[0]), jax.grad(f_ref)(c[0])
    # The forward passes (a Cholesky and an inverse, K * K each) and their reverse passes
    # (the same two chains backwards): 4 K^2 roundings. Both are gradients w.r.t. a
    # symmetric input: compare their symmetric parts.
    tol.same_math(g_xla + g_xla.T, g_ref + g_ref.T, terms=4 * K * K)


_DEADLOCK_SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp
    from rbmtransfer import _linalg, sweep

    def f(key):  # hung with jnp.linalg.solve on 2 host devices (jaxlib 0.10.2)
        def one(i):
            a = jax.random.normal(jax.random.fold_in(key, i), (3, 200, 82))
            c = jnp.einsum("anj,ank->ajk", a, a) + jnp.eye(82)
            return _linalg.solve(c[0], jnp.ones(82))
        return jax.lax.map(one, jnp.arange(5))

    jax.block_until_ready(sweep.run(f, 4))
    print("done")
""")


def test_batched_solves_on_two_host_devices_finish():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", _DEADLOCK_SCRIPT], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("done")
