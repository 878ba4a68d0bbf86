"""`guarded_mapping`: any mapping wrapped by the guard (its fit, candidates and decision)."""
from __future__ import annotations

from typing import Callable

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime
from rbmtransfer._checks import check_array, check_key, check_params, check_task
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.adapter import min_target_rows
from rbmtransfer.align.dynamics import DynamicsModel, ridge_dynamics
from rbmtransfer.guard.choice import admissible, best_of, choose, coverage, paired_noise
from rbmtransfer.guard.episodes import model_episodes
from rbmtransfer.guard.judge import judge
from rbmtransfer.guard.settings import (
    CANDIDATES,
    REFUSED_BY_MAPPING,
    SOURCE_INFORMED,
    GuardConfig,
    GuardLearner,
    check_learner,
    check_settings,
)
from rbmtransfer.guard.state import GuardDecision, GuardedMapping, GuardState, GuardStatic
from rbmtransfer.mapping import transfers

Array = jax.Array


def _real(state: GuardState, target_samples: Array | None) -> Array:
    """[k, width] the real target triplets of "target_data": the user's, else the fit's."""
    return state.target_data if target_samples is None else target_samples


def _candidates(g: GuardStatic, key: Array, state: GuardState, out: Array,
                target_samples: Array | None = None) -> Array:
    """[4, n, width] the candidate sets (`CANDIDATES`) around the transferred `out` [n, width]
    ("target_data" from `target_samples` [k, width] where given)."""
    n = out.shape[0]
    k_fb, k_mix = jax.random.split(jax.random.fold_in(key, 0), 2)
    fallback = model_episodes(k_fb, g.model, state.model, g.target, g.target_params,
                              state.target_data, n, g.settings.model_envs)
    take = jax.random.permutation(k_mix, n) < round(g.settings.mix_fraction * n)
    mixed = jnp.where(take[:, None], fallback, out)
    real = sm.tile_rows(_real(state, target_samples), n)
    cands = jnp.stack([out, mixed, real, fallback])
    chex.assert_shape(cands, (len(CANDIDATES), n, g.width))
    return cands


def _decide(g: GuardStatic, key: Array, state: GuardState, out: Array,
            target_samples: Array | None = None):
    """(the kept set [n, width], `GuardDecision`) for the transferred `out` [n, width]."""
    st = g.settings
    real_term, real_std, _, _ = coverage(g.label(_real(state, target_samples)))
    nan = jnp.full((len(CANDIDATES),), jnp.nan, jnp.float32)
    if not st.enabled:
        term, std, teach, hold = coverage(g.label(out), g.num_actions)
        teaches = jnp.zeros((len(CANDIDATES),), bool).at[0].set(teach)
        holds = jnp.zeros((len(CANDIDATES),), bool).at[0].set(hold)
        return out, GuardDecision(jnp.int32(0), jnp.int32(0), jnp.array(False), nan, nan, nan,
                                  nan.at[0].set(term), nan.at[0].set(std), teaches, holds,
                                  real_term, real_std, nan)
    cands = _candidates(g, key, state, out, target_samples)
    n, m = out.shape[0], state.target_data.shape[0]
    k_rows, k_starts = jax.random.split(jax.random.fold_in(key, 1), 2)
    sets = jax.vmap(g.label)(cands)
    # Coverage is measured on the whole set, which is what the learner is handed.
    term, std, teaches, holds = jax.vmap(lambda s: coverage(s, g.num_actions))(sets)
    used = np.flatnonzero([c in st.candidates for c in CANDIDATES])
    sub = jax.tree.map(lambda x: x[used], sets)
    if st.n_solve is not None and st.n_solve < n:
        rows = jax.random.permutation(k_rows, n)[:st.n_solve]
        sub = jax.tree.map(lambda x: x[:, rows], sub)
    pick = jax.random.choice(k_starts, m, (st.n_starts,), replace=m < st.n_starts)
    starts = state.target_data[pick, :g.target.state_dim]
    per_start, steps, in_box = judge(g, sub, state.model, starts)
    per_start = jnp.full((len(CANDIDATES), st.n_starts), jnp.nan).at[used].set(per_start)
    returns = jnp.mean(per_start, axis=1)
    steps, in_box = nan.at[used].set(steps), nan.at[used].set(in_box)
    # A transfer the inner mapping itself refused is its fallback's samples: nothing from the
    # source, so no claim to the source's place in a tie. The choice is then among the rest.
    # (Where only "mixed" is compared beside it, nothing else is left: the refusal is moot.)
    informed = np.array([c in SOURCE_INFORMED for c in CANDIDATES])
    rest = any(c in st.candidates and not informed[i] for i, c in enumerate(CANDIDATES))
    excluded = ~transfers(g.mapping, state.inner) & rest
    open_ = ~(excluded & informed)
    per_choice = jnp.where(open_[:, None], per_start, jnp.nan)
    returns_choice = jnp.mean(per_choice, axis=1)
    choice, rule = choose(returns_choice, st.min_gain, teaches, per_choice, holds)
    rule = jnp.where(excluded, REFUSED_BY_MAPPING, rule).astype(jnp.int32)
    noise = paired_noise(per_start, best_of(returns_choice, admissible(
        ~jnp.isnan(returns_choice), teaches, holds)))
    return cands[choice], GuardDecision(choice, rule, jnp.array(True), returns, steps, in_box,
                                        term, std, teaches, holds, real_term, real_std, noise)


