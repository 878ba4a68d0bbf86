"""`refined_mapping`: a continuous affine state map and a soft action assignment, refined
from the best candidates of `search_mapping` by gradient descent (optax).

Each of the search's `n_restarts` best candidates starts one restart (vmapped): its hard
map becomes an affine map `matrix @ s + offset` on the mapped target variables (by default
`matrix` keeps the candidate's slots, `structure="slots"`; `"full"` frees every entry) and
action logits (`4 x one-hot`). The loss is

- the search's dynamics score (`statemap.dynamics_error`, differentiable through the soft
  box weights and the expected model change under the soft action assignment), over as many
  target-model steps per source step as the starting candidate spans;
- `mmd_weight x` the squared maximum mean discrepancy (Gaussian kernel, unit bandwidth on
  standardised variables) between mapped source states and target states, on the mapped
  variables: a weak pull of the mapped states towards where the target lives;
- `cycle_weight x` an inverse-map cycle term (Zhang et al., ICLR 2021, without the
  adversary): a learned affine inverse `B` should give back the source state from its image,
  `|B(A s) - s|^2`, and the target state from its preimage (off by default);
- `anchor_weight x` the squared log-ratio of each source variable's scale (the column norm
  of `matrix`) to its starting value: the search chose its scales with the reward agreement
  first (a termination boundary pins a scale the dynamics leave free), and the anchor keeps
  the refinement from trading that for a slightly lower dynamics error.

The winner among the restarts is the one with the lowest final training loss; nothing else
(no evaluation, no return) is looked at. `apply` takes the most probable target action of
each source action; the fallback and next-state options are the search's.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rbmtransfer._checks import check_key
from rbmtransfer._config import check, field, in_range, one_of, positive, positive_int, record
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.adapter import statemap_mapping
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics, ridge_dynamics
from rbmtransfer.align.fallback import VERDICTS, with_fallback
from rbmtransfer.align.search.candidates import Correspondence, to_statemap
from rbmtransfer.align.search.search import SearchState, search_core
from rbmtransfer.align.search.settings import SearchConfig, check_settings, check_widths
from rbmtransfer.mapping import Mapping
from rbmtransfer.tasks.pair import TaskPair, pair_of

Array = jax.Array


class RefinedState(NamedTuple):
    """What `refined_mapping(...).fit` learns (a pytree).

    Attributes:
        statemap: the winning `StateMap` (hard, one-hot action rows).
        choice: the search candidate the winner started from (its `model_steps` are used).
        losses: [n_restarts] final training loss of every restart.
        winner: [] int32 index of the winning restart.
        search: the `SearchState` the restarts started from.
        informative: [] bool, the search's verdict against its null.
        ambiguous: [] bool, the search could not tell its choice from a rival.
        model: the target `RidgeDynamics` (the search's).
        target_data: [n, 2dt+1] the real target triplets.
    """
    statemap: sm.StateMap
    choice: Correspondence
    losses: Array
    winner: Array
    search: SearchState
    informative: Array
    ambiguous: Array
    model: RidgeDynamics
    target_data: Array


@record
class RefineConfig:
    """Static settings of the refinement (hashable; docs/design.md says how they were chosen).

    Attributes:
        n_restarts: search candidates refined (vmapped restarts).
        n_gradient_steps: Adam steps per restart.
        learning_rate: Adam's learning rate.
        mmd_weight, cycle_weight, anchor_weight: weights of the loss terms (>= 0).
        n_mmd_rows: source and target states of the MMD and cycle terms.
        n_rows: source triplets of the dynamics term.
        structure: "slots": each source variable keeps the target variable its candidate
          gave it, with a continuous signed scale and no offset; "full": every mapped target
          variable an affine function of all source variables, with an offset.
    """
    n_restarts: int = field(4, positive_int, static=True)
    n_gradient_steps: int = field(200, positive_int, static=True)
    learning_rate: float = field(1e-2, positive, static=True, convert=float)
    mmd_weight: float = field(0.1, in_range(0.0), static=True, convert=float)
    cycle_weight: float = field(0.0, in_range(0.0), static=True, convert=float)
    anchor_weight: float = field(10.0, in_range(0.0), static=True, convert=float)
    n_mmd_rows: int = field(256, positive_int, static=True)
    n_rows: int = field(300, positive_int, static=True)
    structure: str = field("slots", one_of("slots", "full"), static=True)


# The old name, which users' code may use.
RefineSettings = RefineConfig


def check_refine_settings(settings: RefineConfig, name: str = "settings") -> RefineConfig:
    """The settings, checked whole by their rules (at factory time); the weights as floats.
    Raises a ValueError naming the first bad field and what it expects."""
    return check(settings, RefineConfig, name)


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


class RefineData(NamedTuple):
    """What every restart's loss reads: rows, MMD samples and the standardisers."""
    rows: sm.ScoredTransitions
    mmd_src: Array    # [n_mmd, ds] source states
    mmd_tgt: Array    # [n_mmd, dt] target states
    t_mean: Array     # [dt] target state mean
    t_std: Array      # [dt] target state spread
    s_std: Array      # [ds] source state spread


class Restart(NamedTuple):
    """One restart's start: its parameters and what stays fixed while they move."""
    params: _Params
    mapped: Array       # [dt]
    pattern: Array      # [dt, ds] the entries of `matrix` that may move
    offset_mask: Array  # [dt]
    log_scale0: Array   # [ds] the starting scales (the anchor's reference)
    model_steps: Array  # [] int32


def _refine_data(key, source, target_data, source_params, settings: RefineConfig,
                 ds: int, dt: int) -> RefineData:
    """Draws the dynamics rows and the MMD samples; standardises by the data's spread."""
    k_rows, k_mmd = jax.random.split(check_key("key", key))
    rows = sm.scored_transitions(k_rows, source, target_data, settings.n_rows, source_params)
    t_states, s_states = target_data[:, :dt], source[:, :ds]
    n_mmd = min(settings.n_mmd_rows, source.shape[0], target_data.shape[0])
    k_a, k_b = jax.random.split(k_mmd)
    return RefineData(
        rows=rows,
        mmd_src=s_states[jax.random.permutation(k_a, source.shape[0])[:n_mmd]],
        mmd_tgt=t_states[jax.random.permutation(k_b, target_data.shape[0])[:n_mmd]],
        t_mean=jnp.mean(t_states, 0), t_std=jnp.maximum(jnp.std(t_states, 0), 1e-6),
        s_std=jnp.maximum(jnp.std(s_states, 0), 1e-6))


def _init_restart(c: Correspondence, dt: int, n_ta: int, structure: str) -> Restart:
    """The affine map and action logits of a hard candidate."""
    smap = to_statemap(c, dt, n_ta)
    ds = smap.matrix.shape[1]
    if structure == "slots":
        pattern = (smap.matrix != 0).astype(jnp.float32)
        offset_mask = jnp.zeros((dt,), jnp.float32)
    else:
        pattern = smap.mapped[:, None] * jnp.ones((1, ds), jnp.float32)
        offset_mask = smap.mapped
    nz = smap.matrix.T != 0
    inverse = jnp.where(nz, 1.0 / jnp.where(nz, smap.matrix.T, 1.0), 0.0)
    p = _Params(smap.matrix, smap.offset, 4.0 * smap.action_probs, inverse,
                jnp.zeros((ds,), jnp.float32))
    return Restart(p, smap.mapped, pattern, offset_mask, jnp.log(c.scales), c.model_steps)


def _soft_map(p: _Params, r: Restart) -> sm.StateMap:
    return sm.StateMap(p.matrix * r.pattern, p.offset * r.offset_mask, r.mapped,
                       jax.nn.softmax(p.logits, axis=-1))


def _cycle(p: _Params, smap: sm.StateMap, m: Array, data: RefineData) -> Array:
    """[] the inverse-map cycle term on the MMD samples (standardised)."""
    ms = jax.vmap(sm.map_states, (None, 0, 0))
    back = ms(smap, data.mmd_src, data.mmd_tgt) @ p.inverse.T + p.inv_offset[None]
    fwd = ms(smap, data.mmd_tgt @ p.inverse.T + p.inv_offset[None], data.mmd_tgt)
    return (jnp.mean(((back - data.mmd_src) / data.s_std[None]) ** 2)
            + jnp.mean(jnp.where(m[None], ((fwd - data.mmd_tgt) / data.t_std[None]) ** 2, 0.0)))


def _loss(p: _Params, r: Restart, data: RefineData, settings: RefineConfig,
          model: DynamicsModel, mstate: RidgeDynamics) -> Array:
    """[] the training loss of one restart (module docstring)."""
    smap = _soft_map(p, r)
    loss = sm.dynamics_error(model, mstate, smap, data.rows, r.model_steps)
    m = r.mapped > 0
    if settings.mmd_weight > 0:
        img = jax.vmap(sm.map_states, (None, 0, 0))(smap, data.mmd_src, data.mmd_tgt)
        z = lambda x: jnp.where(m[None], (x - data.t_mean[None]) / data.t_std[None], 0.0)
        loss = loss + settings.mmd_weight * _mmd2(z(img), z(data.mmd_tgt))
    if settings.cycle_weight > 0:
        loss = loss + settings.cycle_weight * _cycle(p, smap, m, data)
    if settings.anchor_weight > 0:
        col = jnp.sqrt(jnp.sum((p.matrix * r.pattern) ** 2, axis=0) + 1e-12)    # [ds]
        loss = loss + settings.anchor_weight * jnp.mean((jnp.log(col) - r.log_scale0) ** 2)
    return loss


def _run_restart(r: Restart, data: RefineData, settings: RefineConfig,
                 model: DynamicsModel, mstate: RidgeDynamics) -> tuple[_Params, Array]:
    """(final params, final loss, inf where not finite) of `n_gradient_steps` Adam steps."""
    opt = optax.adam(settings.learning_rate)
    grad = jax.value_and_grad(lambda p: _loss(p, r, data, settings, model, mstate))

    def adam_step(carry, _):
        p, o = carry
        value, g = grad(p)
        upd, o = opt.update(g, o, p)
        return (optax.apply_updates(p, upd), o), value

    (p, _), _ = jax.lax.scan(adam_step, (r.params, opt.init(r.params)), None,
                             length=settings.n_gradient_steps)
    final = _loss(p, r, data, settings, model, mstate)
    return p, jnp.where(jnp.isfinite(final), final, jnp.inf)


def refine_core(key, source, target_data, pair: TaskPair, settings: RefineConfig,
                search_settings: SearchConfig, model: DynamicsModel) -> RefinedState:
    """Pure, jittable `fit` of `refined_mapping` on the `TaskPair` `pair` (no host checks)."""
    k_search, k_refine = jax.random.split(check_key("key", key))
    st = search_core(k_search, source, target_data, pair, search_settings, model)
    return refine_from_search(k_refine, st, source, target_data, pair, settings, model)


def refine_from_search(key, st: SearchState, source, target_data, pair: TaskPair,
                       settings: RefineConfig = RefineConfig(),
                       model: DynamicsModel | None = None) -> RefinedState:
    """The refinement of a fitted search's best candidates (pure, jittable; `pair`: the
    `TaskPair`): what `refined_mapping(...).fit` does after its search, for a search
    already run."""
    source_task, source_params, target, target_params = pair
    model = ridge_dynamics() if model is None else model
    dt = target.state_dim
    n_ta = int(np.shape(target_params.action_values)[0])
    data = _refine_data(key, source, target_data, source_params, settings,
                        source_task.state_dim, dt)
    starts = jax.tree.map(lambda x: x[:settings.n_restarts], st.top)
    restarts = jax.vmap(lambda c: _init_restart(c, dt, n_ta, settings.structure))(starts)
    ps, losses = jax.vmap(lambda r: _run_restart(r, data, settings, model, st.model))(restarts)
    w = jnp.argmin(losses).astype(jnp.int32)
    p, r = jax.tree.map(lambda x: x[w], (ps, restarts))
    hard = jax.nn.one_hot(jnp.argmax(p.logits, axis=-1), n_ta, dtype=jnp.float32)
    smap = sm.StateMap(p.matrix * r.pattern, p.offset * r.offset_mask, r.mapped, hard)
    return RefinedState(statemap=smap, choice=jax.tree.map(lambda x: x[w], starts),
                        losses=losses, winner=w, search=st, informative=st.informative,
                        ambiguous=st.ambiguous,
                        model=st.model, target_data=target_data)


def refined_mapping(source, source_params=None, target=None, target_params=None,
                    settings: RefineConfig = RefineConfig(),
                    search_settings: SearchConfig = SearchConfig(), *,
                    model: DynamicsModel | None = None, name: str = "refined") -> Mapping:
    """A `Mapping` that refines the search's best candidates continuously (module docstring).

    Args:
        source, source_params, target, target_params: the tasks (as `search_mapping`), or a
          `TaskPair` as `source` in place of the four (the rest then by keyword).
        settings: `RefineConfig`, checked whole here.
        search_settings: `SearchConfig` of the search the restarts start from (its
          `next_state` and `fallback` are the refined mapping's too).
        model: the target dynamics model (default `ridge_dynamics()`).
        name: the mapping's name.

    Returns:
        `Mapping` with `fit(key, source, target) -> RefinedState` and `apply`.
    """
    pair = pair_of("refined_mapping", source, source_params, target, target_params)
    source, source_params, target, target_params = pair
    settings = check_refine_settings(settings)
    search_settings = check_settings(search_settings, "search_settings")
    check_widths(source.state_dim, target.state_dim)
    model = ridge_dynamics() if model is None else model

    inner = statemap_mapping(pair, refine_core, (settings, search_settings),
                             search_settings.next_state, model, name)
    return with_fallback(inner, target, target_params, search_settings.fallback, model=model,
                         decide=VERDICTS[search_settings.verdict])
