"""Coupling invariants of a task's one-step dynamics, and a beam that matches them.

A linear regression of each state change `s'_i - s_i` on the state, an intercept and the
action shows which variables drive which. Its partial correlations (`t / sqrt(t^2 + dof)`
of each coefficient) do not change when a variable is rescaled, and only change sign when
it is flipped; permuting the variables permutes them. So a source task and the same task
seen through a permutation, signs and scales have the same magnitudes in matching places:

    |state[j, i]|  of the source == |state[slots[j], slots[i]]|  of the target,
    |action[a, i]| of the source == |action[actions[a], slots[i]]| of the target,

and the signs agree up to the variables' own signs (`match_signs`). `match` finds the
(slots, action map) pairs whose invariants agree best with a beam over partial assignments:
its cost grows polynomially in the state widths, where the candidate family grows
factorially. It proposes; the search's dynamics score decides (`rbmtransfer.align.search`,
`SearchConfig(search="matched")`).
"""
from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

Array = jax.Array

# A ridge on the standardised normal equations, so that an action never taken (a zero
# column) leaves the regression solvable; far below any real coupling's scale.
_RIDGE = 1e-6

# Residual variance below this fraction of a change's variance counts as exact.
_EXACT = 1e-4

# A partial correlation above this is a structural coupling (`match_signs`).
STRONG = 0.5


class Couplings(NamedTuple):
    """Scale-free invariants of one task's transitions.

    Attributes:
        state: [d, d] partial correlation of `s'_i - s_i` (column i) with `s_j` (row j).
        action: [n_a, d] partial correlation of `s'_i - s_i` with taking action a (against
          the other actions).
    """
    state: Array
    action: Array


def min_rows(d: int, num_actions: int) -> int:
    """Fewest transitions `couplings` is given by a search: twice its regressors."""
    return 2 * (d + num_actions + 1)


def _partial_correlations(x: Array, y: Array) -> Array:
    """[p, m] partial correlation of each column of `y` [n, m] with each column of `x`
    [n, p] given the other columns of `x` (which include an intercept)."""
    n, p = x.shape
    xtx = x.T @ x
    inv = jnp.linalg.inv(xtx + _RIDGE * n * jnp.eye(p, dtype=x.dtype))
    w = inv @ (x.T @ y)
    dof = n - p
    # The residual variance is floored at `_EXACT` of the change's own: where a change is
    # an exact linear function (Euler's x' = x + dt x_dot), the other coefficients would
    # otherwise be judged against float32 rounding alone, and their partial correlations
    # would be noise that differs between coordinate systems.
    sigma2 = jnp.maximum(jnp.sum((y - x @ w) ** 2, axis=0) / dof,
                         _EXACT * jnp.var(y, axis=0))
    t = w / jnp.sqrt(jnp.diag(inv)[:, None] * sigma2[None, :])
    return t / jnp.sqrt(t ** 2 + dof)


def _standardised(x: Array) -> Array:
    sd = jnp.std(x, axis=0, keepdims=True)
    return (x - jnp.mean(x, axis=0, keepdims=True)) / jnp.where(sd > 1e-12, sd, 1.0)


def couplings(s_tm1: Array, a_tm1: Array, s_t: Array, num_actions: int) -> Couplings:
    """The invariants of transitions `s_tm1`, `s_t` [n, d] under actions `a_tm1` [n] int.

    Regressors and changes are standardised first (partial correlations do not depend on
    it; the normal equations are then well scaled in float32).
    """
    chex.assert_rank([s_tm1, a_tm1, s_t], [2, 1, 2])
    chex.assert_equal_shape([s_tm1, s_t])
    n, d = s_tm1.shape
    z = _standardised(s_tm1.astype(jnp.float32))
    dz = _standardised((s_t - s_tm1).astype(jnp.float32))
    onehot = jax.nn.one_hot(a_tm1, num_actions, dtype=jnp.float32)
    one = jnp.ones((n, 1), jnp.float32)
    # State couplings: actions enter as a full set of intercepts (no separate intercept).
    state = _partial_correlations(jnp.concatenate([z, onehot], axis=1), dz)[:d]
    # Action a's effect: its indicator against the other actions, with an intercept.
    action = jax.vmap(lambda col: _partial_correlations(
        jnp.concatenate([z, one, col[:, None]], axis=1), dz)[-1])(onehot.T)
    return Couplings(state, action)


