"""Legacy keys: every public function that takes a PRNG key accepts `jax.random.PRNGKey(s)`
(raw uint32[2]) and gives, bit for bit, what the typed key with the same data gives
(`jax.random.key(s)`, which is `jax.random.wrap_key_data(PRNGKey(s))`); eagerly, under
`jax.jit` and under `jax.vmap` over a uint32[n, 2] batch. A bad key is a ValueError naming
the argument.

Sizes are tiny: each case compiles its function once (the typed call) and the legacy call
reuses that compile where the key is normalised before a jit.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import align, baselines, rbm, rl, tasks, transfer
from rbmtransfer.align import model_task as mt
from rbmtransfer.align import statemap as sm
from rbmtransfer.baselines import sparse_coding, sparse_gp
from rbmtransfer.rbm import ftrrbm, gibbs, trrbm
from rbmtransfer.tasks import TaskState

SEED = 3
IP, IPP = tasks.make("pendulum")
CP, CPP = tasks.make("cartpole")
LP, LPP = tasks.make("lp_pendulum")
MC, MCP = tasks.make("mountain_car")
CFG = rbm.TrainConfig(batch_size=10, max_epochs=2)
LP_START = TaskState(s=jnp.array([0.05, -0.02], jnp.float32), t=jnp.zeros((), jnp.int32))
# A search small enough to compile in seconds: one scale, one sweep, two finalists, no
# polish (its model-episodes fallback has a case of its own, `model_task.episode_triplets`).
SEARCH = align.SearchSettings(coarse_scales=(1.0,), fine_octaves=0.0, sweeps=1, n_top=2,
                              n_score_rows=40, fallback="real", spread_scales=False,
                              polish_steps=0)
# A one-feature basis and one LSPI iteration: the solver's compile is what costs.
TINY_BASIS = rl.rbf_basis(np.zeros((1, 4), np.float32))
LSPI = rl.LSPIConfig(gamma=0.9, max_iterations=1)


def _ip_policy(_, s):
    return (s[0] + 0.3 * s[1] < 0).astype(jnp.int32)


# Cases share sizes where they can (60 pendulum and 80 cart-pole triplets, 3 L&P episodes
# of 8 steps, 20 pendulum environments for one step), so that one sampler compile serves
# several of them.
@functools.cache
def _data():
    """Source (pendulum) [60, 5], target (cart-pole) [80, 9] triplets, L&P transitions [24]."""
    src = transfer.random_triplets(jax.random.key(1), IP, IPP, 60)
    tgt = transfer.random_triplets(jax.random.key(2), CP, CPP, 80)
    tr, _ = tasks.random_episodes(jax.random.key(4), LP, LPP, 3, 8)
    return src, tgt, tr


@functools.cache
def _rbm():
    src, tgt, _ = _data()
    mapping = rbm.rbm_mapping(ftrrbm, 4, 2, CFG, k=2)
    return mapping, mapping.fit(jax.random.key(5), src, tgt)


@functools.cache
def _search():
    src, tgt, _ = _data()
    m = align.search_mapping(IP, IPP, CP, CPP, SEARCH)
    return m, m.fit(jax.random.key(6), src, tgt)


@functools.cache
def _model():
    """The cart-pole model task, its params and the fitted model (the search's own)."""
    mstate = _search()[1].model
    return (mt.model_task(CP, align.ridge_dynamics()), mt.model_params(CPP, mstate, _data()[1]),
            mstate)


@functools.cache
def _gymnax():
    gymnax = pytest.importorskip("gymnax")
    env, env_params = gymnax.make("CartPole-v1")
    return tasks.from_gymnax(env, env_params, action_values=[-10.0, 10.0])


def _gymnax_reset_step(k):
    task, params = _gymnax()
    state, obs = task.reset(k, params)
    return state, obs, task.step(k, state, 1, params)


# name -> fn(key) -> pytree. Each is one public function that takes a key (forwarders such as
# `rbm_mapping(...).apply` and `transfer.transfer` pass it to a checked one).
CASES = {
    # tasks
    "tasks.uniform_reset": lambda k: tasks.uniform_reset(k, CPP),
    "Task.step (make_task)": lambda k: LP.step(k, LP_START, 1, LPP),
    "lp_pendulum.dynamics": lambda k: LP.dynamics(k, LP_START.s, 2, LPP),
    "tasks.random_transitions": lambda k: tasks.random_transitions(k, CP, CPP, 80),
    "tasks.random_episodes": lambda k: tasks.random_episodes(k, LP, LPP, 3, 8),
    "tasks.rollout": lambda k: tasks.rollout(k, IP, IPP, _ip_policy, None, 20, 1),
    "from_gymnax reset/step": _gymnax_reset_step,
    # transfer
    "transfer.random_triplets": lambda k: transfer.random_triplets(k, IP, IPP, 60),
    "transfer.policy_transitions": lambda k: transfer.policy_transitions(
        k, IP, IPP, _ip_policy, None, 20),
    "transfer.shuffle_rows": lambda k: transfer.shuffle_rows(k, _data()[2]),
    "transfer.shuffle_columns": lambda k: transfer.shuffle_columns(k, _data()[0]),
    "transfer.transition_fidelity": lambda k: transfer.transition_fidelity(
        k, _data()[2], LP, LPP, _data()[2]),
    "transfer.transfer": lambda k: transfer.transfer(k, _rbm()[0], _rbm()[1], _data()[0][:4],
                                                     CP, CPP),
    "transfer.algorithm1": lambda k: transfer.algorithm1(
        k, IP, IPP, CP, CPP, baselines.hand_coded_mapping(), _ip_policy, None,
        TINY_BASIS, LSPI, n_source_random=60, n_target_random=80, n_transfer=20),
    # rbm
    "trrbm.init": lambda k: trrbm.init(k, 3, 4, 5),
    "ftrrbm.init": lambda k: ftrrbm.init(k, 3, 4, 5, 2),
    "gibbs.uniform16": lambda k: gibbs.uniform16(k, (2, 3)),
    "rbm.run_chains": lambda k: rbm.run_chains(k, ftrrbm, _rbm()[1].params,
                                               jnp.zeros((3, 5)), jnp.zeros((3, 9)), 2),
    "rbm.epoch_pairs": lambda k: rbm.epoch_pairs(k, 6, 3),
    "rbm.train": lambda k: rbm.train(k, ftrrbm, _rbm()[1].params, _data()[0], _data()[1], CFG),
    "rbm.fit": lambda k: rbm.fit(k, ftrrbm, _data()[0], _data()[1], 4, 2, CFG),
    "rbm.map_source_to_target": lambda k: rbm.map_source_to_target(
        k, ftrrbm, _rbm()[1], _data()[0][:3], 2),
    "rbm_mapping.fit": lambda k: _rbm()[0].fit(k, _data()[0], _data()[1]),
    # rl
    "rl.evaluate": lambda k: rl.evaluate(k, LP, LPP, _ip_policy, None, 3, cap=20),
    "rl.train_sarsa": lambda k: rl.train_sarsa(
        k, MC, MCP, rl.tile_coding([-1.2, -0.07], [0.6, 0.07], 2, 2),
        rl.SarsaConfig(num_episodes=2, max_episode_steps=10)),
    "rl.source_policy": lambda k: rl.source_policy(
        k, "mountain_car", num_episodes=1, max_episode_steps=5)[1],
    "rl.online_lspi": lambda k: rl.online_lspi(
        k, CP, CPP, TINY_BASIS, LSPI, num_rounds=1, samples_per_round=5, num_envs=5,
        n_eval_starts=1, eval_cap=2),
    # baselines
    "hand_coded_mapping.fit/apply": lambda k: baselines.hand_coded_mapping().apply(
        k, baselines.hand_coded_mapping().fit(k, _data()[0], _data()[1]), _data()[0][:3]),
    "sparse_coded_mapping.fit": lambda k: baselines.sparse_coded_mapping(
        n_atoms=3, n_inducing=4, n_dict_iter=1, n_code_iter=5, n_gp_steps=0, n_gp_opt=20
    ).fit(k, _data()[0], _data()[1]),
    "sparse_coding.learn_dictionary": lambda k: sparse_coding.learn_dictionary(
        k, _data()[0], 3, 0.1, n_iter=1, n_code_iter=5),
    "sparse_gp.fit_sparse_gp": lambda k: sparse_gp.fit_sparse_gp(
        k, _data()[0][:, :2], _data()[0][:, 2:], n_inducing=4, n_steps=0, n_opt=20),
    # align
    "search_mapping.fit": lambda k: _search()[0].fit(k, _data()[0], _data()[1]),
    "search_mapping.apply": lambda k: _search()[0].apply(k, _search()[1], _data()[0][:6]),
    "paired_rbm_mapping.fit": lambda k: align.paired_rbm_mapping(
        ftrrbm, 4, 2, baselines.hand_coded_mapping(), CFG, k=2).fit(k, _data()[0], _data()[1]),
    "model_task reset": lambda k: _model()[0].reset(k, _model()[1]),
    "model_task.episode_triplets": lambda k: mt.episode_triplets(
        k, _model()[0], CPP, _model()[2], _data()[1], 10),
    "statemap.scored_transitions": lambda k: sm.scored_transitions(k, _data()[0], _data()[1],
                                                                   10, IPP),
    "statemap.transfer_triplets": lambda k: sm.transfer_triplets(
        k, _search()[1].statemap, align.ridge_dynamics(), _search()[1].model, _data()[1],
        _data()[0][:6], IPP, "mapped"),
}
# Mappings whose key is unused (None will do): nothing to reject.
IGNORES_KEY = {"hand_coded_mapping.fit/apply"}
# Compared under `jax.jit` (a compile per key kind): eagerly, their scans and while loops
# compile anew on every call, which costs more.
JITTED = {"rl.online_lspi"}


def _assert_same(a, b):
    """A legacy key's result against the typed key's: the legacy key is wrapped into the
    typed key before anything runs, so it is the same program on the same key."""
    leaves_a, tree_a = jax.tree.flatten(a)
    leaves_b, tree_b = jax.tree.flatten(b)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b):
        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        tol.same_program(np.asarray(x), np.asarray(y))


