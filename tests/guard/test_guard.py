"""The transfer guard (`rbmtransfer.guard`): it judges the transferred samples from
target data only, refuses (or mixes) samples that never show a failure, keeps samples that
do, prefers in a tie the set that can teach, falls back to the user's own target samples,
decides the same under jit, vmap and eager, and is off when asked."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import guard, tasks, transfer
from rbmtransfer.jobs.validate import LP_CONFIG
from rbmtransfer.mapping import Mapping
from rbmtransfer.rl.basis import cartpole_basis, lp_pendulum_basis
from rbmtransfer.rl.lspi import LSPIConfig

CP, CPP = tasks.make("cartpole")
LEARNER = guard.GuardLearner(cartpole_basis(), LSPIConfig(gamma=0.95, max_iterations=20))
# Small sizes keep the file fast; the decision does not depend on them here.
SETTINGS = guard.GuardConfig(n_solve=1000, lspi_iterations=8, n_starts=16, horizon=100)
N = 1000
# The model's returns are means over 16 starts of 100-step rollouts (100 x 16 rewards) of
# the greedy policy of 8 LSPI iterations, each summing 1000 rows (8 x 1000).
RETURN_TERMS = 8 * SETTINGS.n_solve + SETTINGS.horizon * SETTINGS.n_starts


def choice_scores(returns, choice):
    """(threshold, score) of `guard.choose`'s closest call: the choice is the first candidate
    whose return is at least `best - min_gain * max|returns|`, so it turns on the chosen
    candidate's and the earlier ones' returns against that threshold."""
    r = np.asarray(returns, np.float64)
    used = ~np.isnan(r)
    threshold = r[used].max() - (SETTINGS.min_gain * np.abs(r[used]).max() + 1e-6)
    near = [i for i in range(int(choice) + 1) if used[i]]
    closest = min(near, key=lambda i: abs(r[i] - threshold))
    return threshold, r[closest]

# An exact mapping: Cart-Pole triplets into Cart-Pole, as they are. Its verdict reads its
# state (0 from `fit`: it transfers), so a test can hand the same program a refusing state.
IDENTITY = Mapping("identity", lambda key, src, tgt: jnp.zeros(()),
                   lambda key, state, src: src, verdict=lambda state: state < 0.5)


def balancing(_, s):
    """A PD controller that keeps the pole upright: its samples never fail."""
    return jnp.where(s[2] + 0.2 * s[3] + 0.01 * s[0] + 0.05 * s[1] > 0, 2, 0).astype(jnp.int32)


@pytest.fixture(scope="module")
def data():
    k_t, k_pol, k_rand = jax.random.split(jax.random.key(11), 3)
    tgt = transfer.random_triplets(k_t, CP, CPP, 600)
    confined = tasks.to_triplets(transfer.policy_transitions(k_pol, CP, CPP, balancing, None,
                                                             N), CPP)
    # Random episodes of 16 environments run until they fail: they cover the failures.
    covering = tasks.to_triplets(tasks.random_transitions(k_rand, CP, CPP, N, num_envs=16),
                                 CPP)
    return tgt, confined, covering


@pytest.fixture(scope="module")
def guarded():
    return guard.guarded_mapping(IDENTITY, CP, CPP, LEARNER, SETTINGS)


def test_samples_that_never_fail_are_refused_or_mixed(data, guarded):
    tgt, confined, _ = data
    assert float(np.max(np.abs(confined[:, [2, 7]]))) < 0.15    # never near the 0.21 edge
    st = guarded.fit(jax.random.key(0), confined, tgt)
    out, dec = guarded.decide(jax.random.key(1), st, confined)
    assert int(dec.choice) != 0
    tol.exact(dec.terminal_fraction[0], 0.0)  # no terminal label in the copied rows
    assert float(dec.terminal_fraction[int(dec.choice)]) > 0.0
    ret = np.asarray(dec.model_returns)
    assert ret[int(dec.choice)] > 1.1 * ret[0]
    # Cart-Pole rewards spread (cos theta): the model returns decided, not the teaching rule.
    assert bool(dec.teaches[0]) and int(dec.rule) == 0
    cands = guarded.candidates(jax.random.key(1), st, confined)
    # decide's program and candidates' build the sets: the chosen one (model episodes
    # here) holds rows of up to 63 chained model steps (1000 rows by 16 envs), each a sum
    # of 35 cubic monomials times their weights.
    tol.same_math(out, cands[int(dec.choice)], terms=63 * 35)
    words = guard.describe_guard(dec)
    assert "REFUSED" in words and "never shows the learner a terminal state" in words


def test_samples_that_cover_the_failures_are_used_as_they_are(data, guarded):
    tgt, _, covering = data
    st = guarded.fit(jax.random.key(0), covering, tgt)
    out, dec = guarded.decide(jax.random.key(1), st, covering)
    assert float(dec.terminal_fraction[0]) > 0.02
    assert int(dec.choice) == 0, guard.describe_guard(dec)
    tol.exact(out, covering)  # the identity mapping's rows, kept as they are
    words = guard.describe_guard(dec)
    assert "kept the transferred set" in words and "never shows" not in words


def _without_action_1(covering_key):
    """N random Cart-Pole triplets (16 environments, with failures) none of which pushes 0
    (action 1 of 3): a set that lacks one of the target's actions."""
    rows = tasks.to_triplets(tasks.random_transitions(covering_key, CP, CPP, 2 * N,
                                                      num_envs=16), CPP)
    keep = np.flatnonzero(np.asarray(rows[:, 4]) != 0.0)[:N]
    assert keep.size == N
    return rows[keep]


