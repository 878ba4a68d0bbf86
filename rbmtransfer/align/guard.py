"""`guarded_mapping`: judge a mapping's transferred samples from target data only.

A mapping can be right and its samples still useless: source policy samples that never
reach the target's failure region hold no terminal row, and LSPI learns nothing about
failure from them. The guard wraps any `rbmtransfer.mapping.Mapping`. Its `apply` builds
candidate sets of the requested size from the same source rows (`CANDIDATES`;
`settings.candidates` picks those compared):

- "transferred": the inner mapping's output, as it is;
- "mixed": a random `mix_fraction` of those rows replaced by rows of "model_episodes";
- "target_data": real target triplets, in order, repeated to the size: the
  `target_samples` handed to `decide`/`apply` where given, else the fit's random target
  triplets;
- "model_episodes": uniform-random-action episodes in the fitted target model, started at
  the real target states and run until the target's `terminated` (as
  `rbmtransfer.align.model_task` runs them); nothing from the source.

Model-based policy selection: the target learner (LSPI, at most `lspi_iterations`) is
solved on each labelled candidate (every row, or the same `n_solve` random rows of each); each
greedy policy is rolled out for `horizon` steps in the fitted target model from `n_starts` real
target states (rows of the target data), with the target's own reward and termination.

The choice (`choose`) decides by what a set can teach first, then by the model returns. A
labelled set *teaches* when it holds a terminal row, a reward spread (`reward_std > 1e-6 *
(1 + |mean reward|)`), or a constant positive reward. LSPI's algebra says why: with a
constant reward r and no terminal row every action the set holds gets Q = r / (1 - gamma)
and the ridge pulls the actions it lacks to 0, so r > 0 makes the greedy policy imitate the
set's actions (gymnasium's and gymnax's Cart-Pole pay +1 a step), while r = 0 (L&P's reward
away from a failure) leaves the weights exactly 0 and r < 0 makes the policy shun the set's
actions. The eligible candidates are the compared ones that teach, if any does, else all
compared; among them the first in `CANDIDATES` order whose mean return is within
`min_gain` (relative) of the best eligible return is kept (ties go to the source). So a tie
of the model returns never keeps a set that cannot teach when another candidate can,
whichever candidate it is ("model_episodes" included). `GuardDecision.rule` says whether the
teaching rule changed the choice.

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
"""
from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime, tasks
from rbmtransfer._checks import (
    check_array,
    check_key,
    check_params,
    check_positive,
    check_task,
)
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.adapter import min_target_rows
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics, ridge_dynamics
from rbmtransfer.guard_settings import GuardLearner, GuardSettings
from rbmtransfer.mapping import Mapping
from rbmtransfer.rl.lspi import LSPIConfig, check_basis, check_config, lspi
from rbmtransfer.rl.policy import greedy_policy

Array = jax.Array

# In order of preference on a tie: source-informed first, then real target data, then the
# model's own (on IP->L&P dev seed 501 model episodes and real data tied in the model, and
# gave 6 and 3000 real steps).
CANDIDATES = ("transferred", "mixed", "target_data", "model_episodes")


class GuardState(NamedTuple):
    """What `fit` learns (a pytree; leading seed axis when vmapped).

    Attributes:
        inner: the inner mapping's state.
        model: the target `RidgeDynamics` fitted on the target triplets.
        target_data: [n, 2dt+1] the real random target triplets.
    """
    inner: Any
    model: RidgeDynamics
    target_data: Array