def test_a_legacy_key_holds_the_typed_keys_data():
    legacy = jax.random.PRNGKey(SEED)
    assert legacy.dtype == jnp.uint32 and legacy.shape == (2,)
    tol.exact(jax.random.key_data(jax.random.key(SEED)), legacy)  # key data: integers
    tol.exact(jax.random.key_data(jax.random.wrap_key_data(legacy)), legacy)


@pytest.mark.parametrize("name", list(CASES))
def test_legacy_key_gives_the_typed_keys_result(name):
    fn = jax.jit(CASES[name]) if name in JITTED else CASES[name]
    _assert_same(fn(jax.random.PRNGKey(SEED)), fn(jax.random.key(SEED)))


def test_a_numpy_legacy_key_with_both_words_set():
    data = np.array([0x9E3779B9, 12345], np.uint32)
    fn = CASES["tasks.random_transitions"]
    _assert_same(fn(data), fn(jax.random.wrap_key_data(jnp.asarray(data))))


def test_a_legacy_key_shares_the_typed_keys_compile(compiles):
    fn = CASES["tasks.random_transitions"]
    fn(jax.random.key(SEED))
    counter = compiles()
    fn(jax.random.PRNGKey(SEED + 1))
    assert counter.count == 0


def test_legacy_key_under_jit():
    # The traced uint32[2] key is wrapped inside the trace. The cached fixtures are built
    # outside it: built first inside a trace, the cache would keep its tracers.
    state, source = _rbm()[1], _data()[0][:3]
    fn = jax.jit(lambda k: (transfer.random_triplets(k, IP, IPP, 8),
                            rbm.map_source_to_target(k, ftrrbm, state, source, 2)))
    _assert_same(fn(jax.random.PRNGKey(SEED)), fn(jax.random.key(SEED)))


