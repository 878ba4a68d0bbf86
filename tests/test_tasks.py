"""Tests of the task physics: gymnasium parity, paper presets, registry, triplets."""
import math

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rbmtransfer.tasks import NAMES, PRESETS, Transitions, from_triplets, make, to_triplets


def _one_step_parity(name, gym_id, set_state, get_state, gym_action, n_starts, n_steps, seed):
    """Steps ours and gymnasium from the same state with the same actions; returns max errors.

    gymnasium's state is set to ours before every step (one-step parity), so float32 vs
    float64 rounding cannot accumulate through chaotic dynamics.
    """
    task, params = make(name, "gymnasium")
    step = jax.jit(task.step)
    reset = jax.jit(task.reset)
    env = gym.make(gym_id).unwrapped
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    num_actions = params.action_values.shape[0]
    key = jax.random.key(seed)
    n_checked = 0
    for start in range(n_starts):
        key, k = jax.random.split(key)
        state, _ = reset(k, params)
        for _ in range(n_steps):
            a = int(rng.integers(num_actions))
            set_state(env, np.asarray(state.s, np.float64))
            obs_g, r_g, term_g, _, _ = env.step(gym_action(a, params))
            state_t, obs, r, term, trunc = step(k, state, a, params)
            s_g = get_state(env)
            np.testing.assert_allclose(np.asarray(state_t.s), s_g, rtol=1e-5, atol=1e-5)
            assert float(r) == pytest.approx(float(r_g), rel=1e-5, abs=1e-5)
            assert bool(term) == bool(term_g)
            n_checked += 1
            if term_g:
                break
            state = state_t
    return n_checked


def test_cartpole_matches_gymnasium():
    def set_state(env, s):
        env.state = s
        env.steps_beyond_terminated = None  # gymnasium's own "already terminated" flag
    n = _one_step_parity("cartpole", "CartPole-v1", set_state, lambda env: env.state,
                         lambda a, p: a, n_starts=60, n_steps=100, seed=0)
    assert n > 500


def test_mountain_car_matches_gymnasium():
    def set_state(env, s):
        env.state = np.array(s)
    n = _one_step_parity("mountain_car", "MountainCar-v0", set_state,
                         lambda env: np.array(env.state, np.float64),
                         lambda a, p: a, n_starts=5, n_steps=300, seed=1)
    assert n > 1000


def test_pendulum_matches_gymnasium():
    n = _one_step_parity("pendulum", "Pendulum-v1",
                         lambda env, s: setattr(env, "state", s), lambda env: env.state,
                         lambda a, p: np.array([float(p.action_values[a])], np.float32),
                         n_starts=5, n_steps=200, seed=2)
    assert n == 1000


def test_mountain_car_reaches_wall_and_goal_like_gymnasium():
    # States next to the left wall and the goal exercise the clip, the inelastic wall and
    # the goal test, which random starts rarely reach.
    task, params = make("mountain_car", "gymnasium")
    env = gym.make("MountainCar-v0").unwrapped
    env.reset(seed=0)
    for s0, a in [((-1.19, -0.05), 0), ((-1.2, 0.0), 0), ((0.49, 0.03), 2), ((0.45, 0.07), 1)]:
        env.state = np.array(s0, np.float64)
        _, r_g, term_g, _, _ = env.step(a)
        s0 = jnp.array(s0, jnp.float32)
        s_t = task.dynamics(jax.random.key(0), s0, a, params)
        np.testing.assert_allclose(np.asarray(s_t), np.array(env.state), rtol=1e-5, atol=1e-6)
        assert bool(task.terminated(s_t, params)) == term_g


