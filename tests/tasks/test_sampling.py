"""`rbmtransfer.tasks.sampling`: random transitions, padded episodes and rollouts; bad sizes
and policies are refused early and by name."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol
from bad_input import BAD_SIZES, CP, CPP, KEY, UnhashablePolicy, fails, zero_policy
from hypothesis import given, settings
from hypothesis import strategies as st

from rbmtransfer import _prng, tasks
from rbmtransfer.tasks import (
    make,
    random_episodes,
    random_transitions,
    rollout,
)

# One sampler shape for most tests (each distinct task/size compiles once): cart-pole,
# 20 environments, 1990 rows = 99 full steps and a partial last one.
N_ENVS, N_ROWS = 20, 1990

# The float32 roundings along the longest chain of one physics step (as tests/tasks/test_tasks.py
# counts them): cart-pole's temp, thetaacc, xacc and Euler update with their float32 constants
# (24); the pendulum's (10) and its wrap of theta into [-pi, pi) (5).
CARTPOLE_TERMS, PENDULUM_TERMS = 24, 10 + 5


def _same_failure_flags(flags, expected, s_t, params, *, terms):
    """Cart-pole failure flags (|x| > 2.4 or |theta| > 12 degrees, of states [n, 4]) against
    another program's (`tol.same_flags`)."""
    scores = np.abs(np.asarray(s_t, np.float64)[..., [0, 2]])
    tol.same_flags(flags, expected, scores, [params.x_threshold, params.theta_threshold],
                   terms=terms)


def _sample(key, params):
    task, _ = make("cartpole")
    return task, random_transitions(key, task, params, N_ROWS, num_envs=N_ENVS)


def test_random_transitions_shapes_and_dtypes(key):
    _, tr = _sample(key, make("cartpole")[1])
    assert tr.s_tm1.shape == tr.s_t.shape == (N_ROWS, 4)
    assert tr.a_tm1.shape == tr.r_t.shape == tr.terminated_t.shape == (N_ROWS,)
    assert tr.a_tm1.dtype == jnp.int32 and tr.r_t.dtype == jnp.float32
    assert tr.terminated_t.dtype == jnp.bool_ and tr.truncated_t.dtype == jnp.bool_
    # Three actions drawn uniformly (4 sigma bound on each frequency).
    freq = np.bincount(np.asarray(tr.a_tm1), minlength=3) / N_ROWS
    tol.within(freq, np.full(3, 1 / 3), atol=0.043)


def test_random_transitions_follow_the_physics_and_reset(key):
    params = make("cartpole")[1]._replace(max_steps=30)
    task, tr = _sample(key, params)
    # Every row is a real transition of the task's functions.
    # (the vmapped functions against the sampler's loop: two programs of one step)
    s_t = jax.vmap(task.dynamics, in_axes=(None, 0, 0, None))(key, tr.s_tm1, tr.a_tm1, params)
    tol.same_math(s_t, tr.s_t, terms=CARTPOLE_TERMS, scale=tol.step_scale(tr.s_tm1, tr.s_t))
    # The reward cos(theta_t) and the failure flag from the sampler's next states, which its
    # program may recompute (fused) from the step: the step's rounding, then the cosine's.
    r = jax.vmap(task.reward, in_axes=(0, 0, 0, None))(tr.s_tm1, tr.a_tm1, tr.s_t, params)
    tol.same_math(r, tr.r_t, terms=CARTPOLE_TERMS + tol.MIN_TERMS)
    _same_failure_flags(jax.vmap(task.terminated, in_axes=(0, None))(tr.s_t, params),
                        tr.terminated_t, tr.s_t, params, terms=CARTPOLE_TERMS)
    assert not bool(jnp.any(tr.terminated_t & tr.truncated_t))
    assert int(tr.terminated_t.sum()) > 0 and int(tr.truncated_t.sum()) > 0
    # Time-major rows: env e's next row continues from s_t, or, after termination or
    # truncation, starts from a fresh state of the reset box.
    steps = N_ROWS // N_ENVS
    s_tm1 = tr.s_tm1[:steps * N_ENVS].reshape(steps, N_ENVS, 4)
    s_t = tr.s_t[:steps * N_ENVS].reshape(steps, N_ENVS, 4)
    done = (tr.terminated_t | tr.truncated_t)[:steps * N_ENVS].reshape(steps, N_ENVS)
    cont = ~done[:-1]
    tol.exact(s_tm1[1:][cont], s_t[:-1][cont])  # the state carried over, copied
    fresh = s_tm1[1:][done[:-1]]
    assert fresh.shape[0] > 0 and bool(jnp.all(jnp.abs(fresh) <= 0.05))
    assert np.unique(np.asarray(fresh), axis=0).shape[0] == fresh.shape[0]
    # Episode clocks: no environment runs more than max_steps without an end.
    run = np.zeros(N_ENVS, int)
    for k in range(steps):
        run = np.where(np.asarray(done[k]), 0, run + 1)
        assert run.max() < 30