class Matches(NamedTuple):
    """`match`'s proposals, best first."""
    slots: Array      # [k, ds] int32 target slot of each source variable
    actions: Array    # [k] int32 index into the action maps
    costs: Array      # [k] invariant mismatch (inf: fewer distinct proposals than k)


def _node_costs(src: Couplings, tgt: Couplings, amaps: Array) -> Array:
    """[n_am, ds, dt] the cost of source variable i in slot p under each action map that
    involves i alone: its own coupling and its action effects."""
    s_abs, t_abs = jnp.abs(src.action), jnp.abs(tgt.action)          # [n_sa, ds], [n_ta, dt]
    act = jnp.sum((s_abs[None, :, :, None] - t_abs[amaps][:, :, None, :]) ** 2, axis=1)
    own = (jnp.abs(jnp.diag(src.state))[:, None] - jnp.abs(jnp.diag(tgt.state))[None]) ** 2
    return act + own[None]


def _beam_sizes(n_am: int, ds: int, dt: int, width: int) -> list:
    sizes, b = [], n_am
    for t in range(ds):
        b = min(width, b * (dt - t))
        sizes.append(b)
    return sizes


class _Beam(NamedTuple):
    """`match`'s partial assignments, a fixed number of rows (cost inf: no member)."""
    slots: Array      # [c, ds] int32 target slot of each source variable (-1: not yet)
    maps: Array       # [c] int32 action map
    cost: Array       # [c] mismatch so far


def _extend(s_abs: Array, t_abs: Array, node: Array, beam: _Beam, t: Array,
            size: Array) -> _Beam:
    """Step `t`: source variable `t` takes every free target slot in every member; the best
    `size` survive (the rest of the rows stay, cost inf)."""
    c, ds = beam.slots.shape
    dt = t_abs.shape[0]
    done = jnp.arange(ds) < t                                         # [ds] assigned
    safe = jnp.maximum(beam.slots, 0)
    # Couplings between variable t (slot p) and each assigned j (slot safe_j), both ways:
    # [c, ds, dt], zero where j is not assigned yet.
    pair = ((s_abs[:, t][None, :, None] - t_abs[safe, :]) ** 2
            + (s_abs[t, :][None, :, None] - t_abs[:, safe].transpose(1, 2, 0)) ** 2)
    step = node[beam.maps, t] + jnp.sum(jnp.where(done[None, :, None], pair, 0.0), axis=1)
    used = jnp.any(done[None, :, None]
                   & (beam.slots[:, :, None] == jnp.arange(dt)[None, None, :]), axis=1)
    total = jnp.where(used, jnp.inf, beam.cost[:, None] + step).reshape(-1)
    _, keep = jax.lax.top_k(-total, c)
    member, slot = keep // dt, (keep % dt).astype(jnp.int32)
    cost = jnp.where(jnp.arange(c) < size, total[keep], jnp.inf)
    return _Beam(beam.slots[member].at[:, t].set(slot), beam.maps[member], cost)


