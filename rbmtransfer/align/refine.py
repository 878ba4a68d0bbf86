"""`refined_mapping`: a continuous affine state map and a soft action assignment, refined
from the best candidates of `search_mapping` by gradient descent (optax).

Each of the search's `n_restarts` best candidates starts one restart (vmapped): its hard
map becomes an affine map `matrix @ s + offset` on the mapped target variables (by default
`matrix` keeps the candidate's slots, `structure="slots"`; `"full"` frees every entry) and
action logits (`4 x one-hot`). The loss is

- the search's dynamics score (`statemap.dynamics_error`, differentiable through the soft
  box weights and the expected model change under the soft action assignment), over as many
  target steps per source step as the starting candidate spans;
- `mmd_weight x` the squared maximum mean discrepancy (Gaussian kernel, unit bandwidth on
  standardised variables) between mapped source states and target states, on the mapped
  variables: a weak pull of the mapped states towards where the target lives;
- `cycle_weight x` an inverse-map cycle term (Zhang et al., ICLR 2021, without the
  adversary): a learned affine inverse `B` should give back the source state from its image,
  `|B(A s) - s|^2`, and the target state from its preimage (off by default);
- `anchor_weight x` the squared log-ratio of each source variable's scale (the column norm
  of `matrix`) to its starting value. The search chose its scales with the reward agreement
  first (a termination boundary pins a scale the dynamics leave free); the anchor keeps the
  refinement from trading that for a slightly lower dynamics error.

The winner among the restarts is the one with the lowest final training loss; nothing else
(no evaluation, no return) is looked at. `apply` takes the most probable target action of
each source action; the fallback and next-state options are the search's.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from rbmtransfer._checks import check_choice, check_key, check_positive
from rbmtransfer.align import search as _search
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics, ridge_dynamics
from rbmtransfer.mapping import Mapping

Array = jax.Array


class RefinedState(NamedTuple):
    """What `refined_mapping(...).fit` learns (a pytree).

    Attributes:
        statemap: the winning `StateMap` (hard, one-hot action rows).
        choice: the search candidate the winner started from (its `steps` are used).
        losses: [n_restarts] final training loss of every restart.
        winner: [] int32 index of the winning restart.
        search: the `SearchState` the restarts started from.
        informative: [] bool, the search's verdict against its null.
        model: the target `RidgeDynamics` (the search's).
        target_data: [n, 2dt+1] the real target triplets.
    """
    statemap: sm.StateMap
    choice: _search.Correspondence
    losses: Array
    winner: Array
    search: _search.SearchState
    informative: Array
    model: RidgeDynamics
    target_data: Array


class RefineSettings(NamedTuple):
    """Static settings of the refinement (hashable)."""
    n_restarts: int = 4
    steps: int = 200
    learning_rate: float = 1e-2
    mmd_weight: float = 0.1
    cycle_weight: float = 0.0
    anchor_weight: float = 10.0
    n_mmd_rows: int = 256
    n_rows: int = 300
    structure: str = "slots"


def _mmd2(x: Array, y: Array) -> Array:
    """[] squared MMD of rows `x` [n, d] and `y` [m, d], Gaussian kernel of unit bandwidth."""
    k = lambda a, b: jnp.exp(-0.5 * jnp.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1))
    return jnp.mean(k(x, x)) + jnp.mean(k(y, y)) - 2.0 * jnp.mean(k(x, y))


class _Params(NamedTuple):
    matrix: Array     # [dt, ds]
    offset: Array     # [dt]
    logits: Array     # [n_sa, n_ta]
    inverse: Array    # [ds, dt]
    inv_offset: Array  # [ds]


def _soft_map(p: _Params, mapped: Array, pattern: Array, offset_mask: Array) -> sm.StateMap:
    return sm.StateMap(p.matrix * pattern, p.offset * offset_mask, mapped,
                       jax.nn.softmax(p.logits, axis=-1))


def refine_core(key, source, target_data, source_task, source_params, target, target_params,
                search_settings, settings: RefineSettings, model: DynamicsModel) -> RefinedState:
    """Pure, jittable `fit` of `refined_mapping` (no host checks)."""
    k_search, k_refine = jax.random.split(check_key("key", key))
    st = _search.search_core(k_search, source, target_data, source_task, source_params,
                             target, target_params, search_settings, model)
    return refine_from_search(k_refine, st, source, target_data, source_task, source_params,
                              target, target_params, settings, model)


def refine_from_search(key, st: _search.SearchState, source, target_data, source_task,
                       source_params, target, target_params,
                       settings: RefineSettings = RefineSettings(),
                       model: DynamicsModel | None = None) -> RefinedState:
    """The refinement of a fitted search's best candidates (pure, jittable): what
    `refined_mapping(...).fit` does after its search, for a search already run."""
    model = ridge_dynamics() if model is None else model
    k_rows, k_mmd = jax.random.split(check_key("key", key))
    ds, dt = source_task.state_dim, target.state_dim
    n_ta = int(jnp.shape(target_params.action_values)[0])
    s_vals = jnp.asarray(source_params.action_values, jnp.float32)
    rows = sm.score_rows(k_rows, source, target_data, settings.n_rows, s_vals)
    r = min(settings.n_restarts, st.top.slots.shape[0])
    starts = jax.tree.map(lambda x: x[:r], st.top)

    # Standardisation of the MMD and cycle terms: the target data's state spread.
    t_states = target_data[:, :dt]
    t_mean, t_std = jnp.mean(t_states, 0), jnp.maximum(jnp.std(t_states, 0), 1e-6)
    s_states = source[:, :ds]
    s_std = jnp.maximum(jnp.std(s_states, 0), 1e-6)
    n_mmd = min(settings.n_mmd_rows, source.shape[0], target_data.shape[0])
    k_a, k_b = jax.random.split(k_mmd)
    mmd_src = s_states[jax.random.permutation(k_a, source.shape[0])[:n_mmd]]
    mmd_tgt = t_states[jax.random.permutation(k_b, target_data.shape[0])[:n_mmd]]

    def init(c: _search.Correspondence):
        smap = _search.to_statemap(c, dt, n_ta)
        if settings.structure == "slots":
            pattern = (smap.matrix != 0).astype(jnp.float32)
            offset_mask = jnp.zeros((dt,), jnp.float32)
        else:
            pattern = smap.mapped[:, None] * jnp.ones((1, ds), jnp.float32)
            offset_mask = smap.mapped
        inverse = jnp.where(smap.matrix.T != 0, 1.0 / jnp.where(smap.matrix.T != 0,
                                                                  smap.matrix.T, 1.0), 0.0)
        p = _Params(smap.matrix, smap.offset, 4.0 * smap.action_probs, inverse,
                    jnp.zeros((ds,), jnp.float32))
        return p, (smap.mapped, pattern, offset_mask), jnp.log(c.scales), c.steps

    def loss_fn(p: _Params, masks, log_scale0, steps):
        mapped, pattern, offset_mask = masks
        smap = _soft_map(p, mapped, pattern, offset_mask)
        loss = sm.dynamics_error(model, st.model, smap, rows, steps)
        m = mapped > 0
        if settings.mmd_weight > 0:
            img = jax.vmap(sm.map_states, (None, 0, 0))(smap, mmd_src, mmd_tgt)
            z = lambda x: jnp.where(m[None], (x - t_mean[None]) / t_std[None], 0.0)
            loss = loss + settings.mmd_weight * _mmd2(z(img), z(mmd_tgt))
        if settings.cycle_weight > 0:
            img = jax.vmap(sm.map_states, (None, 0, 0))(smap, mmd_src, mmd_tgt)
            back = img @ p.inverse.T + p.inv_offset[None]
            fwd = jax.vmap(sm.map_states, (None, 0, 0))(
                smap, mmd_tgt @ p.inverse.T + p.inv_offset[None], mmd_tgt)
            cyc = (jnp.mean(((back - mmd_src) / s_std[None]) ** 2)
                   + jnp.mean(jnp.where(m[None], ((fwd - mmd_tgt) / t_std[None]) ** 2, 0.0)))
            loss = loss + settings.cycle_weight * cyc
        if settings.anchor_weight > 0:
            col = jnp.sqrt(jnp.sum((p.matrix * pattern) ** 2, axis=0) + 1e-12)    # [ds]
            loss = loss + settings.anchor_weight * jnp.mean((jnp.log(col) - log_scale0) ** 2)
        return loss

    opt = optax.adam(settings.learning_rate)

    def run(c):
        p, mapped, log_scale0, steps = init(c)
        grad = jax.value_and_grad(loss_fn)

        def step(carry, _):
            p, o = carry
            value, g = grad(p, mapped, log_scale0, steps)
            upd, o = opt.update(g, o, p)
            return (optax.apply_updates(p, upd), o), value

        (p, _), _ = jax.lax.scan(step, (p, opt.init(p)), None, length=settings.steps)
        final = loss_fn(p, mapped, log_scale0, steps)
        return p, mapped, jnp.where(jnp.isfinite(final), final, jnp.inf)

    ps, masks, losses = jax.vmap(run)(starts)
    w = jnp.argmin(losses).astype(jnp.int32)
    p = jax.tree.map(lambda x: x[w], ps)
    mapped, pattern, offset_mask = (m[w] for m in masks)
    hard = jax.nn.one_hot(jnp.argmax(p.logits, axis=-1), n_ta, dtype=jnp.float32)
    smap = sm.StateMap(p.matrix * pattern, p.offset * offset_mask, mapped, hard)
    choice = jax.tree.map(lambda x: x[w], starts)
    return RefinedState(statemap=smap, choice=choice, losses=losses, winner=w, search=st,
                        informative=st.informative, model=st.model, target_data=target_data)


def refined_mapping(source, source_params, target, target_params, *, n_restarts: int = 4,
                    steps: int = 200, learning_rate: float = 1e-2, mmd_weight: float = 0.1,
                    cycle_weight: float = 0.0, anchor_weight: float = 10.0,
                    structure: str = "slots", next_state: str = "mapped",
                    fallback: str = "model_episodes",
                    model: DynamicsModel | None = None, name: str = "refined",
                    **search_kwargs) -> Mapping:
    """A `Mapping` that refines the search's best candidates continuously (module docstring).

    Args:
        source, source_params, target, target_params: the tasks (as `search_mapping`).
        n_restarts: search candidates refined (vmapped restarts).
        steps: Adam steps per restart.
        learning_rate: Adam's learning rate.
        mmd_weight, cycle_weight, anchor_weight: weights of the loss terms (>= 0).
        structure: "slots" (default): each source variable keeps the target variable its
          candidate gave it, with a continuous signed scale and no offset; "full": every
          mapped target variable an affine function of all source variables, with an
          offset. (On development seeds 100-103 of IP->CP, "full" mixed the pendulum's
          angle into the pole's angular velocity, and the free offsets tilted the pole by up
          to 0.1 rad: LSPI balanced the pole for about 50 steps on those samples.)
          The anchor default (10) was chosen on the same seeds: at 1 the dynamics term
          shrank the angle's scale from 0.77 to about 0.5 and LSPI balanced for 13 steps;
          at 10 the scale moved to about 0.65.
        next_state, fallback: as `search_mapping`.
        model: the target dynamics model (default `ridge_dynamics()`).
        name: the mapping's name.
        **search_kwargs: settings of the search the restarts start from (`search_mapping`).

    Returns:
        `Mapping` with `fit(key, source, target) -> RefinedState` and `apply`.
    """
    check_positive("n_restarts", n_restarts, integer=True)
    check_positive("steps", steps, integer=True)
    check_positive("learning_rate", learning_rate)
    for nm, v in (("mmd_weight", mmd_weight), ("cycle_weight", cycle_weight),
                  ("anchor_weight", anchor_weight)):
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0):
            raise ValueError(f"{nm} must be a number >= 0, got {v!r}")
    search_settings = _search.check_settings(_search.SearchSettings(
        next_state=next_state, fallback=fallback, **search_kwargs))
    check_choice("structure", structure, ("slots", "full"))
    settings = RefineSettings(n_restarts, steps, float(learning_rate), float(mmd_weight),
                              float(cycle_weight), float(anchor_weight), structure=structure)
    model = ridge_dynamics() if model is None else model

    def core(key, src, tgt, s_task, s_params, t_task, t_params, ss, mdl):
        return refine_core(key, src, tgt, s_task, s_params, t_task, t_params, ss, settings, mdl)

    return _search.hard_mapping(source, source_params, target, target_params, search_settings,
                                model, name, core)
