"""Greedy evaluation, SARSA(lambda) smoke/determinism, online LSPI bookkeeping."""
import jax
import jax.numpy as jnp
import numpy as np
import tolerance as tol

from rbmtransfer.rl.basis import cartpole_basis, lp_pendulum_basis, tile_coding
from rbmtransfer.rl.evaluation import evaluate
from rbmtransfer.rl.lspi import LSPIConfig
from rbmtransfer.rl.online import online_lspi
from rbmtransfer.rl.policy import greedy_policy
from rbmtransfer.rl.sarsa import SarsaConfig, source_setup, train_sarsa, train_source
from rbmtransfer.tasks import make, random_transitions


def _manual_steps(task, params, s0, policy, cap):
    s, steps, ret = s0, 0, 0.0
    while steps < cap:
        a = int(policy(None, s))
        s_t = task.dynamics(jax.random.key(0), s, jnp.int32(a), params)
        ret += float(task.reward(s, jnp.int32(a), s_t, params))
        steps += 1
        s = s_t
        if bool(task.terminated(s_t, params)):
            break
    return steps, ret


def test_evaluate_counts_steps_until_termination():
    task, params = make("cartpole")        # deterministic dynamics
    push_right = lambda _, s: jnp.int32(2)
    starts = jnp.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, -0.05, 0.0], [0.0, 0.0, 0.05, 0.0]])
    res = jax.jit(lambda k: evaluate(k, task, params, push_right, None, 3, cap=500,
                                     starts=starts))(jax.random.key(0))
    for i in range(3):
        steps, ret = _manual_steps(task, params, starts[i], push_right, 500)
        assert int(res.steps[i]) == steps < 500
        # The jitted rollout against the eager steps: a sum of `steps` rewards, each a cos
        # (MIN_TERMS roundings) of a state the same dynamics reached.
        tol.same_math(res.returns[i], ret, terms=steps * tol.MIN_TERMS)


def test_evaluate_caps_non_terminating_rollouts():
    task, params = make("pendulum")        # never terminates; reward +-1
    res = evaluate(jax.random.key(1), task, params, lambda _, s: jnp.int32(0), None, 5, cap=37)
    assert res.steps.tolist() == [37] * 5
    assert np.all(np.abs(np.asarray(res.returns)) <= 37)
    assert res.discounted_returns.shape == (5,)


def test_sarsa_smoke_deterministic_per_key():
    task, params = make("mountain_car")
    basis = tile_coding([-1.2, -0.07], [0.6, 0.07], num_tilings=4, tiles_per_dim=4)
    cfg = SarsaConfig(num_episodes=3, max_episode_steps=60, epsilon=0.1)
    fn = jax.jit(jax.vmap(lambda k: train_sarsa(k, task, params, basis, cfg)))
    keys = jnp.stack([jax.random.key(0), jax.random.key(0), jax.random.key(1)])
    w, hist = fn(keys)
    assert w.shape == (3, 2 * basis.num_features) and hist.steps.shape == (3, 3)
    tol.same_program(w[0], w[1])  # the same key twice in one batch
    tol.differ(w[0], w[2])
    assert np.all(np.asarray(hist.returns) < 0)   # -1 per step, goal not reached this soon
    assert np.any(np.asarray(w) != 0)
    a = greedy_policy(basis, 2)(w[0], jnp.array([-0.5, 0.0]))
    assert a.dtype == jnp.int32 and int(a) in (0, 1)


def test_evaluate_scores_the_cap_at_the_equilibrium():
    """Zero force from the exact upright rest state never moves Cart-Pole: the known count is
    the cap, and the paper reward cos(theta) = 1 sums to the cap."""
    task, params = make("cartpole")
    zero_force = lambda _, s: jnp.int32(1)    # action values (-10, 0, +10) N
    res = evaluate(jax.random.key(0), task, params, zero_force, None, 2, cap=250,
                   starts=jnp.zeros((2, 4)))
    assert res.steps.tolist() == [250, 250]
    # The state stays exactly 0 (no force, no angle), cos(0) = 1, and 250 ones sum exactly.
    tol.exact(res.returns, np.full(2, 250.0))


def test_trained_sarsa_pendulum_policy_stays_upright_unlike_a_constant_torque():
    """The validated source setup learns to balance: from the task's near-upright starts its
    greedy policy is upright (|theta| < pi/12, reward +1) almost all the time, while always
    applying the same torque (which beats gravity) spins the pendulum round."""
    setup = source_setup("pendulum")
    task, params = make(setup.task_name, setup.preset)

    @jax.jit
    def upright_fractions(key):
        k_train, k_eval = jax.random.split(key)
        weights, hist = train_source(k_train, "pendulum")
        policy = greedy_policy(setup.features, 2)
        constant = lambda _, s: jnp.int32(0)
        frac = lambda res: jnp.mean((res.returns / res.steps + 1.0) / 2.0)
        trained = evaluate(k_eval, task, params, policy, weights, 20, cap=400)
        spin = evaluate(k_eval, task, params, constant, None, 20, cap=400)
        return frac(trained), frac(spin), hist.steps

    trained, spin, steps = upright_fractions(jax.random.key(0))
    assert steps.shape == (setup.config.num_episodes,)
    assert float(trained) >= 0.9, float(trained)
    assert float(spin) <= 0.5, float(spin)


def test_online_lspi_counts_real_samples():
    task, params = make("lp_pendulum")
    res = jax.jit(lambda k: online_lspi(k, task, params, lp_pendulum_basis(),
                                        LSPIConfig(gamma=0.95, max_iterations=5),
                                        num_rounds=2, samples_per_round=40, num_envs=4,
                                        n_eval_starts=3, eval_cap=50))(jax.random.key(0))
    assert res.samples_used.tolist() == [0, 40, 80]
    assert res.mean_steps.shape == (3,) and np.all(np.asarray(res.mean_steps) >= 1)
    assert np.all(np.asarray(res.iterations) >= 1)


def test_online_lspi_explores_uniformly_until_there_is_data():
    """From nothing, zero weights are greedy for action 0: only uniform exploration gives the
    other actions samples (their weight blocks stay exactly zero without it)."""
    task, params = make("cartpole")
    basis = cartpole_basis()
    empty = random_transitions(jax.random.key(3), task, params, 20)

    def run(uniform):
        return jax.jit(lambda k: online_lspi(
            k, task, params, basis, LSPIConfig(gamma=0.95, max_iterations=3),
            (empty, jnp.zeros((20,), bool)), num_rounds=1, samples_per_round=40, num_envs=4,
            explore_epsilon=0.0, n_eval_starts=2, eval_cap=20,
            explore_uniform_until_data=uniform))(jax.random.key(0))

    blocks = lambda res: np.abs(np.asarray(res.weights).reshape(3, -1)).sum(1)
    assert blocks(run(False))[1:].tolist() == [0.0, 0.0]
    assert np.all(blocks(run(True)) > 0)