def _check_state(state) -> None:
    if not isinstance(state, GuardState):
        raise ValueError(f"state must be the GuardState of this mapping's fit, got "
                         f"{type(state).__name__}")


def _checked(g: GuardStatic, core: Callable) -> Callable:
    """`run(key, state, source, target_samples=None)`: host checks, the inner mapping's
    apply, then `core(g, guard_key, state, transferred, target_samples)`, jitted (under an
    outer `vmap` too: one batched program)."""
    core_jit = _runtime.jit(lambda *a: core(g, *a))
    min_rows = min_target_rows(g.target.state_dim)

    def run(key, state, src, target_samples=None):
        _check_state(state)
        src = check_array("source", src, ndim=2, min_len=1)
        check_array("state.target_data", state.target_data, ndim=2, shape=(None, g.width),
                    min_len=min_rows)
        if target_samples is not None:
            target_samples = check_array("target_samples", target_samples, ndim=2,
                                         shape=(None, g.width), min_len=1)
        # The inner mapping gets the key as it is (and runs as it would alone), so the
        # transferred candidate is its own output; the guard's streams use a fold of it.
        guard_key = jax.random.fold_in(check_key("key", key), 0x6A2D)
        out = g.mapping.apply(key, state.inner, src)
        if out.shape != (src.shape[0], g.width):
            raise ValueError(f"mapping {g.name!r}: the inner mapping's apply returned shape "
                             f"{tuple(out.shape)}, expected ({src.shape[0]}, {g.width}) "
                             "target triplets")
        return core_jit(guard_key, state, out, target_samples)
    return run


def _fit(g: GuardStatic) -> Callable:
    """`fit(key, source, target) -> GuardState`: the inner fit and the target model."""
    # The action values are made inside the program: a guard built inside a caller's trace
    # (`transfer.algorithm1` under jit) must close over no array of that trace.
    fit_model_jit = _runtime.jit(lambda tgt: g.model.fit(
        tgt, jnp.asarray(g.target_params.action_values, jnp.float32)))
    min_rows = min_target_rows(g.target.state_dim)

    def fit(key, src, tgt):
        tgt = check_array("target", tgt, ndim=2, shape=(None, g.width), min_len=min_rows)
        src = check_array("source", src, ndim=2)
        # The inner mapping fits as it would alone (its own checks and compile).
        inner = g.mapping.fit(key, src, tgt)
        mstate = fit_model_jit(tgt)
        return GuardState(inner, mstate, tgt)
    return fit