def test_a_batch_of_legacy_keys_under_vmap():
    # vmap hands each call one uint32[2] row of the batch.
    legacy = jax.vmap(jax.random.PRNGKey)(jnp.arange(3))               # uint32[3, 2]
    fn = jax.vmap(lambda k: tasks.random_transitions(k, CP, CPP, 16, num_envs=4))
    typed = jax.random.wrap_key_data(legacy)                           # key[3]
    tol.exact(jax.random.key_data(typed),
              jax.random.key_data(jax.vmap(jax.random.key)(jnp.arange(3))))
    _assert_same(fn(legacy), fn(typed))


BAD_KEYS = {"float32[2]": np.zeros(2, np.float32), "uint32[3]": np.zeros(3, np.uint32),
            "str": "key"}


@pytest.mark.parametrize("bad", list(BAD_KEYS))
@pytest.mark.parametrize("name", [n for n in CASES if n not in IGNORES_KEY])
def test_a_bad_key_is_a_value_error_naming_it(name, bad):
    with pytest.raises(ValueError, match=r"^key must be a PRNG key"):
        CASES[name](BAD_KEYS[bad])


def test_a_batch_where_one_key_is_expected_says_so():
    with pytest.raises(ValueError, match=r"^key must be a single PRNG key, got legacy keys"):
        tasks.random_transitions(jnp.zeros((4, 2), jnp.uint32), CP, CPP, 8)