class GuardDecision(NamedTuple):
    """Why `decide` kept the set it kept (a pytree; leading seed axis when vmapped).

    Attributes:
        choice: [] int32 index into `CANDIDATES`.
        rule: [] int32, what decided (`choose`): 0 the model returns (the same choice as
          without the teaching rule); 1 the teaching rule (it excluded a set that cannot teach,
          `teaches`, that the returns alone would have kept).
        enabled: [] bool, False when the guard is off (then only the coverage is filled).
        model_returns: [4] mean return of each candidate's greedy policy in the model (NaN
          for a candidate not in `settings.candidates`; so are the next two).
        model_steps: [4] mean steps before the model's state terminated (or `horizon`).
        rollout_in_box: [4] share of those steps inside the model's data box.
        terminal_fraction: [4] share of terminal rows in each candidate set.
        reward_std: [4] standard deviation of each set's rewards.
        teaches: [4] bool, the set holds a terminal row, a reward spread or a constant
          positive reward (`choose`).
        real_terminal_fraction: [] the same for the real target triplets ("target_data").
        real_reward_std: [] likewise.
    """
    choice: Array
    rule: Array
    enabled: Array
    model_returns: Array
    model_steps: Array
    rollout_in_box: Array
    terminal_fraction: Array
    reward_std: Array
    teaches: Array
    real_terminal_fraction: Array
    real_reward_std: Array


class GuardedMapping(NamedTuple):
    """A `Mapping` (`name`, `fit`, `apply`) plus `decide(key, state, source,
    target_samples=None) -> (triplets [p, 2dt+1], GuardDecision)` (`apply` is
    `decide(...)[0]`) and `candidates(key, state, source, target_samples=None) -> [4, p,
    2dt+1]`, the sets `decide` chose from. `target_samples` [k, 2dt+1]: the real target
    triplets the user has (module docstring). `.mapping` is the plain `Mapping`."""
    name: str
    fit: Callable
    apply: Callable
    decide: Callable
    candidates: Callable

    @property
    def mapping(self) -> Mapping:
        return Mapping(self.name, self.fit, self.apply)


def check_settings(st: GuardSettings) -> GuardSettings:
    """Clear errors for bad settings (at factory time)."""
    if not isinstance(st, GuardSettings):
        raise ValueError(f"settings must be a GuardSettings, got {type(st).__name__}")
    if not isinstance(st.enabled, bool):
        raise ValueError(f"settings.enabled must be True or False, got {st.enabled!r}")
    for f in ("lspi_iterations", "n_starts", "horizon", "model_envs"):
        check_positive(f"settings.{f}", getattr(st, f), integer=True)
    if st.n_solve is not None:
        check_positive("settings.n_solve", st.n_solve, integer=True)
    mix = st.mix_fraction
    if isinstance(mix, bool) or not isinstance(mix, (int, float)) or not 0 < mix < 1:
        raise ValueError(f"settings.mix_fraction must be a number in (0, 1), got {mix!r}")
    gain = st.min_gain
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not (
            0 <= gain < math.inf):
        raise ValueError(f"settings.min_gain must be a finite number >= 0, got {gain!r}")
    cands = tuple(st.candidates) if isinstance(st.candidates, (tuple, list)) else None
    if (not cands or cands[0] != "transferred" or len(set(cands)) != len(cands)
            or len(cands) < 2 or any(c not in CANDIDATES for c in cands)
            or list(cands) != sorted(cands, key=CANDIDATES.index)):
        raise ValueError(f"settings.candidates must be 'transferred' and at least one of "
                         f"{CANDIDATES[1:]}, in that order, got {st.candidates!r}")
    return st._replace(candidates=cands)


# A reward spread below this (relative to 1 + |mean reward|) is float noise on a constant.
SPREAD_RTOL = 1e-6


def _coverage(tr) -> tuple[Array, Array, Array]:
    """([] share of terminal rows, [] reward standard deviation, [] bool teaches) of labelled
    `Transitions`: it teaches when it holds a terminal row, a reward spread, or a constant
    positive reward (which LSPI imitates; module docstring)."""
    term = jnp.mean(tr.terminated_t.astype(jnp.float32))
    mean, std = jnp.mean(tr.r_t), jnp.std(tr.r_t)
    spread = std > SPREAD_RTOL * (1.0 + jnp.abs(mean))
    return term, std, (term > 0) | spread | (mean > SPREAD_RTOL)