def match(src: Couplings, tgt: Couplings, amaps: Array, width: int, k: int) -> Matches:
    """The `k` best distinct injective slot assignments of the `ds <= dt` source variables
    (each with its best action map of `amaps` [n_am, n_sa]) by the invariants' squared
    mismatch (`mismatch`), found by a beam of `width` partial assignments over the source
    variables, the most strongly coupled first."""
    ds, dt = src.state.shape[0], tgt.state.shape[0]
    n_am = amaps.shape[0]
    # The most strongly coupled source variables go first: a variable that barely couples
    # ties in every slot, and early ties fill the beam with arbitrary choices.
    mass = (jnp.sum(jnp.abs(src.state), axis=0) + jnp.sum(jnp.abs(src.state), axis=1)
            + jnp.sum(jnp.abs(src.action), axis=0))
    order = jnp.argsort(-mass)
    src = Couplings(src.state[order][:, order], src.action[:, order])
    s_abs, t_abs = jnp.abs(src.state), jnp.abs(tgt.state)
    node = _node_costs(src, tgt, jnp.asarray(amaps))                  # [n_am, ds, dt]
    # One scanned step for every variable (one copy in the program): the beam has a fixed
    # number of rows, and each step's size (never more than the partial assignments there
    # are, so every survivor is valid) marks the rest as empty.
    sizes = _beam_sizes(n_am, ds, dt, width)
    c = max(n_am, sizes[-1])
    beam = _Beam(-jnp.ones((c, ds), jnp.int32), jnp.minimum(jnp.arange(c), n_am - 1),
                 jnp.where(jnp.arange(c) < n_am, 0.0, jnp.inf))
    beam, _ = jax.lax.scan(
        lambda b, ts: (_extend(s_abs, t_abs, node, b, *ts), None), beam,
        (jnp.arange(ds), jnp.asarray(sizes, jnp.int32)))
    slots = beam.slots[:sizes[-1], jnp.argsort(order)]                # source order again
    maps, cost = beam.maps[:sizes[-1]], beam.cost[:sizes[-1]]
    # One proposal per slot assignment: its best action map (the beam is sorted).
    same = jnp.all(slots[:, None, :] == slots[None, :, :], axis=2)
    earlier = jnp.tril(same, k=-1).any(axis=1)
    cost = jnp.where(earlier, jnp.inf, cost)
    k = min(k, cost.shape[0])
    _, top = jax.lax.top_k(-cost, k)
    return Matches(slots[top], maps[top], cost[top])


def mismatch(src: Couplings, tgt: Couplings, slots: Array, amap: Array) -> Array:
    """[] `match`'s cost of one assignment: `slots` [ds], action map `amap` [n_sa]."""
    chex.assert_rank([slots, amap], 1)
    state = jnp.sum((jnp.abs(src.state) - jnp.abs(tgt.state[slots][:, slots])) ** 2)
    return state + jnp.sum((jnp.abs(src.action) - jnp.abs(tgt.action[amap][:, slots])) ** 2)


def match_signs(src: Couplings, tgt: Couplings, slots: Array, amap: Array,
                sweeps: int = 2) -> Array:
    """[ds] float32 the signs that best agree with the signed invariants under `slots` [ds]
    and the action map `amap` [n_sa]: each action effect votes for its variable's sign, each
    strong coupling for the product of two signs; coordinate ascent from the confident
    action votes."""
    chex.assert_rank([slots, amap], 1)
    ds = slots.shape[0]
    field = jnp.sum(src.action * tgt.action[amap][:, slots], axis=0)         # [ds]
    tgt_state = tgt.state[slots][:, slots]
    # Only strong couplings vote: moderate ones are the nonlinear terms' shadow in a linear
    # fit and change with the data's spread.
    strong = lambda r: r * (jnp.abs(r) > STRONG)
    pair = strong(src.state) * strong(tgt_state)
    pair = (pair + pair.T) * (1.0 - jnp.eye(ds, dtype=pair.dtype))
    # Variables the actions barely move start undecided (0) and take their sign from their
    # strong couplings, so that a weak action vote cannot outvote a coupling chain.
    confident = jnp.abs(field) > 0.5 * jnp.max(jnp.abs(field))
    signs = jnp.where(confident, jnp.sign(field), 0.0)

    def update(i, s):
        x = field[i] + pair[i] @ s
        return s.at[i].set(jnp.where(x == 0, s[i], jnp.sign(x)))

    signs = jax.lax.fori_loop(0, sweeps * ds, lambda j, s: update(j % ds, s), signs)
    return jnp.where(signs == 0, 1.0, signs).astype(jnp.float32)