def test_a_set_that_lacks_an_action_is_kept_only_where_every_reward_is_positive(data, guarded):
    tgt = data[0]
    lacking = _without_action_1(jax.random.key(12))
    # Cart-Pole's cos(theta) > 0 on every row: the missing action stays below the held ones.
    st = guarded.fit(jax.random.key(0), lacking, tgt)
    _, dec = guarded.decide(jax.random.key(1), st, lacking)
    tol.exact([bool(dec.holds_actions[0]), bool(dec.teaches[0])], [False, True])
    assert bool(np.all(np.asarray(dec.holds_actions)[[2, 3]]))
    # The same rows on a Cart-Pole that pays -1 a step: they cannot teach (whatever their
    # failure rows), and the real target data holds every action, so they are never kept.
    cost = tasks.make_task("cartpole_cost", 4, tasks.cartpole.dynamics,
                           lambda s, a, s2, p: jnp.float32(-1.0), tasks.cartpole.terminated,
                           CP.reset)
    g = guard.guarded_mapping(IDENTITY, cost, CPP, LEARNER, SETTINGS)
    _, dec = g.decide(jax.random.key(1), g.fit(jax.random.key(0), lacking, tgt), lacking)
    words = guard.describe_guard(dec)
    assert float(dec.terminal_fraction[0]) > 0
    tol.exact([bool(dec.holds_actions[0]), bool(dec.teaches[0])], [False, False])
    assert int(dec.choice) != 0, words
    assert "lacks one of the target's actions" in words and "kept" not in words


def test_a_transfer_the_mapping_refused_is_never_kept(data, guarded):
    tgt, _, covering = data
    st = guarded.fit(jax.random.key(0), covering, tgt)
    _, kept = guarded.decide(jax.random.key(1), st, covering)
    assert int(kept.choice) == 0  # the same rows, transferred: kept (test above)
    # The same rows where the mapping's verdict says they are its fallback's samples.
    refused = st._replace(inner=jnp.ones(()))
    out, dec = guarded.decide(jax.random.key(1), refused, covering)
    assert guard.CANDIDATES[int(dec.choice)] not in guard.SOURCE_INFORMED
    assert guard.RULES[int(dec.rule)] == "refused_by_mapping"
    cands = guarded.candidates(jax.random.key(1), refused, covering)
    tol.same_math(out, cands[int(dec.choice)], terms=63 * 35)
    # The model returns are the same programs on the same sets: only the choice moved.
    tol.same_program(dec.model_returns, kept.model_returns)
    words = guard.describe_guard(dec)
    assert "REFUSED" in words and "the mapping itself refused to transfer" in words