def test_pool_serves_steps_where_every_env_ends(key):
    # A reset box made entirely of failure states: every environment terminates on every
    # step, so the reset pool is drained and refilled repeatedly; resets stay distinct.
    params = make("cartpole")[1]._replace(reset_low=jnp.array([3.0, -1.0, -1.0, -1.0]),
                                          reset_high=jnp.array([4.0, 1.0, 1.0, 1.0]))
    _, tr = _sample(key, params)
    assert bool(jnp.all(tr.terminated_t))
    s0 = np.asarray(tr.s_tm1)
    assert np.all((s0[:, 0] >= 3.0) & (s0[:, 0] <= 4.0))
    assert np.unique(s0, axis=0).shape[0] == s0.shape[0]


def test_action_bits_map_uniformly():
    from rbmtransfer.tasks.sampling import _actions_from_words
    words = _prng.bits(jax.random.key(3), (4000,))
    for n in (2, 3, 4, 5):
        bits = (n - 1).bit_length() if n & (n - 1) == 0 else 16
        a = np.asarray(_actions_from_words(words, 4000 * (32 // max(1, bits)), n))
        assert a.min() == 0 and a.max() == n - 1
        tol.within(np.bincount(a) / a.size, np.full(n, 1 / n), atol=0.01)


def test_random_transitions_deterministic_per_key_and_jittable(key):
    params = make("cartpole")[1]
    task, a = _sample(key, params)
    _, b = _sample(key, params)
    _, c = _sample(jax.random.key(7), params)
    tol.same_program(a, b)
    tol.differ(a.s_t, c.s_t)
    # Traceable under an outer jit with the sizes static (lowering only: compiling it would
    # cost seconds and test nothing more).
    lowered = jax.jit(random_transitions, static_argnums=(1, 3, 4)).lower(
        key, task, params, N_ROWS, N_ENVS)
    assert "while" in lowered.as_text()


def test_random_episodes_padding_and_mask(key):
    task, params = make("lp_pendulum")
    n_ep, max_len = 300, 40
    tr, mask = random_episodes(key, task, params, n_ep, max_len)
    # Same key, same (noisy) episodes; another key, others.
    tr2, mask2 = random_episodes(key, task, params, n_ep, max_len)
    tol.same_program((tr.s_t, mask), (tr2.s_t, mask2))
    tol.differ(random_episodes(jax.random.key(9), task, params, n_ep, max_len)[0].s_t, tr.s_t)
    assert tr.s_t.shape == (n_ep * max_len, 2) and mask.shape == (n_ep * max_len,)
    m = np.asarray(mask).reshape(n_ep, max_len)
    term = np.asarray(tr.terminated_t).reshape(n_ep, max_len)
    lengths = m.sum(1)
    assert np.all(m[:, 0])
    # The mask is a prefix ending at the first terminal step.
    for e in range(n_ep):
        ell = lengths[e]
        assert np.all(m[e, :ell]) and not np.any(m[e, ell:])
        if ell < max_len:
            assert term[e, ell - 1] and not np.any(term[e, :ell - 1])
    # Random episodes from near (0, 0) fall within a few to ~20 steps (L&P: ~6 on average).
    assert 4 < lengths.mean() < 15
    # Starts lie in the reset box; consecutive rows of an episode chain.
    s_tm1 = np.asarray(tr.s_tm1).reshape(n_ep, max_len, 2)
    s_t = np.asarray(tr.s_t).reshape(n_ep, max_len, 2)
    assert np.all(np.abs(s_tm1[:, 0]) <= 0.1)
    tol.exact(s_tm1[:, 1:][m[:, 1:]], s_t[:, :-1][m[:, 1:]])  # copied


def _balance(obs):
    # A simple linear cart-pole controller (pushes toward upright).
    return jnp.where(obs[2] + 0.3 * obs[3] > 0, 2, 0)


def _noisy_balance(_, k, obs):
    # The controller, with a random action 10% of the time (exercises the keyed policy).
    explore = jax.random.uniform(k) < 0.1
    return jnp.where(explore, jax.random.randint(k, (), 0, 3), _balance(obs))


def test_rollout_runs_a_policy_and_reports_episodes(key):
    task, params = make("cartpole")
    params = params._replace(max_steps=150)
    tr, stats = rollout(key, task, params, _noisy_balance, None, 16, 200, with_key=True)
    assert tr.s_t.shape == (16, 200, 4) and stats.first_length.shape == (16,)
    greedy = jnp.where(tr.s_tm1[..., 2] + 0.3 * tr.s_tm1[..., 3] > 0, 2, 0)
    agree = float(jnp.mean(tr.a_tm1 == greedy))
    assert 0.85 < agree < 0.99
    # The controller balances far longer than random actions (about 20 steps).
    assert float(stats.first_length.mean()) > 60
    ends = tr.terminated_t | tr.truncated_t
    tol.exact(ends.sum(1), stats.num_episodes)  # counts
    tol.exact(tr.terminated_t.sum(1), stats.num_terminated)
    # first_length / first_return describe the first episode of each environment.
    first_end = jnp.argmax(ends, axis=1)
    has_end = ends.any(1)
    tol.exact(jnp.where(has_end, first_end + 1, 200), stats.first_length)
    mask = jnp.arange(200)[None, :] < stats.first_length[:, None]
    # The rollout's running sum against this one: up to 200 positive rewards cos(theta).
    tol.same_math(jnp.sum(jnp.where(mask, tr.r_t, 0.0), 1), stats.first_return, terms=200)
    # Rows chain within episodes.
    cont = ~ends[:, :-1]
    tol.exact(tr.s_tm1[:, 1:][cont], tr.s_t[:, :-1][cont])


def test_fast_threefry_draws_are_uniform_and_distinct(key):
    # Its hash is JAX's (tests/test_prng.py).
    u = _prng.uniform(key, (20000,), -2.0, 3.0)
    assert float(u.min()) >= -2.0 and float(u.max()) < 3.0
    tol.within(u.mean(), 0.5, atol=0.05)  # the sample mean against its expectation
    keys = _prng.split(key, 1000)
    data = np.asarray(jax.random.key_data(keys))
    assert np.unique(data, axis=0).shape[0] == 1000


def test_bad_sizes_raise(key):
    task, params = make("cartpole")
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="n"):
            random_transitions(key, task, params, bad)
    with pytest.raises(ValueError, match="num_envs"):
        random_transitions(key, task, params, 10, num_envs=0)
    with pytest.raises(ValueError, match="max_len"):
        random_episodes(key, task, params, 3, 0)
    with pytest.raises(ValueError, match="policy"):
        rollout(key, task, params, "greedy", None, 2, 2)


@pytest.mark.parametrize("kwargs, match", [
    ({"n": 0}, r"^n must be positive"), ({"n": -5}, r"^n must be positive"),
    ({"n": 2.5}, r"^n must be a positive integer"), ({"n": True}, r"^n must be a positive integer"),
    ({"num_envs": 0}, r"^num_envs must be positive"),
    ({"key": 0}, r"^key must be a PRNG key"),
    ({"key": jax.random.split(KEY, 3)}, r"^key must be a single PRNG key"),
    ({"task": "cartpole"}, r"^task must be a task \(a task needs name"),
    ({"params": None}, r"^params is missing the field 'action_values'"),
])
def test_random_transitions_bad_args(kwargs, match):
    args = dict(key=KEY, task=CP, params=CPP, n=8, num_envs=4)
    args.update(kwargs)
    fails(match, tasks.random_transitions, **args)


@pytest.mark.parametrize("kwargs, match", [
    ({"n_episodes": 0}, r"^n_episodes must be positive"), ({"max_len": -1}, r"^max_len must be"),
    ({"max_len": 3.0}, r"^max_len must be a positive integer"), ({"task": None}, r"^task must be"),
])
def test_random_episodes_bad_args(kwargs, match):
    args = dict(key=KEY, task=CP, params=CPP, n_episodes=2, max_len=5)
    args.update(kwargs)
    fails(match, tasks.random_episodes, **args)


@pytest.mark.parametrize("kwargs, match", [
    ({"num_envs": 0}, r"^num_envs must be positive"), ({"num_steps": 0}, r"^num_steps must be"),
    ({"policy": None}, r"^policy must be callable"), ({"key": "0"}, r"^key must be a PRNG key"),
    ({"policy": UnhashablePolicy()}, r"^policy must be hashable"),
])
def test_rollout_bad_args(kwargs, match):
    args = dict(key=KEY, task=CP, params=CPP, policy=zero_policy, policy_params=None, num_envs=2,
                num_steps=3)
    args.update(kwargs)
    fails(match, tasks.rollout, **args)


@settings(max_examples=80, deadline=None)
@given(st.sampled_from(["random_transitions", "random_episodes", "rollout"]), st.integers(0, 1),
       BAD_SIZES, st.integers(1, 5))
def test_property_non_positive_sizes(entry, which, bad, good):
    """Any non-positive-integer size is refused by name; a valid one gets past its check
    (rl/test_evaluation.py and rl/test_online.py check evaluation's and online LSPI's)."""
    calls = {
        "random_transitions": (("n", "num_envs"),
                               lambda a, b: tasks.random_transitions(KEY, CP, CPP, a, b)),
        "random_episodes": (("n_episodes", "max_len"),
                            lambda a, b: tasks.random_episodes(KEY, CP, CPP, a, b)),
        "rollout": (("num_envs", "num_steps"),
                    lambda a, b: tasks.rollout(KEY, CP, CPP, zero_policy, None, a, b)),
    }
    names, call = calls[entry]
    # The bad size goes in position `which`, the other gets a valid value: the error must
    # name the bad one (so the valid one passed its check).
    args = (bad, good) if which == 0 else (good, bad)
    fails(rf"^{names[which]} must be", call, *args)
