"""Basis functions: Gaussian RBF grids, tile coding and block-per-action features.

A basis is a `Basis(num_features, features)` pair, `features(s [d]) -> [k]` a pure function of
one state, so a basis is a plain parameter of the solvers (LSPI, SARSA) rather than a class
hierarchy. State-action features are the state features placed in the block of the action:
`phi(s, a) = e_a (x) phi(s)`, a vector of `num_actions * k` (Lagoudakis & Parr 2003).
"""
from __future__ import annotations

import itertools
import math
from typing import Callable, NamedTuple, Sequence

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer._checks import check_array, check_positive
from rbmtransfer.tasks import acrobot

Array = jax.Array


class Basis(NamedTuple):
    """State features.

    Attributes:
        num_features: k, the length of `features(s)`.
        features: `features(s [d]) -> [k]` float32, pure and jittable, for one state.
    """
    num_features: int
    features: Callable[[Array], Array]


def grid_centres(per_dim: Sequence) -> np.ndarray:
    """The Cartesian grid of the given per-dimension centre values.

    Args:
        per_dim: one 1-d sequence of centre values per state dimension.

    Returns:
        [c, d] float32 NumPy array, c = prod(len(v) for v in per_dim); the last dimension
        varies fastest.

    >>> grid_centres([[-1.0, 1.0], [0.0, 1.0, 2.0]]).shape
    (6, 2)
    """
    values = [check_array(f"per_dim[{i}]", np.asarray(v, np.float32).reshape(-1))
              for i, v in enumerate(per_dim)]
    if not values or any(v.size == 0 for v in values):
        raise ValueError("per_dim must hold at least one non-empty sequence of centres")
    return np.array(list(itertools.product(*values)), np.float32).reshape(-1, len(values))


def rbf_basis(centres, sigma2=1.0, constant: bool = True) -> Basis:
    """Gaussian radial basis functions `exp(-sum_j (s_j - c_j)^2 / (2 sigma2_j))`.

    Args:
        centres: [c, d] RBF centres (see `grid_centres`).
        sigma2: the variance of every RBF: a scalar (isotropic, as Lagoudakis & Parr's
          `exp(-||s - c||^2 / (2 sigma^2))`) or [d] per-dimension variances (for states whose
          dimensions have different scales).
        constant: prepend a constant feature 1.

    Returns:
        `Basis` with k = c + constant features, ordered [1, rbf_0, ..., rbf_{c-1}].

    >>> b = rbf_basis(grid_centres([[-1.0, 0.0, 1.0], [0.0]]), 1.0)
    >>> b.num_features, b.features(jnp.zeros(2))[:2].tolist()
    (4, [1.0, 0.6065306663513184])
    """
    centres = np.asarray(check_array("centres", centres), np.float32)
    if centres.ndim != 2 or centres.shape[0] == 0 or centres.shape[1] == 0:
        raise ValueError(f"centres must be a non-empty [c, d] array, got shape {centres.shape}")
    d = centres.shape[1]
    sigma2 = np.asarray(check_array("sigma2", sigma2, finite=False), np.float32)
    if sigma2.shape not in ((), (1,), (d,)):
        raise ValueError(f"sigma2 must be a scalar or have shape ({d},), got {sigma2.shape}")
    sigma2 = np.broadcast_to(sigma2, (d,)).copy()
    if not np.all(sigma2 > 0) or not np.all(np.isfinite(sigma2)):
        raise ValueError(f"sigma2 must be positive and finite, got {sigma2}")
    inv = 1.0 / (2.0 * sigma2)
    # NumPy constants, not jax arrays: a basis built inside a caller's trace (e.g. under
    # jit(vmap(algorithm1))) then closes over no tracer of that trace, which a nested program
    # (the guard's sequential_vmap) could not lower.
    c_arr, inv_arr = centres, inv.astype(np.float32)

    def features(s: Array) -> Array:
        chex.assert_shape(s, (d,))
        # float32 unless the state is float64 (tests run the whole solver in float64).
        s = s.astype(jnp.promote_types(s.dtype, jnp.float32))
        rbf = jnp.exp(-jnp.sum((s[None, :] - c_arr) ** 2 * inv_arr[None, :], axis=-1))
        if constant:
            return jnp.concatenate([jnp.ones((1,), rbf.dtype), rbf])
        return rbf

    return Basis(num_features=centres.shape[0] + int(constant), features=features)