def test_same_decision_under_jit_vmap_and_eager(data, guarded):
    tgt, confined, covering = data
    src = jnp.stack([confined, covering])
    keys = jax.random.split(jax.random.key(5), 2)
    states = jax.vmap(guarded.fit, (0, 0, None))(keys, src, tgt)
    _, batched = jax.vmap(guarded.decide)(keys, states, src)
    jitted = jax.jit(guarded.decide)
    for i in range(2):
        st = guarded.fit(keys[i], src[i], tgt)
        _, eager = guarded.decide(keys[i], st, src[i])
        _, jit = jitted(keys[i], st, src[i])
        threshold, closest = choice_scores(eager.model_returns, eager.choice)
        for other in (jit, jax.tree.map(lambda x: x[i], batched)):
            # The decision: a choice by the model returns, with its margin over rounding.
            # (The returns themselves are LSPI solves and greedy rollouts, whose discrete
            # steps two programs' rounding can change: compared through the choice only.)
            tol.same_choice(other.choice, eager.choice, best=threshold, runner_up=closest,
                            terms=RETURN_TERMS)
            # The sets it judged, an earlier float stage: their rewards' spread (cos theta of
            # magnitude 1, a std over 1000 rows; the real set's over 600).
            tol.same_math(other.reward_std, eager.reward_std, terms=N, scale=1.0)
            tol.same_math(other.real_reward_std, eager.real_reward_std, terms=600, scale=1.0)
    # The two sources get different verdicts, so agreement is not a constant.
    assert int(batched.choice[0]) != 0 and int(batched.choice[1]) == 0


def test_guard_off_returns_the_inner_output_exactly(data):
    tgt, confined, _ = data
    inner = Mapping("noisy", lambda key, src, tgt: jnp.float32(0.5),
                    lambda key, state, src: src + state * jax.random.normal(key, src.shape))
    off = guard.guarded_mapping(inner, CP, CPP, LEARNER, SETTINGS._replace(enabled=False))
    st = off.fit(jax.random.key(0), confined, tgt)
    key = jax.random.key(3)
    want = inner.apply(key, inner.fit(jax.random.key(0), confined, tgt), confined)
    # Off: apply and decide run the inner mapping's own apply, on the same key and state.
    tol.same_program(off.apply(key, st, confined), want)
    out, dec = off.decide(key, st, confined)
    tol.same_program(out, want)
    assert not bool(dec.enabled) and int(dec.choice) == 0
    assert guard.describe_guard(dec).startswith("guard off")


