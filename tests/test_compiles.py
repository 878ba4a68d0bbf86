"""Numbers and weights are traced: new values reuse the compiled program (compiles counted)."""
import jax
import numpy as np
import tolerance as tol

from rbmtransfer import rbm, rl, tasks
from rbmtransfer.rbm import ftrrbm

CP, CPP = tasks.make("cartpole")
BASIS = rl.cartpole_basis()


def test_evaluating_20_seeds_weights_compiles_once(compiles):
    # NumPy rows: slicing a JAX array eagerly would compile a slice of its own.
    weights = np.asarray(jax.random.normal(jax.random.key(3), (20, 3 * BASIS.num_features)))
    key = jax.random.key(0)
    counter = compiles()
    steps = []
    for w in weights:
        # A policy rebuilt from the same basis equals the last one: no retrace.
        res = rl.evaluate(key, CP, CPP, rl.greedy_policy(BASIS, 3), w, 4, cap=30)
        steps.append(np.asarray(res.steps))
    assert counter.count == 1
    ref = rl.evaluate(key, CP, CPP, lambda w, s: rl.greedy_action(w, BASIS, 3, s),
                      weights[7], 4, cap=30)
    # The lambda traces to the same operations as the policy object: the same program again.
    tol.same_program(steps[7], np.asarray(ref.steps))
    assert len({tuple(s) for s in steps}) > 1       # the weights do change the rollouts


def test_policy_weights_are_traced_in_rollout_and_policy_transitions(compiles):
    from rbmtransfer import transfer
    weights = np.asarray(jax.random.normal(jax.random.key(4), (3, 3 * BASIS.num_features)))
    policy = rl.greedy_policy(BASIS, 3)
    key = jax.random.key(1)
    first = transfer.policy_transitions(key, CP, CPP, policy, weights[0], 40, 8)
    counter = compiles()    # eager ops around the jitted rollout compiled on the first call
    outs = [first] + [transfer.policy_transitions(key, CP, CPP, rl.greedy_policy(BASIS, 3), w,
                                                  40, 8) for w in weights[1:]]
    assert counter.count == 0
    tol.differ(outs[0].a_tm1, outs[1].a_tm1)


SRC = jax.random.normal(jax.random.key(5), (60, 5))
TGT = jax.random.normal(jax.random.key(6), (50, 9))


def _fit(key, lr):
    config = rbm.TrainConfig(learning_rate=lr, batch_size=20, max_epochs=3)
    state = rbm.fit(key, ftrrbm, SRC, TGT, 8, 4, config)
    return state.history.recon_error


def test_learning_rate_by_seed_sweep_compiles_once(compiles):
    lrs = np.array([1e-3, 3e-3, 1e-2, 3e-2], np.float32)
    keys = jax.random.split(jax.random.key(0), 8)
    sweep = jax.jit(jax.vmap(jax.vmap(_fit, in_axes=(0, None)), in_axes=(None, 0)))
    counter = compiles()
    out = sweep(keys, lrs)
    assert out.shape == (4, 8, 3) and counter.count == 1
    sweep(keys, lrs * 2)                             # new learning rates: no new program
    assert counter.count == 1
    # Each point equals its own eager fit (lr a Python float there).
    one = rbm.fit(keys[5], ftrrbm, SRC, TGT, 8, 4,
                  rbm.TrainConfig(learning_rate=1e-2, batch_size=20, max_epochs=3))
    # The vmapped sweep against the single fit: two programs. Each epoch's error sums
    # 3 batches x 20 pairs x 14 squared errors (840) of chains through parameters updated
    # 9 times (3 epochs x 3 batches) from averages over 20 chains (9 x 20).
    tol.same_math(out[2, 5], one.history.recon_error, terms=3 * 20 * 14 + 9 * 20)
    tol.differ(out[0, 5], out[3, 5])


def test_lspi_and_sarsa_numbers_are_traced(compiles):
    tr = tasks.random_transitions(jax.random.key(2), CP, CPP, 300)
    solve = jax.jit(lambda config: rl.lspi(tr, BASIS, 3, config).weights)
    counter = compiles()
    a = solve(rl.LSPIConfig(gamma=0.9, ridge=1e-3, max_iterations=3))
    b = solve(rl.LSPIConfig(gamma=0.95, ridge=1e-2, max_iterations=3))
    assert counter.count == 1
    tol.differ(a, b)
    solve(rl.LSPIConfig(gamma=0.95, max_iterations=4))  # a loop count is structure
    assert counter.count == 2

    mc, mcp = tasks.make("mountain_car")
    tiles = rl.tile_coding([-1.2, -0.07], [0.6, 0.07], 2, 4)
    train = jax.jit(lambda config: rl.train_sarsa(jax.random.key(0), mc, mcp, tiles,
                                                  config)[0])
    counter = compiles()
    w1 = train(rl.SarsaConfig(num_episodes=2, max_episode_steps=30, alpha=0.5, gamma=0.99))
    w2 = train(rl.SarsaConfig(num_episodes=2, max_episode_steps=30, alpha=0.1, gamma=0.9))
    assert counter.count == 1
    tol.differ(w1, w2)
