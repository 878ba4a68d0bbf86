"""rbmtransfer._linalg: deadlock-safe linear algebra (one LAPACK call per matrix; plain XLA)."""
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rbmtransfer import _linalg


def _spd(key, batch=(4,), k=6):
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
    c = _spd(key)
    b = jnp.arange(1.0, 7.0)
    np.testing.assert_array_equal(_linalg.cholesky(c), jnp.linalg.cholesky(c))
    np.testing.assert_array_equal(jax.jit(jax.vmap(_linalg.cholesky))(c), jnp.linalg.cholesky(c))
    q, r = jax.vmap(_linalg.qr)(c)
    q_ref, r_ref = jnp.linalg.qr(c)
    np.testing.assert_allclose(q @ r, c, rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(r, r_ref)
    np.testing.assert_allclose(jax.vmap(_linalg.solve, (0, None))(c, b),
                               jnp.linalg.solve(c, jnp.broadcast_to(b, (4, 6))[..., None])[..., 0],
                               rtol=1e-6)
    np.testing.assert_allclose(_linalg.eigvalsh(c), jnp.linalg.eigvalsh(c), rtol=1e-6)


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
    np.testing.assert_allclose(jax.vmap(_linalg.cholesky_xla)(c), low, rtol=1e-5, atol=1e-6)
    eye = jnp.broadcast_to(jnp.eye(6), c.shape)
    np.testing.assert_allclose(_linalg.lower_inverse(low) @ low, eye, atol=1e-5)
    f_xla = lambda a: jnp.sum(jnp.sin(_linalg.lower_inverse(_linalg.cholesky_xla(a))))  # noqa: E731
    f_ref = lambda a: jnp.sum(jnp.sin(jnp.linalg.inv(jnp.linalg.cholesky(a))))  # noqa: E731
    g_xla, g_ref = jax.grad(f_xla)(c[0]), jax.grad(f_ref)(c[0])
    # Both are gradients w.r.t. a symmetric input: compare their symmetric parts.
    np.testing.assert_allclose(g_xla + g_xla.T, g_ref + g_ref.T, rtol=1e-3, atol=1e-5)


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