def test_bad_inputs_are_named_before_any_compile(data, guarded, compiles):
    tgt, confined, _ = data
    k = jax.random.key(0)
    narrow, few, bad = tgt[:, :5], tgt[:10], tgt.at[3, 2].set(jnp.nan)
    row, row_t = confined[0], tgt[0]
    st = guard.GuardState(jnp.zeros(()), None, tgt)
    batch = guard.GuardDecision(*([jnp.zeros((2,))] * len(guard.GuardDecision._fields)))
    counter = compiles()
    cases = [
        (lambda: guard.guarded_mapping(object(), CP, CPP, LEARNER), "mapping must be a Mapping"),
        (lambda: guard.guarded_mapping(IDENTITY, "cartpole", CPP, LEARNER), "target must be"),
        (lambda: guard.guarded_mapping(IDENTITY, CP, CPP, (1, 2)), "learner must be a Guard"),
        (lambda: guard.guarded_mapping(IDENTITY, CP, CPP, LEARNER._replace(config=None)),
         "learner.config must be an LSPIConfig"),
        (lambda: guard.guarded_mapping(IDENTITY, CP, CPP, LEARNER, SETTINGS._replace(
            n_solve=0)), "settings.n_solve must be"),
        (lambda: guard.guarded_mapping(IDENTITY, CP, CPP, LEARNER, SETTINGS._replace(
            mix_fraction=1.0)), "settings.mix_fraction must be"),
        (lambda: guard.guarded_mapping(IDENTITY, CP, CPP, LEARNER, SETTINGS._replace(
            enabled="yes")), "settings.enabled must be"),
        (lambda: guarded.fit(k, confined, narrow),
         r"target must have shape \(n, 9\)"),
        (lambda: guarded.fit(k, confined, few),
         "target must hold at least 70 rows"),
        (lambda: guarded.fit(k, confined, bad),
         "target must be finite"),
        (lambda: guarded.decide(k, None, confined), "state must be the Guard"),
        (lambda: guarded.decide(k, st, confined, narrow), r"target_samples must have shape"),
        (lambda: guarded.decide(k, st, confined, bad), "target_samples must be finite"),
        (lambda: guarded.apply(k, st, confined, row_t), "target_samples must be a 2-d"),
    ]
    for call, msg in cases:
        with pytest.raises(ValueError, match=msg):
            call()
    with pytest.raises(ValueError, match="key must be a PRNG key"):
        guarded.decide(None, st, confined)
    with pytest.raises(ValueError, match="source must be a 2-d array"):
        guarded.decide(k, st, row)
    with pytest.raises(ValueError, match="describe_guard takes one seed"):
        guard.describe_guard(batch)
    assert counter.count == 0


def _decision(returns, terminal, spread, choice, rule, imitates=(False, False, False),
              holds=(True, True, True)):
    """A hand-built one-seed decision over the three default candidates (mixed not compared);
    `imitates`: which sets hold a constant positive reward (a constant reward other than 0
    teaches; a negative one is given as `imitates` too); `holds`: which hold every action
    (one that lacks one teaches only by a positive reward, as `coverage` says)."""
    nan = float("nan")
    ret = jnp.array([returns[0], nan, returns[1], returns[2]], jnp.float32)
    term = jnp.array([terminal[0], nan, terminal[1], terminal[2]], jnp.float32)
    std = jnp.array([spread[0], nan, spread[1], spread[2]], jnp.float32)
    positive = jnp.array([imitates[0], False, imitates[1], imitates[2]])
    full = jnp.array([holds[0], True, holds[1], holds[2]])
    teaches = (jnp.nan_to_num(term) > 0) | (jnp.nan_to_num(std) > 1e-6) | positive
    teaches = jnp.where(full, teaches, positive)
    return guard.GuardDecision(jnp.int32(choice), jnp.int32(rule), jnp.array(True), ret,
                               ret, jnp.ones(4), term, std, teaches, full, jnp.float32(0.1),
                               jnp.float32(0.3), jnp.where(jnp.isnan(ret), nan, 5.0))


def test_a_tie_goes_to_the_candidate_that_shows_failures():
    # L&P's tie: equal model returns; the transferred set has no terminal row and a constant
    # reward, the others have failures. Without the teaching rule the first would be kept.
    ret = jnp.array([-1.0, jnp.nan, -1.0, -1.0])
    teaches = jnp.array([False, False, True, True])
    tol.exact([int(x) for x in guard.choose(ret, 0.1)], [0, 0])
    tol.exact([int(x) for x in guard.choose(ret, 0.1, teaches)], [2, 1])
    # Model episodes are kept only when they teach and the earlier ones do not.
    tol.exact([int(x) for x in guard.choose(ret, 0.1, jnp.array([False, False, False, True]))],
              [3, 1])
    # A set that teaches but scores outside the tie (target_data, -50) is not kept; the
    # tied one that teaches is.
    tol.exact([int(x) for x in guard.choose(jnp.array([-1.0, jnp.nan, -50.0, -1.0]), 0.1,
                                            teaches)], [3, 1])
    # No candidate teaches: the model returns alone decide.
    tol.exact([int(x) for x in guard.choose(ret, 0.1, jnp.zeros(4, bool))], [0, 0])
    # A set with a terminal row teaches; the rule leaves the returns' choice alone.
    tol.exact([int(x) for x in guard.choose(jnp.array([-1.0, jnp.nan, -1.0, -5.0]), 0.1,
                                            jnp.ones(4, bool))], [0, 0])