def test_multi_step_trajectory_stays_close_to_gymnasium():
    # 200 free-running steps of the pendulum (no terminal states) from one start state.
    task, params = make("pendulum", "gymnasium")
    env = gym.make("Pendulum-v1").unwrapped
    env.reset(seed=0)
    s = jnp.array([0.3, -0.2], jnp.float32)
    env.state = np.array(s, np.float64)
    rng = np.random.default_rng(0)
    dyn = jax.jit(task.dynamics)
    for _ in range(200):
        a = int(rng.integers(5))
        env.step(np.array([float(params.action_values[a])], np.float32))
        s = dyn(jax.random.key(0), s, a, params)
    np.testing.assert_allclose(np.asarray(s), env.state, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("name", NAMES)
def test_reset_lies_in_its_box(name, key):
    for preset in PRESETS[name]:
        task, params = make(name, preset)
        state, obs = jax.jit(jax.vmap(task.reset, in_axes=(0, None)))(
            jax.random.split(key, 500), params)
        assert obs.shape == (500, task.state_dim) and obs.dtype == jnp.float32
        assert bool(jnp.all(state.t == 0))
        assert bool(jnp.all((obs >= params.reset_low[None]) & (obs <= params.reset_high[None])))
        # Spread over the box: each free coordinate's range covers most of its width.
        width = params.reset_high - params.reset_low
        assert bool(jnp.all(obs.max(0) - obs.min(0) >= 0.9 * width))


def test_cartpole_reset_is_gymnasiums_box(key):
    task, params = make("cartpole", "gymnasium")
    _, obs = jax.vmap(task.reset, in_axes=(0, None))(jax.random.split(key, 2000), params)
    assert float(jnp.abs(obs).max()) <= 0.05 and float(jnp.abs(obs).max()) > 0.045


def test_paper_presets_action_sets():
    assert make("pendulum")[1].action_values.tolist() == [-10.0, 10.0]
    assert make("cartpole")[1].action_values.tolist() == [-10.0, 0.0, 10.0]
    assert make("mountain_car")[1].action_values.tolist() == [-1.0, 1.0]
    assert make("lp_pendulum")[1].action_values.tolist() == [-50.0, 0.0, 50.0]
    assert make("pendulum", "gymnasium")[1].action_values.tolist() == [-2, -1, 0, 1, 2]
    for name in NAMES:
        p = make(name)[1]
        assert p.max_steps > 0 and not hasattr(p, "gamma")   # a learner's setting


def test_paper_pendulum_reward_and_no_termination(key):
    task, p = make("pendulum")
    s0 = jnp.zeros(2)
    for theta, r in [(0.0, 1.0), (math.pi / 12 - 0.01, 1.0), (math.pi / 12 + 0.01, -1.0),
                     (-0.5, -1.0), (2 * math.pi - 0.1, 1.0)]:
        assert float(task.reward(s0, 0, jnp.array([theta, 0.0]), p)) == r
        assert not bool(task.terminated(jnp.array([theta, 0.0]), p))
    # theta is wrapped into [-pi, pi) and the pendulum can be pushed up against gravity.
    s = jnp.array([math.pi - 0.01, 8.0])
    s_t = task.dynamics(key, s, 1, p)
    assert -math.pi <= float(s_t[0]) < 0
    s_t = task.dynamics(key, jnp.array([0.2, 0.0]), 0, p)
    assert float(s_t[1]) < 0  # torque -10 beats gravity at 0.2 rad


def test_paper_cartpole_reward_and_failure():
    task, p = make("cartpole")
    s0 = jnp.zeros(4)
    assert float(task.reward(s0, 1, jnp.array([0.0, 0.0, 0.1, 0.0]), p)) == pytest.approx(
        math.cos(0.1))
    assert not bool(task.terminated(jnp.array([2.39, 0.0, 0.2, 0.0]), p))
    assert bool(task.terminated(jnp.array([2.41, 0.0, 0.0, 0.0]), p))
    assert bool(task.terminated(jnp.array([0.0, 0.0, -0.21, 0.0]), p))
    # Action 1 is zero force: from rest upright nothing moves.
    s_t = task.dynamics(jax.random.key(0), s0, 1, p)
    assert jnp.array_equal(s_t, s0)


def test_paper_mountain_car_reward_and_goal():
    task, p = make("mountain_car")
    s0 = jnp.array([0.45, 0.06])
    s_goal = jnp.array([0.52, 0.06])
    assert bool(task.terminated(s_goal, p)) and float(task.reward(s0, 1, s_goal, p)) == 1.0
    s_mid = jnp.array([-0.5, 0.0])
    assert not bool(task.terminated(s_mid, p)) and float(task.reward(s0, 1, s_mid, p)) == -1.0
    assert float(make("mountain_car", "gymnasium")[0].reward(s0, 1, s_goal, make(
        "mountain_car", "gymnasium")[1])) == -1.0


def test_lp_pendulum_sanity(key):
    task, p = make("lp_pendulum")
    task = task._replace(dynamics=jax.jit(task.dynamics))
    # Upright with no force and noise the pendulum stays put; the noise moves it.
    s_t = task.dynamics(key, jnp.zeros(2), 1, p._replace(noise=0.0))
    assert jnp.array_equal(s_t, jnp.zeros(2))
    # Gravity pulls a tilted pendulum further over; a push toward upright slows the fall.
    s = jnp.array([0.3, 0.0])
    free = task.dynamics(key, s, 1, p._replace(noise=0.0))
    pushed = task.dynamics(key, s, 2, p._replace(noise=0.0))
    assert float(free[0]) > 0.3 and float(pushed[1]) < float(free[1])
    # Noise in [-10, 10] N: 400 draws at the same state, spread and bounded by the noise.
    ks = jax.random.split(key, 400)
    nxt = jax.jit(jax.vmap(task.dynamics, in_axes=(0, None, None, None)))(ks, s, 1, p)
    lo = task.dynamics(key, s, 1, p._replace(noise=0.0, action_values=jnp.array([0., 10., 0.])))
    hi = task.dynamics(key, s, 1, p._replace(noise=0.0, action_values=jnp.array([0., -10., 0.])))
    assert float(nxt[:, 1].std()) > 0
    assert float(lo[1]) - 1e-5 <= float(nxt[:, 1].min()) and float(nxt[:, 1].max()) <= float(
        hi[1]) + 1e-5
    assert bool(task.terminated(jnp.array([1.6, 0.0]), p))
    assert float(task.reward(s, 0, jnp.array([-1.6, 0.0]), p)) == -1.0
    assert float(task.reward(s, 0, jnp.array([1.5, 0.0]), p)) == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_step_agrees_with_standalone_functions_and_horizon(name, getkey):
    task, params = make(name)
    params = params._replace(max_steps=5)
    state, _ = task.reset(getkey(), params)
    step = jax.jit(task.step)
    for t in range(1, 6):
        k = getkey()
        state_tm1 = state
        a = t % params.action_values.shape[0]
        state, obs, r, term, trunc = step(k, state, a, params)
        assert jnp.array_equal(obs, state.s) and int(state.t) == t
        # jit vs eager may differ by an ulp (fused multiply-adds).
        np.testing.assert_allclose(state.s, task.dynamics(k, state_tm1.s, a, params), rtol=1e-6)
        assert float(r) == pytest.approx(float(task.reward(state_tm1.s, a, state.s, params)))
        assert bool(term) == bool(task.terminated(state.s, params))
        assert bool(trunc) == (t == 5 and not bool(term))
        assert not (bool(term) and bool(trunc))


def test_truncation_is_never_set_on_a_terminal_step():
    task, p = make("cartpole")
    from rbmtransfer.tasks import TaskState
    state = TaskState(jnp.array([2.399, 1.0, 0.0, 0.0]), jnp.array(p.max_steps - 1))
    _, _, _, term, trunc = task.step(jax.random.key(0), state, 2, p)
    assert bool(term) and not bool(trunc)
    state = TaskState(jnp.zeros(4), jnp.array(p.max_steps - 1))
    _, _, _, term, trunc = task.step(jax.random.key(0), state, 2, p)
    assert not bool(term) and bool(trunc)


@pytest.mark.parametrize("name", NAMES)
def test_vmap_and_jit_agree_with_single_steps(name, key):
    task, params = make(name)
    keys = jax.random.split(key, 6)
    states, _ = jax.vmap(task.reset, in_axes=(0, None))(keys, params)
    actions = jnp.arange(6) % params.action_values.shape[0]
    batched = jax.jit(jax.vmap(task.step, in_axes=(0, 0, 0, None)))(keys, states, actions, params)
    for i in range(6):
        single = task.step(keys[i], jax.tree.map(lambda x: x[i], states), actions[i], params)
        for b, s in zip(jax.tree.leaves(batched), jax.tree.leaves(single)):
            np.testing.assert_allclose(np.asarray(b[i]), np.asarray(s), rtol=1e-6, atol=1e-6)


def test_unknown_name_or_preset_lists_the_valid_ones():
    with pytest.raises(ValueError, match="'pendulum', 'cartpole', 'mountain_car', 'lp_pendulum'"):
        make("acrobot")
    with pytest.raises(ValueError, match="'paper', 'gymnasium'"):
        make("cartpole", "mujoco")
    with pytest.raises(ValueError, match="'paper'"):
        make("lp_pendulum", "gymnasium")


def test_triplets_round_trip_and_snap(key):
    task, params = make("cartpole")
    n = 7
    s = jax.random.normal(key, (n, 4))
    a = jnp.arange(n) % 3
    tr = Transitions(s, a, jnp.zeros(n), s + 1, jnp.zeros(n, bool), jnp.zeros(n, bool))
    trip = to_triplets(tr, params)
    assert trip.shape == (n, 9)
    s_tm1, a_tm1, s_t = from_triplets(trip + jnp.array([[0.0] * 4 + [3.0] + [0.0] * 4]), params)
    assert jnp.array_equal(a_tm1, a) and jnp.allclose(s_tm1, s) and jnp.allclose(s_t, s + 1)
    _, a_far, _ = from_triplets(trip.at[:, 4].set(-123.0), params)
    assert bool(jnp.all(a_far == 0))
    with pytest.raises(ValueError, match="odd width"):
        from_triplets(jnp.zeros((3, 8)), params)
    with pytest.raises(ValueError, match="2-d"):
        from_triplets(jnp.zeros(9), params)


def test_a_transformed_task_is_its_base_in_new_coordinates_with_the_transform_as_data(key):
    from rbmtransfer import _params
    from rbmtransfer.tasks import transformed as tf
    base, bp = tf.asymmetric_cartpole()
    tr = tf.random_transform(3, 4, 3)
    task, p = tf.transformed(base, bp, tr)
    assert tf.transformed(base, bp, tf.random_transform(4, 4, 3))[0] is task
    s = jnp.array([0.01, -0.02, 0.03, 0.04], jnp.float32)
    a = jnp.int32(2)
    gain = tr.signs * tr.scales
    to_src = lambda x: gain * np.asarray(x)[tr.perm]
    want = base.dynamics(key, s, tr.action_perm[2], bp)
    got = jax.jit(task.dynamics)(key, jnp.asarray(to_src(s)), a, p)
    np.testing.assert_allclose(got, to_src(want), rtol=1e-5, atol=1e-7)
    assert float(p.action_values[2]) == float(bp.action_values[tr.action_perm[2]])
    # The params' arrays are a program's inputs; its Python numbers stay static.
    arrays, static = _params.split(p)
    assert all(isinstance(x, jax.Array) for x in arrays)
    assert 9.8 in static.leaves and hash(static) == hash(_params.split(p)[1])
    assert _params.join(arrays, static).base.gravity == bp.gravity
    np.testing.assert_array_equal(_params.join(arrays, static).perm, p.perm)