def state_action_features(basis: Basis, s: Array, a: Array, num_actions: int) -> Array:
    """`phi(s, a)`: the state features in the block of action `a`, zeros elsewhere.

    Args:
        basis: the state basis (k features).
        s: [d] state.
        a: [] int action index.
        num_actions: number of actions.

    Returns:
        [num_actions * k] float32; entries `a * k : (a + 1) * k` hold `basis.features(s)`.

    >>> b = rbf_basis(np.zeros((1, 1)), 1.0)
    >>> state_action_features(b, jnp.zeros(1), 1, 2).tolist()
    [0.0, 0.0, 1.0, 1.0]
    """
    check_positive("num_actions", num_actions, integer=True)
    chex.assert_rank(a, 0)
    phi = basis.features(s)
    onehot = jax.nn.one_hot(a, num_actions, dtype=phi.dtype)
    return (onehot[:, None] * phi[None, :]).reshape(num_actions * basis.num_features)


def tile_coding(low, high, num_tilings: int = 8, tiles_per_dim=8, wrap=None) -> Basis:
    """Dense binary tile coding (Sutton & Barto 2018, section 9.5.4) over a box.

    Each of `num_tilings` grids has `tiles_per_dim` tiles per dimension across `[low, high]`
    plus one extra tile so that the offset grids still cover the box; grid `j` is shifted by
    `j * (2 i + 1) / num_tilings` of a tile width in dimension `i` (the asymmetric offsets
    Sutton & Barto recommend over uniform diagonal ones). States outside the box are clipped
    to it. Exactly `num_tilings` features are 1 for every state.

    Args:
        low: [d] lower corner of the box.
        high: [d] upper corner.
        num_tilings: number of offset grids.
        tiles_per_dim: an int or [d] ints, tiles per dimension across the box.
        wrap: optional [d] bools: dimensions that are periodic over `[low, high)` (angles);
          those use exactly `tiles_per_dim` tiles and wrap around instead of clipping.

    Returns:
        `Basis` with k = num_tilings * prod(tiles per dimension (+1 if not wrapped)).

    >>> b = tile_coding([0.0, 0.0], [1.0, 1.0], num_tilings=4, tiles_per_dim=4)
    >>> b.num_features, float(b.features(jnp.array([0.3, 0.7])).sum())
    (100, 4.0)
    """
    low = np.asarray(check_array("low", low), np.float32).reshape(-1)
    high = np.asarray(check_array("high", high), np.float32).reshape(-1)
    d = low.size
    if d == 0:
        raise ValueError("low must hold at least one dimension, got an empty array")
    if high.shape != low.shape or not np.all(high > low):
        raise ValueError(f"need low < high elementwise, got low={low}, high={high}")
    check_positive("num_tilings", num_tilings, integer=True)
    tiles_raw = check_array("tiles_per_dim", tiles_per_dim, finite=False)
    if not np.issubdtype(tiles_raw.dtype, np.integer) or tiles_raw.shape not in ((), (1,), (d,)):
        raise ValueError(f"tiles_per_dim must be an int or {d} ints, got {tiles_per_dim!r}")
    tiles = np.broadcast_to(np.asarray(tiles_raw, np.int32), (d,)).copy()
    if not np.all(tiles >= 1):
        raise ValueError(f"tiles_per_dim must be positive, got {tiles_per_dim}")
    if wrap is not None and np.shape(wrap) not in ((), (1,), (d,)):
        raise ValueError(f"wrap must be a bool or {d} bools, got shape {np.shape(wrap)}")
    wrap_np = np.zeros(d, bool) if wrap is None else np.broadcast_to(np.asarray(wrap, bool), (d,))
    sizes = tiles + (~wrap_np).astype(np.int32)           # tiles per dim in one grid
    per_tiling = int(np.prod(sizes))
    strides = np.cumprod(np.concatenate([[1], sizes[::-1][:-1]]))[::-1].astype(np.int32)
    offsets = (np.arange(num_tilings)[:, None] * (2 * np.arange(d)[None, :] + 1)
               / num_tilings) % 1.0                       # [T, d] in tile widths
    width = (high - low) / tiles
    low_j, width_j = jnp.asarray(low), jnp.asarray(width)
    offsets_j = jnp.asarray(offsets, jnp.float32)
    tiles_j, sizes_j, strides_j = jnp.asarray(tiles), jnp.asarray(sizes), jnp.asarray(strides)
    wrap_j = jnp.asarray(wrap_np)
    k = num_tilings * per_tiling

    def features(s: Array) -> Array:
        chex.assert_shape(s, (d,))
        u = (s.astype(jnp.float32) - low_j) / width_j      # position in tile widths
        u = jnp.where(wrap_j, jnp.mod(u, tiles_j), jnp.clip(u, 0.0, tiles_j - 1e-4))
        idx = jnp.floor(u[None, :] + offsets_j).astype(jnp.int32)   # [T, d]
        idx = jnp.where(wrap_j[None, :], jnp.mod(idx, tiles_j[None, :]),
                        jnp.minimum(idx, sizes_j[None, :] - 1))
        flat = jnp.sum(idx * strides_j[None, :], axis=-1) + jnp.arange(num_tilings) * per_tiling
        return jnp.zeros((k,), jnp.float32).at[flat].set(1.0)

    return Basis(num_features=k, features=features)


