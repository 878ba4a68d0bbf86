"""Gaussian visible-layer helpers shared by TrRBM and FTrRBM.

Variances are parameterised as `log sigma^2` and clamped to [LOG_VAR_MIN, LOG_VAR_MAX] wherever
they are used (and by the trainer after every update), so a learnt variance can never collapse
to zero or blow up (sigma itself is never the learnt parameter).
"""
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _prng

LOG_VAR_MIN = -4.0  # sigma^2 >= 0.018 on standardised data
LOG_VAR_MAX = 2.0   # sigma^2 <= 7.4


def clamp_log_var(log_var):
    """Clamps `log sigma^2` into the allowed range."""
    return jnp.clip(log_var, LOG_VAR_MIN, LOG_VAR_MAX)


def sigma(log_var):
    """Standard deviation from a (clamped) `log sigma^2`."""
    return jnp.exp(0.5 * clamp_log_var(log_var))


def quadratic(v, bias, log_var):
    """`sum_i (v_i - bias_i)^2 / (2 sigma_i^2)`, the Gaussian layer's energy term."""
    return jnp.sum(0.5 * jnp.square(v - bias) * jnp.exp(-clamp_log_var(log_var)))


def free_energy(params, vs, vt, hidden_input):
    """`F(vs, vt)` of either model from its hidden input `x` [n_hidden]: the two Gaussian
    terms minus `sum_j softplus(x_j)` (the hidden units summed out analytically)."""
    return (quadratic(vs, params.source_bias, params.source_log_var)
            + quadratic(vt, params.target_bias, params.target_log_var)
            - jnp.sum(jax.nn.softplus(hidden_input)))


def clamp_grad(log_var):
    """d clamp_log_var / d log_var as `jax.grad` gives it (1 inside, 0.5 on a bound, 0 out)."""
    inside = (log_var > LOG_VAR_MIN) & (log_var < LOG_VAR_MAX)
    bound = (log_var == LOG_VAR_MIN) | (log_var == LOG_VAR_MAX)
    return jnp.where(inside, 1.0, jnp.where(bound, 0.5, 0.0))


def stack_phases(vs0, h0, vt0, vs1, h1, vt1):
    """Stacks the data and chain states [2n, .] with CD weights `+1/n` then `-1/n` [2n].

    Both phases then go through one set of matrix products in the models' `cd_gradient`.
    """
    n = vs0.shape[0]
    w = jnp.concatenate([jnp.full((n,), 1.0 / n, vs0.dtype), jnp.full((n,), -1.0 / n, vs0.dtype)])
    return (jnp.concatenate([vs0, vs1]), jnp.concatenate([h0, h1]), jnp.concatenate([vt0, vt1]),
            w)


def scaled_phases(params, vs0, h0, vt0, vs1, h1, vt1):
    """`stack_phases`, plus both visible layers divided by their sigma: the common start of
    the models' `cd_gradient`. Returns `(v_s, h, v_t, w, xs, xt)`, rows [2n, .]."""
    v_s, h, v_t, w = stack_phases(vs0, h0, vt0, vs1, h1, vt1)
    xs = v_s / sigma(params.source_log_var)[None]
    xt = v_t / sigma(params.target_log_var)[None]
    return v_s, h, v_t, w, xs, xt


def weighted_sum(w, x):
    """`w @ x` for w [N], x [N, d] as a fused multiply-reduce: [d].

    Under vmap over seeds XLA:CPU turns `w @ x` (w shared) into one dot over a transposed
    copy of every seed's x; the reduction avoids the copy (measured 118 -> 51 us for 32 seeds
    of [200, 80]).
    """
    return jnp.sum(w[:, None] * x, 0)


def bias_and_log_var_grads(v, w, bias, log_var, weight_term):
    """Gradients of `sum_n w_n E_n` w.r.t. a Gaussian layer's bias and `log sigma^2`.

    Args:
        v: [N, d] visible states. w: [N] weights. bias, log_var: [d].
        weight_term: [d], `-sum_n w_n x_nd dI_n/dx_nd` for the interaction energy `I` and
            `x = v / sigma`; `I` is linear in x, so this is `-sum W * dW` over the weight
            tensor's other axes, with `dW` the weight gradient.

    Returns:
        `(d_bias, d_log_var)`, each [d].
    """
    inv_var = jnp.exp(-clamp_log_var(log_var))
    diff = v - bias[None]
    d_bias = -inv_var * weighted_sum(w, diff)
    # x = v exp(-lv/2): d x / d lv = -x/2, so the interaction contributes weight_term/2.
    d_lv = -0.5 * inv_var * weighted_sum(w, jnp.square(diff)) + 0.5 * weight_term
    return d_bias, clamp_grad(log_var) * d_lv


def standard_normals(key, shapes):
    """Independent N(0, 1) float32 arrays of the given shapes from one PRNG draw (Box-Muller).

    The models' `init` uses this instead of `jax.random.normal`: XLA compiles JAX's normal
    (threefry + erfinv) slowly on CPU, measured 2.3 s of CPU for FTrRBM's three matrices
    against ~0.2 s for one fused `_prng.bits` draw, and `init` sits inside `fit`'s jit.

    >>> a, b = standard_normals(jax.random.key(0), [(2, 3), (4,)])
    >>> a.shape, b.shape
    ((2, 3), (4,))
    """
    sizes = [int(np.prod(sh, dtype=np.int64)) for sh in shapes]
    total = sum(sizes)
    half = (total + 1) // 2
    w = _prng.bits(key, (2, half))
    u = (w.astype(jnp.float32) + 0.5) * (1.0 / 4294967296.0)  # in (0, 1): log(u) finite
    r = jnp.sqrt(-2.0 * jnp.log(u[0]))
    theta = (2.0 * np.pi) * u[1]
    z = jnp.concatenate([r * jnp.cos(theta), r * jnp.sin(theta)])
    out, start = [], 0
    for sh, n in zip(shapes, sizes):
        out.append(z[start:start + n].reshape(sh))
        start += n
    return out