def guarded_mapping(mapping, target, target_params, learner: GuardLearner,
                    settings: GuardConfig = GuardConfig(),
                    model: DynamicsModel | None = None, name: str | None = None
                    ) -> GuardedMapping:
    """Wraps `mapping` with the guard.

    Its `apply` builds candidate sets of the requested size from the same source rows
    (`CANDIDATES`; `settings.candidates` picks those compared):

    - "transferred": the inner mapping's output, as it is;
    - "mixed": a random `mix_fraction` of those rows replaced by rows of "model_episodes";
    - "target_data": real target triplets, in order, repeated to the size: the
      `target_samples` handed to `decide`/`apply` where given, else the fit's random target
      triplets;
    - "model_episodes": uniform-random-action episodes in the fitted target model, started at
      the real target states and run until the target's `terminated` (as
      `rbmtransfer.align.model_task` runs them); nothing from the source.

    Model-based policy selection: the target learner (LSPI, at most `lspi_iterations`) is
    solved on each labelled candidate (every row, or the same `n_solve` random rows of
    each); each greedy policy is rolled out for `horizon` steps in the fitted target model
    from `n_starts` real target states (rows of the target data), with the target's own
    reward and termination.

    The choice (`choose`) decides by the model returns, and by what a set can teach only
    among returns the model cannot tell apart. A labelled set *teaches* (`coverage`) when it
    holds a terminal row, a reward spread (`reward_std > 1e-6 * (1 + |mean reward|)`), or a
    constant reward other than 0, and a row of each of the target's `num_actions` actions
    unless every reward in it is positive. LSPI's algebra says why: with a constant reward r
    and no terminal row every action the set holds gets Q = r / (1 - gamma) and the ridge
    pulls what the set never saw (actions it lacks, states it never visited) to Q ~ 0. So
    r > 0 makes the greedy policy imitate the set's actions (gymnasium's and gymnax's
    Cart-Pole pay +1 a step); r < 0 leads it out of the states the set visited, which is how
    random samples with no goal row solve gymnasium's Mountain Car and Acrobot (-1 a step);
    and r = 0 (L&P's reward away from a failure) leaves the weights exactly 0. The same pull
    makes a set that lacks an action useless wherever its held actions' Q is below 0: on
    Mountain Car 3D (-1 a step) the greedy policy takes the missing action from the first
    step, goal rows or not. Admissible are the compared candidates that hold every action or
    teach without one, if any does, else all compared; tied are the admissible ones whose
    mean return is within `min_gain` (relative) of the best admissible return, or within the
    paired 95% interval of its difference from it over the `n_starts` model starts (the model
    returns' own noise); among the tied the first in `CANDIDATES` order that teaches is kept,
    else the first (ties go to the source). So a tie of the model returns never keeps a set
    that cannot teach when a tied candidate can, whichever candidate it is
    ("model_episodes" included), nor one that lacks an action when another holds them all.
    `GuardDecision.holds_actions` [4] records which sets hold every action. Where the inner
    mapping's own verdict refuses the transfer (`Mapping.verdict`, e.g. the search's null
    test), its output is its fallback's samples, which owe nothing to the source:
    "transferred" and "mixed" are then not chosen from (their model returns are still
    recorded), and a tie goes to "target_data". `GuardDecision.rule` says which rule decided
    (`RULES`).

    The fallback is no worse than not transferring. With `target_samples` (the real target
    samples the user has at the transfer's budget, e.g. the random samples they would otherwise
    learn from), a refusal to "target_data" hands the learner exactly those samples: the
    no-transfer baseline itself, so the guarded set can lose to it only through a kept
    "transferred" or "model_episodes" set. Without them, "target_data" is the fit's random target
    triplets, which should then be drawn the way the user would draw their random samples (on
    L&P from few environments, so that episodes run long enough to fail; `rbmtransfer run
    matrix` hands in its `random` row). Only target data decides: no real rollout and no LSPI
    result on the real target.

    The model is fitted on the random target triplets and is trusted inside the box of their
    states (`RidgeDynamics.low`/`high`); outside it the polynomial extrapolates (and is clipped
    one box-width out). `GuardDecision.rollout_in_box` records the share of each rollout's
    steps inside that box, beside the coverage of each set (terminal rows, reward spread)
    against the real random target samples. `describe_guard` says all of it in words.

    Args:
        mapping: any `Mapping` (`fit(key, source, target)`, `apply(key, state, source)`).
        target, target_params: the target task (its `reward` and `terminated` label the sets
          and score the model rollouts).
        learner: `GuardLearner(basis, config)`, the target's own LSPI setting.
        settings: `GuardConfig`.
        model: the target dynamics model (default `ridge_dynamics()`).
        name: the mapping's name (default `"guarded_" + mapping.name`).

    Returns:
        `GuardedMapping`: `fit(key, source [m, ws], target [n, 2dt+1]) -> GuardState`,
        `apply(key, state, source [p, ws], target_samples=None) -> [p, 2dt+1]`,
        `decide(...) -> (triplets, GuardDecision)`; `target_samples` [k, 2dt+1]: real target
        triplets at the transfer's budget for the "target_data" fallback (above).

    Raises:
        ValueError: (at once) a bad mapping, task, params, learner or settings; (in `fit`
          and `decide`, before any compile) target triplets or `target_samples` of the wrong
          width or too few, non-finite values, a bad key, a state not from `fit`.
    """
    if not all(callable(getattr(mapping, f, None)) for f in ("fit", "apply")):
        raise ValueError(f"mapping must be a Mapping with callable fit and apply, got "
                         f"{type(mapping).__name__}")
    check_task("target", target)
    num_actions = check_params("target_params", target_params)
    check_learner(learner, target)
    name = f"guarded_{getattr(mapping, 'name', 'mapping')}" if name is None else name
    g = GuardStatic(mapping, target, target_params, learner, check_settings(settings),
               ridge_dynamics() if model is None else model, num_actions, name)
    decide = _checked(g, _decide)

    def apply(key, state, src, target_samples=None):
        if not g.settings.enabled:
            _check_state(state)
            return mapping.apply(key, state.inner, src)
        return decide(key, state, src, target_samples)[0]

    return GuardedMapping(name=name, fit=_fit(g), apply=apply, decide=decide,
                          candidates=_checked(g, _candidates))