def _first_within(returns: Array, eligible: Array, min_gain: float) -> Array:
    """[] int32: the first eligible candidate within `min_gain * max|returns|` of the best
    eligible return (the scale is over every compared candidate)."""
    used = ~jnp.isnan(returns)
    best = jnp.max(jnp.where(eligible, returns, -jnp.inf))
    tol = min_gain * jnp.max(jnp.where(used, jnp.abs(returns), 0.0)) + 1e-6
    return jnp.argmax(eligible & (returns >= best - tol)).astype(jnp.int32)


def choose(returns: Array, min_gain: float, teaches: Array | None = None
           ) -> tuple[Array, Array]:
    """(choice [] int32, rule [] int32): which candidate to keep, and what decided.

    Args:
        returns: [c] model returns; NaN: not compared.
        min_gain: a later candidate replaces an earlier one only if it beats it by more than
          `min_gain * max|returns|`.
        teaches: [c] bool, the set holds a terminal row, a reward spread or a constant
          positive reward (`_coverage`; None: all do).

    Eligible are the compared candidates that teach, if any does, else all compared (so a set
    that cannot teach is kept only when none can). Among them the first (ties go to the
    earlier, more source-informed candidate) whose return is within the tolerance of the best
    eligible return. `rule` is 1 where the teaching rule changed the choice of the returns
    alone, else 0.

    Worked by hand: returns 26, 190, 200 keep the second (within 20 of 200); 195, -, 200 keep
    the first; a tie -1, -1, -1 where the first set teaches nothing keeps the second (rule 1).

    >>> [tuple(map(int, choose(jnp.array(r), 0.1, t))) for r, t in [
    ...     ([26.0, 190.0, 200.0], None), ([195.0, jnp.nan, 200.0], None),
    ...     ([-1.0, -1.0, -1.0], jnp.array([False, True, True]))]]
    [(1, 0), (0, 0), (1, 1)]
    """
    used = ~jnp.isnan(returns)
    plain = _first_within(returns, used, min_gain)
    if teaches is None:
        return plain, jnp.int32(0)
    good = used & teaches
    eligible = jnp.where(jnp.any(good), good, used)
    choice = _first_within(returns, eligible, min_gain)
    return choice, (choice != plain).astype(jnp.int32)


def _step(model: DynamicsModel, mstate: RidgeDynamics, s: Array, a: Array) -> Array:
    """[d] the model's next state from `s` [d] under action index `a` []."""
    onehot = jax.nn.one_hot(a, mstate.weights.shape[0], dtype=jnp.float32)
    return sm.model_step(model, mstate, s, onehot)