def test_outside_a_tie_the_model_returns_decide_whatever_a_set_can_teach():
    # Mountain Car 3D -> Mountain Car: the transferred set holds goal rows (it teaches), the
    # random target data and the model episodes hold none, yet their policies reach the
    # goal in the model (LSPI's optimism about unvisited states) and the transferred one's
    # never does: -1000 against -180 and -130, far outside min_gain (100). The target data,
    # within min_gain of the best, is kept, as the returns alone would keep it.
    ret = jnp.array([-1000.0, jnp.nan, -180.0, -130.0])
    teaches = jnp.array([True, False, False, False])
    tol.exact([int(x) for x in guard.choose(ret, 0.1, teaches, None, jnp.ones(4, bool))],
              [2, 0])
    # Within the tie (-1000 moved to -140) the set that teaches is kept.
    tol.exact([int(x) for x in guard.choose(ret.at[0].set(-140.0), 0.1, teaches, None,
                                            jnp.ones(4, bool))], [0, 0])
    tol.exact([int(x) for x in guard.choose(ret.at[0].set(-140.0), 0.1,
                                            jnp.array([False, False, False, True]), None,
                                            jnp.ones(4, bool))], [3, 1])


def test_a_difference_within_the_model_returns_noise_is_a_tie_that_goes_to_the_source():
    # Per-start returns over 4 starts (mixed not compared). The transferred set's mean, 120,
    # is 20 below model_episodes' 140: outside min_gain 0.1 (14), so without the noise test
    # the guard refuses. Their paired differences (-20, -20, 40, -80 against model_episodes)
    # deviate from their mean -20 by 0, 0, 60, -60: sd sqrt(7200 / 3) = 49.0, and a paired 95%
    # half-width t_{.975,3} * 49.0 / sqrt(4) = 3.182 * 24.5 = 78.0 > 20: a tie.
    per_start = jnp.array([[100.0, 150.0, 80.0, 150.0], [jnp.nan] * 4,
                           [100.0, 100.0, 100.0, 100.0], [120.0, 170.0, 40.0, 230.0]])
    ret = jnp.nanmean(per_start, axis=1)
    tol.exact([int(x) for x in guard.choose(ret, 0.1)], [3, 0])
    tol.exact([int(x) for x in guard.choose(ret, 0.1, None, per_start)], [0, 0])
    noise = guard.paired_noise(per_start, jnp.int32(3))
    tol.within(float(noise[0]), 3.182446305 * (7200 / 3) ** 0.5 / 2, rtol=1e-4)  # above
    tol.exact(float(noise[3]), 0.0)
    # The same gaps on starts that agree (transferred 20 below model_episodes at every start,
    # target_data 50): no noise, so both are refused.
    steady = per_start.at[0].set(per_start[3] - 20.0).at[2].set(per_start[3] - 50.0)
    tol.exact([int(x) for x in guard.choose(jnp.nanmean(steady, axis=1), 0.1, None, steady)],
              [3, 0])


class _Labelled(NamedTuple):
    terminated_t: jax.Array
    r_t: jax.Array
    a_tm1: jax.Array | None = None


@pytest.mark.parametrize("reward, failure, teaches", [
    (1.0, False, True),    # gymnasium's Cart-Pole: a constant +1, which LSPI imitates
    (0.0, False, False),   # L&P away from a failure: LSPI's weights stay 0
    # -1 a step (gymnasium's Mountain Car, Acrobot): the greedy policy leaves the states the
    # set visited, where the ridge leaves the rest at Q ~ 0; random samples solve them so.
    (-1.0, False, True),
    (0.0, True, True),     # a failure row
])
def test_a_set_teaches_by_failures_spread_or_a_constant_reward_other_than_0(reward, failure,
                                                                           teaches):
    rows = _Labelled(jnp.zeros(100, bool).at[7].set(failure), jnp.full(100, reward))
    tol.exact(bool(guard.coverage(rows)[2]), teaches)
    spread = _Labelled(jnp.zeros(100, bool), jnp.linspace(-1.0, 0.0, 100))
    assert bool(guard.coverage(spread)[2])