def lp_pendulum_basis() -> Basis:
    """Lagoudakis & Parr's pendulum basis: a constant and 9 RBFs, sigma^2 = 1.

    Centres {-pi/4, 0, pi/4} x {-1, 0, 1} over (theta, theta_dot); k = 10 per action.

    >>> lp_pendulum_basis().num_features
    10
    """
    q = math.pi / 4
    return rbf_basis(grid_centres([[-q, 0.0, q], [-1.0, 0.0, 1.0]]), 1.0, constant=True)


# Cart-Pole RBF grid: 3 centres per dimension over (x, x_dot, theta, theta_dot), centred on
# the upright equilibrium and spanning the region a balancing policy visits (the episode fails
# at |x| > 2.4, |theta| > 12 degrees = 0.21 rad). Per-dimension variances are the squared
# centre spacing, so neighbouring RBFs overlap at exp(-1/2) = 0.61 of their peak.
CARTPOLE_CENTRES = ((-1.2, 0.0, 1.2), (-1.0, 0.0, 1.0), (-0.1, 0.0, 0.1), (-1.0, 0.0, 1.0))
CARTPOLE_SIGMA2 = (1.2 ** 2, 1.0 ** 2, 0.1 ** 2, 1.0 ** 2)


def cartpole_basis() -> Basis:
    """The Cart-Pole basis the experiments use: a constant and a 3^4 RBF grid (k = 82).

    Centres x in {-1.2, 0, 1.2} m, x_dot in {-1, 0, 1} m/s, theta in {-0.1, 0, 0.1} rad,
    theta_dot in {-1, 0, 1} rad/s; per-dimension variances (1.2^2, 1, 0.1^2, 1), the square
    of each dimension's centre spacing. With 3 actions LSPI solves for 246 weights.

    >>> cartpole_basis().num_features
    82
    """
    return rbf_basis(grid_centres(CARTPOLE_CENTRES), np.array(CARTPOLE_SIGMA2), constant=True)


def _check_grid(per_dim: int) -> None:
    """Raises unless `per_dim` is an integer of at least 2 (a grid with a spacing)."""
    check_positive("per_dim", per_dim, integer=True)
    if per_dim < 2:
        raise ValueError(f"per_dim must be at least 2 (a grid with a spacing), got {per_dim}")


def _mountain_car_grid(per_dim: int, axes: int) -> Basis:
    """A constant and a `per_dim`^(2 axes) Gaussian RBF grid over `axes` positions, then as
    many velocities, evenly spaced over the whole state box (positions [-1.2, 0.6],
    velocities [-0.07, 0.07], the walls included); per-dimension variances the squared
    centre spacing (neighbours overlap at exp(-1/2) of their peak)."""
    _check_grid(per_dim)
    pos = np.linspace(-1.2, 0.6, per_dim)
    vel = np.linspace(-0.07, 0.07, per_dim)
    sigma2 = np.array([(pos[1] - pos[0]) ** 2] * axes + [(vel[1] - vel[0]) ** 2] * axes)
    return rbf_basis(grid_centres([pos] * axes + [vel] * axes), sigma2, constant=True)