def model_episodes(key: Array, model: DynamicsModel, mstate: RidgeDynamics, target,
                   target_params, target_data: Array, n: int, num_envs: int) -> Array:
    """[n, 2dt+1] triplets of uniform-random-action episodes in the model, `num_envs` side by
    side, each started (and restarted on the target's `terminated` or horizon) at a random
    state of `target_data` [m, 2dt+1]; rows shuffled. `model_task.episode_triplets` in one
    small scan (a tenth of its compile time here)."""
    m, w = target_data.shape
    dt = (w - 1) // 2
    num_envs = min(num_envs, n)
    steps = -(-n // num_envs)
    values = jnp.asarray(target_params.action_values, jnp.float32)
    k0, k_a, k_r, k_order = jax.random.split(key, 4)
    starts = target_data[:, :dt]
    acts = jax.random.randint(k_a, (steps, num_envs), 0, values.shape[0])
    resets = jax.random.randint(k_r, (steps, num_envs), 0, m)
    step = jax.vmap(_step, (None, None, 0, 0))
    term = jax.vmap(target.terminated, (0, None))

    def body(carry, xs):
        s, t = carry
        a, r = xs
        s2 = step(model, mstate, s, a)
        done = term(s2, target_params) | (t + 1 >= target_params.max_steps)
        row = jnp.concatenate([s, values[a][:, None], s2], axis=1)
        return (jnp.where(done[:, None], starts[r], s2), jnp.where(done, 0, t + 1)), row

    s0 = starts[jax.random.randint(k0, (num_envs,), 0, m)]
    _, rows = jax.lax.scan(body, (s0, jnp.zeros((num_envs,), jnp.int32)), (acts, resets))
    return rows.reshape(steps * num_envs, w)[:n][jax.random.permutation(k_order, n)]


class _Guard(NamedTuple):
    """The static parts of one `guarded_mapping` (what its pure functions close over)."""
    mapping: Any
    target: Any
    target_params: Any
    learner: GuardLearner
    settings: GuardSettings
    model: DynamicsModel
    num_actions: int
    name: str

    @property
    def width(self) -> int:
        return 2 * self.target.state_dim + 1

    def label(self, triplets: Array):
        return tasks.label(triplets, self.target, self.target_params)


def _check_learner(learner, target) -> None:
    if not isinstance(learner, GuardLearner):
        raise ValueError(f"learner must be a GuardLearner(basis, config), got "
                         f"{type(learner).__name__}")
    check_basis(learner.basis, target.state_dim)
    if not isinstance(learner.config, LSPIConfig):
        raise ValueError(f"learner.config must be an LSPIConfig, got "
                         f"{type(learner.config).__name__}")
    check_config(learner.config)


def _rollout(g: _Guard, weights: Array, mstate: RidgeDynamics, starts: Array):
    """(mean return [], mean steps [], share of steps in the box []) of the greedy policy of
    `weights` run in the model from `starts` [k, dt]."""
    policy = greedy_policy(g.learner.basis, g.num_actions)
    lo, hi = mstate.low, mstate.high

    def body(carry, _):
        s, alive, ret, steps, inside = carry
        a = jax.vmap(policy, (None, 0))(weights, s)
        s2 = jax.vmap(_step, (None, None, 0, 0))(g.model, mstate, s, a)
        r = jax.vmap(g.target.reward, (0, 0, 0, None))(s, a, s2, g.target_params)
        done = jax.vmap(g.target.terminated, (0, None))(s2, g.target_params)
        live = alive.astype(jnp.float32)
        in_box = jnp.all((s >= lo[None]) & (s <= hi[None]), axis=1).astype(jnp.float32)
        carry = (jnp.where(alive[:, None], s2, s), alive & ~done,
                 ret + live * r.astype(jnp.float32), steps + live, inside + live * in_box)
        return carry, None

    n = starts.shape[0]
    zeros = jnp.zeros((n,), jnp.float32)
    init = (starts, jnp.ones((n,), bool), zeros, zeros, zeros)
    (_, _, ret, steps, inside), _ = jax.lax.scan(body, init, None, length=g.settings.horizon)
    return jnp.mean(ret), jnp.mean(steps), jnp.sum(inside) / jnp.maximum(jnp.sum(steps), 1)


def _judge(g: _Guard, sets, mstate: RidgeDynamics, starts: Array):
    """(returns [c], steps [c], in_box [c]) of the c labelled candidate sets (leaves
    [c, rows]): LSPI on each, its greedy policy rolled out in the model."""
    config = g.learner.config._replace(max_iterations=g.settings.lspi_iterations)

    # Seed by seed under an outer vmap: the decision is then the same computation as an
    # unbatched call, and a batched LSPI loop would run every seed as long as the slowest.
    @jax.custom_batching.sequential_vmap
    def judge(sets, mstate, starts):
        def one(tr):
            w = lspi(tr, g.learner.basis, g.num_actions, config).weights
            return _rollout(g, w, mstate, starts)
        return jax.lax.map(one, sets)

    return judge(sets, mstate, starts)


def _real(state: GuardState, target_samples: Array | None) -> Array:
    """[k, width] the real target triplets of "target_data": the user's, else the fit's."""
    return state.target_data if target_samples is None else target_samples


def _candidates(g: _Guard, key: Array, state: GuardState, out: Array,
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


def _decide(g: _Guard, key: Array, state: GuardState, out: Array,
            target_samples: Array | None = None):
    """(the kept set [n, width], `GuardDecision`) for the transferred `out` [n, width]."""
    st = g.settings
    real_term, real_std, _ = _coverage(g.label(_real(state, target_samples)))
    nan = jnp.full((len(CANDIDATES),), jnp.nan, jnp.float32)
    if not st.enabled:
        term, std, teach = _coverage(g.label(out))
        teaches = jnp.zeros((len(CANDIDATES),), bool).at[0].set(teach)
        return out, GuardDecision(jnp.int32(0), jnp.int32(0), jnp.array(False), nan, nan, nan,
                                  nan.at[0].set(term), nan.at[0].set(std), teaches, real_term,
                                  real_std)
    cands = _candidates(g, key, state, out, target_samples)
    n, m = out.shape[0], state.target_data.shape[0]
    k_rows, k_starts = jax.random.split(jax.random.fold_in(key, 1), 2)
    sets = jax.vmap(g.label)(cands)
    term, std, teaches = jax.vmap(_coverage)(sets)
    used = np.flatnonzero([c in st.candidates for c in CANDIDATES])
    sub = jax.tree.map(lambda x: x[used], sets)
    if st.n_solve is not None and st.n_solve < n:
        rows = jax.random.permutation(k_rows, n)[:st.n_solve]
        sub = jax.tree.map(lambda x: x[:, rows], sub)
    pick = jax.random.choice(k_starts, m, (st.n_starts,), replace=m < st.n_starts)
    starts = state.target_data[pick, :g.target.state_dim]
    returns, steps, in_box = (nan.at[used].set(x) for x in _judge(g, sub, state.model, starts))
    # Coverage is measured on the whole set, which is what the learner is handed.
    choice, rule = choose(returns, st.min_gain, teaches)
    return cands[choice], GuardDecision(choice, rule, jnp.array(True), returns, steps, in_box,
                                        term, std, teaches, real_term, real_std)


def _check_state(state) -> None:
    if not isinstance(state, GuardState):
        raise ValueError(f"state must be the GuardState of this mapping's fit, got "
                         f"{type(state).__name__}")


def _checked(g: _Guard, core: Callable) -> Callable:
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


def _fit(g: _Guard) -> Callable:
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
                    settings: GuardSettings = GuardSettings(),
                    model: DynamicsModel | None = None, name: str | None = None
                    ) -> GuardedMapping:
    """Wraps `mapping` with the guard (module docstring).

    Args:
        mapping: any `Mapping` (`fit(key, source, target)`, `apply(key, state, source)`).
        target, target_params: the target task (its `reward` and `terminated` label the sets
          and score the model rollouts).
        learner: `GuardLearner(basis, config)`, the target's own LSPI setting.
        settings: `GuardSettings`.
        model: the target dynamics model (default `ridge_dynamics()`).
        name: the mapping's name (default `"guarded_" + mapping.name`).

    Returns:
        `GuardedMapping`: `fit(key, source [m, ws], target [n, 2dt+1]) -> GuardState`,
        `apply(key, state, source [p, ws], target_samples=None) -> [p, 2dt+1]`,
        `decide(...) -> (triplets, GuardDecision)`; `target_samples` [k, 2dt+1]: real target
        triplets at the transfer's budget for the "target_data" fallback (module docstring).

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
    _check_learner(learner, target)
    name = f"guarded_{getattr(mapping, 'name', 'mapping')}" if name is None else name
    g = _Guard(mapping, target, target_params, learner, check_settings(settings),
               ridge_dynamics() if model is None else model, num_actions, name)
    decide = _checked(g, _decide)

    def apply(key, state, src, target_samples=None):
        if not g.settings.enabled:
            _check_state(state)
            return mapping.apply(key, state.inner, src)
        return decide(key, state, src, target_samples)[0]

    return GuardedMapping(name=name, fit=_fit(g), apply=apply, decide=decide,
                          candidates=_checked(g, _candidates))


def _verdict(d: GuardDecision, used: list[int], no_failure: bool) -> str:
    """The first clause of `describe_guard`: what the guard kept, and which rule decided."""
    c = int(d.choice)
    if int(d.rule) == 1:
        mute = [CANDIDATES[i] for i in used if not bool(d.teaches[i])]
        sets = " and ".join(f"the {m} set" for m in mute)
        verb, have = ("never shows", "has") if len(mute) == 1 else ("never show", "have")
        why = (f"by the teaching rule: {sets} {verb} the learner a failure and {have} no "
               f"reward spread or positive reward to imitate, and another candidate does, so "
               f"in a tie of the model returns (within min_gain) the guard passed it over")
        return (f"guard kept the transferred set {why}" if c == 0 else
                f"guard REFUSED the transferred set and used the {CANDIDATES[c]} set {why}")
    if c != 0:
        return (f"guard REFUSED the transferred set and used the {CANDIDATES[c]} set by the "
                f"model returns: in the fitted target model the transferred set's policy "
                f"does worse")
    verdict = ("guard kept the transferred set by the model returns: in the fitted target "
               "model its policy does as well as any candidate's")
    if no_failure and bool(d.teaches[0]) and float(d.reward_std[0]) > SPREAD_RTOL:
        verdict += (f"; it shows no failure, but its rewards spread (std "
                    f"{float(d.reward_std[0]):.3g}), so LSPI can still rank its states")
    elif no_failure and bool(d.teaches[0]):
        verdict += ("; it shows no failure, but its constant positive reward makes LSPI "
                    "imitate its actions")
    elif no_failure:
        verdict += "; it shows no failure and no reward spread, but neither does any candidate"
    return verdict


def describe_guard(decision: GuardDecision) -> str:
    """The guard's decision and its reasons in plain words (host side, one seed).

    It says which rule decided (`GuardDecision.rule`), and never says that the guard kept a
    set together with "it never shows the learner a failure": a kept set with no terminal row
    either has a reward spread or no candidate teaches, and is worded as such."""
    d = jax.tree.map(np.asarray, decision)
    if d.choice.ndim:
        raise ValueError(f"describe_guard takes one seed's decision, got a choice of shape "
                         f"{d.choice.shape} (index the seed axis first)")
    pct = lambda x: f"{100 * float(x):.1f}%"
    cover = (f"the transferred set holds {pct(d.terminal_fraction[0])} terminal rows and reward "
             f"spread {float(d.reward_std[0]):.3g}, against {pct(d.real_terminal_fraction)} and "
             f"{float(d.real_reward_std):.3g} in the real target samples")
    model_term = d.terminal_fraction[CANDIDATES.index("model_episodes")]
    if bool(d.enabled):
        cover += f" and {pct(model_term)} terminal rows in the model episodes"
    can_fail = float(d.real_terminal_fraction) > 0 or (bool(d.enabled) and model_term > 0)
    no_failure = float(d.terminal_fraction[0]) == 0 and can_fail
    if no_failure and not (bool(d.enabled) and int(d.choice) == 0):
        cover += ": it never shows the learner a failure"
    if not bool(d.enabled):
        return f"guard off: the transferred set is used as it is ({cover})."
    used = [i for i in range(len(CANDIDATES)) if not np.isnan(d.model_returns[i])]
    rets = ", ".join(f"{CANDIDATES[i]} {float(d.model_returns[i]):.3g}" for i in used)
    box = ", ".join(f"{CANDIDATES[i]} {100 * float(d.rollout_in_box[i]):.0f}%" for i in used)
    trust = f"the rollouts' steps inside the model's data box (where it is trusted): {box}"
    verdict = _verdict(d, used, no_failure)
    if not any(bool(d.teaches[i]) for i in used):
        verdict += " (no candidate teaches: the model returns alone decided)"
    return f"{verdict} (mean model returns: {rets}); {cover}; {trust}."