def _mc3d_like(actions, reward, goal):
    """100 labelled rows over `actions` (cycled) at a constant `reward`, `goal` of them
    terminal: Mountain Car 3D's -1 a step (5 actions), or a +1 a step."""
    return _Labelled(jnp.arange(100) < goal, jnp.full(100, reward),
                     jnp.arange(100) % actions)


def test_a_set_that_lacks_an_action_teaches_only_by_positive_rewards():
    # MC3D: the one-to-many map's set reaches the goal (3 terminal rows) but holds only 4 of
    # the 5 actions; the random target data and the model episodes hold all 5 and no goal row
    # (and teach by their -1 a step).
    sets = [_mc3d_like(4, -1.0, 3), _mc3d_like(5, -1.0, 0), _mc3d_like(5, -1.0, 0)]
    cov = [guard.coverage(x, 5) for x in sets]
    tol.exact([(bool(c[2]), bool(c[3])) for c in cov],
              [(False, False), (True, True), (True, True)])
    # Without the action test the goal rows alone make it teach.
    tol.exact([bool(guard.coverage(x)[2]) for x in sets], [True, True, True])
    teaches = jnp.array([cov[0][2], False, cov[1][2], cov[2][2]])
    holds = jnp.array([cov[0][3], True, cov[1][3], cov[2][3]])
    # A tie of the model returns, and a better model return: neither keeps it.
    for ret, without_holds in (([-100.0, jnp.nan, -100.0, -100.0], [2, 1]),
                               ([-50.0, jnp.nan, -100.0, -100.0], [0, 0])):
        tol.exact([int(x) for x in guard.choose(jnp.array(ret), 0.1, teaches, None, holds)],
                  [2, 1])
        # Without the action test: the teaching rule in the tie, the returns outside it.
        tol.exact([int(x) for x in guard.choose(jnp.array(ret), 0.1, teaches)], without_holds)
    # Every set lacks an action: the model returns alone decide.
    none = jnp.zeros(4, bool)  # lacking an action at -1 a step, none teaches
    tol.exact([int(x) for x in guard.choose(jnp.array([-50.0, jnp.nan, -100.0, -100.0]), 0.1,
                                            none, None, none)], [0, 0])
    # Nor does a lacking set teach by its failure rows or its reward spread.
    tol.exact(bool(guard.coverage(_Labelled(jnp.arange(100) < 3, jnp.linspace(-1, 0, 100),
                                            jnp.arange(100) % 4), 5)[2]), False)


def test_a_set_that_lacks_an_action_with_positive_rewards_is_kept():
    # +1 a step: the held actions' Q is above the missing one's 0, so the set still teaches.
    pos, full = _mc3d_like(4, 1.0, 0), _mc3d_like(5, -1.0, 0)
    c_pos, c_full = guard.coverage(pos, 5), guard.coverage(full, 5)
    tol.exact([bool(c_pos[2]), bool(c_pos[3]), bool(c_full[2])], [True, False, True])
    teaches = jnp.array([c_pos[2], False, c_full[2], c_full[2]])
    holds = jnp.array([c_pos[3], True, c_full[3], c_full[3]])
    tol.exact([int(x) for x in guard.choose(jnp.array([-100.0, jnp.nan, -100.0, -100.0]), 0.1,
                                            teaches, None, holds)], [0, 0])
    # One negative reward among them and it no longer teaches.
    mixed = pos._replace(r_t=pos.r_t.at[5].set(-1.0))
    tol.exact(bool(guard.coverage(mixed, 5)[2]), False)