def mountain_car_basis(per_dim: int = 8) -> Basis:
    """The Mountain Car basis of `rbmtransfer validate mc`: a constant and a `per_dim`^2
    Gaussian RBF grid over (position, velocity), spaced as `mountain_car_3d_basis`'s. The
    default was chosen on development seeds (`rbmtransfer.jobs.validate_mc`).

    >>> mountain_car_basis().num_features
    65
    """
    return _mountain_car_grid(per_dim, 1)


def mountain_car_3d_basis(per_dim: int = 5) -> Basis:
    """The Mountain Car 3D basis of `rbmtransfer validate mc3d`: a constant and a
    `per_dim`^4 Gaussian RBF grid over (x, y, x_dot, y_dot).

    Centres evenly spaced over the whole state box (positions [-1.2, 0.6], velocities
    [-0.07, 0.07], the walls included), per-dimension variances the squared centre spacing
    (neighbours overlap at exp(-1/2) of their peak). The default 5 was chosen on development
    seeds (`rbmtransfer.jobs.validate_mc3d`): 4 per dimension solved 2 of 3, sums of 2-D
    per-axis grids none. With 5 actions LSPI solves for 5 * 626 weights.

    >>> mountain_car_3d_basis().num_features
    626
    """
    return _mountain_car_grid(per_dim, 2)


def acrobot_basis(per_dim: int = 5, velocity_fraction: float = 0.4) -> Basis:
    """The Acrobot basis of `rbmtransfer validate acrobot`: a constant and a `per_dim`^4
    Gaussian RBF grid over the angles on their circles and the two velocities.

    A state `[theta1, theta2, theta1_dot, theta2_dot]` is embedded as `(cos theta1,
    sin theta1, cos theta2, sin theta2, theta1_dot, theta2_dot)`, and the RBF centres of
    each angle lie on its circle at `-pi + 2 pi j / per_dim`: a Gaussian of the chord
    `|e^{i theta} - e^{i c}|^2 = 2 - 2 cos(theta - c)` is a von Mises bump, periodic in the
    angle. The angles' variance is the squared chord between neighbouring centres,
    `(2 sin(pi / per_dim))^2`; the velocity centres are evenly spaced over `velocity_fraction`
    of gymnax's limits (`+-0.4 * 4 pi`, `+-0.4 * 9 pi` by default), their variances the
    squared spacing, so neighbours overlap at exp(-1/2) of their peak. The defaults were
    chosen on development seeds (`rbmtransfer.jobs.validate_acrobot`). With 3 actions LSPI
    solves for 3 * 626 weights.

    >>> acrobot_basis().num_features
    626
    """
    _check_grid(per_dim)
    if not 0 < velocity_fraction <= 1:
        raise ValueError(f"velocity_fraction must be in (0, 1], got {velocity_fraction}")
    angle = -math.pi + 2 * math.pi * np.arange(per_dim) / per_dim
    circle = np.stack([np.cos(angle), np.sin(angle)], 1)           # [per_dim, 2]
    vel = [np.linspace(-velocity_fraction * m, velocity_fraction * m, per_dim)
           for m in (acrobot.MAX_VEL_1, acrobot.MAX_VEL_2)]
    grid = grid_centres([np.arange(per_dim)] * 2 + vel)            # [per_dim^4, 4]
    i1, i2 = grid[:, 0].astype(int), grid[:, 1].astype(int)
    centres = np.concatenate([circle[i1], circle[i2], grid[:, 2:]], 1)
    chord2 = (2 * math.sin(math.pi / per_dim)) ** 2
    sigma2 = np.array([chord2] * 4 + [(v[1] - v[0]) ** 2 for v in vel])
    rbf = rbf_basis(centres, sigma2, constant=True)

    def features(s: Array) -> Array:
        chex.assert_shape(s, (4,))
        return rbf.features(jnp.stack([jnp.cos(s[0]), jnp.sin(s[0]), jnp.cos(s[1]),
                                       jnp.sin(s[1]), s[2], s[3]]))

    return Basis(num_features=rbf.num_features, features=features)