def test_describe_guard_says_which_rule_decided_and_never_keeps_a_set_that_cannot_fail():
    refused = guard.describe_guard(_decision((-1, -1, -1), (0, .06, .1), (0, .2, .3), 2, 1))
    assert "teaching rule" in refused and "used the target_data set" in refused
    assert "the transferred set never shows the learner a terminal state and its reward is a " \
           "constant 0" in refused
    assert "kept" not in refused
    # IP->CP: no terminal row, but cos(theta) rewards spread; kept by the model returns.
    kept = guard.describe_guard(_decision((150, 100, 90), (0, .02, .03), (.05, .1, .1), 0, 0))
    assert "kept the transferred set by the model returns" in kept
    assert "it shows no terminal state, but its rewards spread" in kept
    assert "never shows the learner a terminal state" not in kept
    # Gymnasium's Cart-Pole: +1 a step, no terminal row; LSPI imitates its actions.
    gym = guard.describe_guard(_decision((150, 100, 90), (0, .02, .03), (0, 0, .1), 0, 0,
                                         imitates=(True, True, False)))
    assert "a constant other than 0, which LSPI's greedy policy imitates" in gym
    assert "never shows the learner a terminal state" not in gym
    # Nothing teaches: kept, and said so, without claiming a failure it cannot show.
    none = guard.describe_guard(_decision((-1, -1, -1), (0, 0, 0), (0, 0, 0), 0, 0))
    assert "kept" in none and "no candidate teaches" in none
    assert "never shows the learner a terminal state" not in none
    # MC3D: the transferred set reaches the goal but lacks an action; none teaches, the
    # others hold every action: refused by the teaching rule, and said why.
    lacks = guard.describe_guard(_decision((-50, -100, -100), (.03, 0, 0), (0, 0, 0), 2, 1,
                                           holds=(False, True, True)))
    assert "used the target_data set by the teaching rule" in lacks
    assert "the transferred set lacks one of the target's actions" in lacks
    assert "another holds every action" in lacks and "kept" not in lacks
    assert "among the sets that hold every action" in lacks


LP, LPP = tasks.make("lp_pendulum")
LP_LEARNER = guard.GuardLearner(lp_pendulum_basis(), LP_CONFIG)


def test_the_fallback_on_lp_is_the_users_own_random_samples():
    # The L&P case of the issue: transferred rows that never fail and whose reward is 0
    # everywhere (no spread), a fit on target triplets from few environments, and the random
    # samples a user would otherwise learn from (16 environments, as `run matrix` draws its
    # baseline) handed in as `target_samples`.
    k_t, k_src, k_rand = jax.random.split(jax.random.key(21), 3)
    n = 1500
    draw = lambda k: tasks.to_triplets(tasks.random_transitions(k, LP, LPP, n, num_envs=16),
                                       LPP)
    tgt, pool, baseline = draw(k_t), draw(k_src), draw(k_rand)
    upright = pool[~np.asarray(transfer.label(pool, LP, LPP).terminated_t)][:n]
    g = guard.guarded_mapping(IDENTITY, LP, LPP, LP_LEARNER, SETTINGS)
    st = g.fit(jax.random.key(0), upright, tgt)
    out, dec = g.decide(jax.random.key(1), st, upright, baseline)
    words = guard.describe_guard(dec)
    assert not bool(dec.teaches[0]) and int(dec.choice) != 0, words
    assert "kept" not in words
    share = float(jnp.mean(transfer.label(out, LP, LPP).terminated_t))
    base = float(jnp.mean(transfer.label(baseline, LP, LPP).terminated_t))
    assert base > 0.05   # 16 environments: episodes run long enough to fail
    if int(dec.choice) == guard.CANDIDATES.index("target_data"):
        tol.exact(out, baseline[:out.shape[0]])   # the no-transfer baseline itself (cut)
    else:  # model episodes, kept only because they teach more in the model
        assert share > 0.5 * base, words
    tol.exact(float(dec.real_terminal_fraction) > 0, True)
