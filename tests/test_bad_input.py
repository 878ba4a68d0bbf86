"""Bad input: every public entry point rejects bad arguments early and by name.

Each case asserts a `ValueError` whose message names the argument, and that it comes back
before anything heavy runs: `_fails` counts the XLA compilations during the failing call
(none are allowed: a check that ran after tracing a sampler, solver or trainer would compile
it) and keeps a generous wall-clock guard, loose enough for a loaded shared machine.
The property tests draw random shapes and sizes. Nothing here trains or compiles a solver.
"""
from __future__ import annotations

import importlib
import os
import time

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rbmtransfer import baselines, cli, io, rbm, rl, sweep, tasks, transfer
from rbmtransfer.baselines import sparse_coding, sparse_gp, sparse_mapping
from rbmtransfer.rbm import ftrrbm, trrbm
from rbmtransfer.tasks import Transitions

# The Parallel CD trainer module (its `check_inputs` is tested directly).
rbm_train = importlib.import_module("rbmtransfer.rbm.parallel_cd")

# Wall seconds a rejected call may take: tracing a basis and Python overhead take tens of ms
# on a quiet machine; the bound leaves room for a heavily loaded one. The compile count is
# the precise check.
SLOW = 10.0

_COUNTER = None   # the conftest's compile counter, set for this module below


@pytest.fixture(scope="module", autouse=True)
def _compile_counter(compiles):
    global _COUNTER
    _COUNTER = compiles


class _NoCompile:
    """Context: fails if XLA compiled anything or the block took longer than `SLOW`."""

    def __enter__(self):
        self.counter, self.t0 = _COUNTER(), time.perf_counter()

    def __exit__(self, *exc):
        compiled, spent = self.counter.count, time.perf_counter() - self.t0
        assert compiled == 0, f"{compiled} XLA compilation(s) before the error: a check runs late"
        assert spent < SLOW, f"the error took {spent:.1f} s: a check runs too late"


def _fails(match, fn, *args, **kwargs):
    """Calls fn, expects a ValueError matching `match` before any compile; returns the message."""
    with _NoCompile(), pytest.raises(ValueError, match=match) as err:
        fn(*args, **kwargs)
    return str(err.value)


KEY = jax.random.key(0)
CP, CPP = tasks.make("cartpole")
MC, MCP = tasks.make("mountain_car")
CP_BASIS = rl.cartpole_basis()
MC_TILES = rl.tile_coding([-1.2, -0.07], [0.6, 0.07], 2, 2)
LSPI = rl.LSPIConfig(gamma=0.9)


def _tr(n=4, d=4, **fields) -> Transitions:
    base = dict(s_tm1=np.zeros((n, d), np.float32), a_tm1=np.zeros(n, np.int32),
                r_t=np.zeros(n, np.float32), s_t=np.zeros((n, d), np.float32),
                terminated_t=np.zeros(n, bool), truncated_t=np.zeros(n, bool))
    base.update(fields)
    return Transitions(**base)


def _policy(_, s):
    return jnp.int32(0)


class _UnhashablePolicy:
    """A callable with `__eq__` and no `__hash__`: cannot be a static jit argument."""

    def __eq__(self, other):
        return isinstance(other, _UnhashablePolicy)

    def __call__(self, params, s):
        return jnp.int32(0)


# ===================================================================================== tasks

@pytest.mark.parametrize("args, match", [
    (("carpole",), r"unknown task 'carpole'.*did you mean 'cartpole'"),
    ((3,), r"unknown task 3"),
    (("cartpole", "gym"), r"unknown preset for 'cartpole' 'gym'"),
    (("lp_pendulum", "gymnasium"), r"unknown preset for 'lp_pendulum'"),
])
def test_make_unknown_names(args, match):
    _fails(match, tasks.make, *args)
    _fails(r"unknown task", tasks.to_gymnasium, "nope")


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
    _fails(match, tasks.random_transitions, **args)


@pytest.mark.parametrize("kwargs, match", [
    ({"n_episodes": 0}, r"^n_episodes must be positive"), ({"max_len": -1}, r"^max_len must be"),
    ({"max_len": 3.0}, r"^max_len must be a positive integer"), ({"task": None}, r"^task must be"),
])
def test_random_episodes_bad_args(kwargs, match):
    args = dict(key=KEY, task=CP, params=CPP, n_episodes=2, max_len=5)
    args.update(kwargs)
    _fails(match, tasks.random_episodes, **args)


@pytest.mark.parametrize("kwargs, match", [
    ({"num_envs": 0}, r"^num_envs must be positive"), ({"num_steps": 0}, r"^num_steps must be"),
    ({"policy": None}, r"^policy must be callable"), ({"key": "0"}, r"^key must be a PRNG key"),
    ({"policy": _UnhashablePolicy()}, r"^policy must be hashable"),
])
def test_rollout_bad_args(kwargs, match):
    args = dict(key=KEY, task=CP, params=CPP, policy=_policy, policy_params=None, num_envs=2,
                num_steps=3)
    args.update(kwargs)
    _fails(match, tasks.rollout, **args)


@pytest.mark.parametrize("fields, match", [
    ({"a_tm1": np.array([0, 1, 2, 3])},
     r"transitions\.a_tm1 must lie in \[0, 3\), got values in \[0, 3\]"),
    ({"a_tm1": np.array([-1, 0, 0, 0])}, r"transitions\.a_tm1 must lie in \[0, 3\)"),
    ({"a_tm1": np.zeros(4, np.float32)}, r"transitions\.a_tm1 must hold integer action indices"),
    ({"a_tm1": np.zeros(3, np.int32)}, r"transitions\.a_tm1 must have shape \(4\)"),
    ({"s_t": np.zeros((3, 4))}, r"transitions\.s_t must have shape \(4, 4\), got \(3, 4\)"),
    ({"s_t": np.zeros((4, 5))}, r"transitions\.s_t must have shape \(4, 4\), got \(4, 5\)"),
    ({"s_tm1": np.zeros(4)}, r"transitions\.s_tm1 must be a 2-d array"),
    ({"s_tm1": np.full((4, 4), np.nan)}, r"transitions\.s_tm1 must be finite, found nan"),
    ({"s_t": np.full((4, 4), np.inf)}, r"transitions\.s_t must be finite, found inf"),
    ({"r_t": np.zeros((4, 1))}, r"transitions\.r_t must have shape \(4\)"),
    ({"terminated_t": np.zeros(5, bool)}, r"transitions\.terminated_t must have shape \(4\)"),
])
def test_to_triplets_bad_transitions(fields, match):
    _fails(match, tasks.to_triplets, _tr(**fields), CPP)


def test_to_triplets_checks_types_and_params():
    _fails(r"^transitions must be a Transitions", tasks.to_triplets, (np.zeros((2, 4)),), CPP)
    _fails(r"^params is missing the field 'action_values'", tasks.to_triplets, _tr(), object())


def test_to_triplets_under_jit_checks_shapes_only():
    f = jax.jit(tasks.to_triplets)
    # Values are unknown while tracing: out-of-range actions cannot be seen (JAX clamps them).
    assert f(_tr(a_tm1=np.array([0, 1, 2, 7])), CPP).shape == (4, 9)
    _fails(r"transitions\.s_t must have shape", jax.eval_shape, tasks.to_triplets,
           _tr(s_t=np.zeros((4, 5))), CPP)


@pytest.mark.parametrize("triplets, match", [
    (np.zeros((3, 8)), r"triplets must have an odd width"),
    (np.zeros(9), r"triplets must be a 2-d"),
    (np.zeros((3, 1)), r"triplets must have an odd width"),
    (np.full((2, 9), np.nan), r"triplets must be finite"),
])
def test_from_triplets_bad(triplets, match):
    _fails(match, tasks.from_triplets, triplets, CPP)


def test_step_out_of_range_action_is_an_error_outside_jit():
    state = tasks.TaskState(jnp.zeros(4), jnp.int32(0))
    for a in (3, -1, np.int32(99)):
        _fails(r"^action must lie in \[0, 3\)", CP.step, KEY, state, a, CPP)
    _fails(r"^action must hold integer action indices", CP.step, KEY, state, 1.0, CPP)
    _fails(r"^state\.s must have shape \(4\)", CP.step, KEY,
           tasks.TaskState(jnp.zeros(3), jnp.int32(0)), 0, CPP)
    # Under vmap/jit the index is a tracer: only static checks run (none at run time).
    out = jax.eval_shape(jax.vmap(CP.step, in_axes=(None, None, 0, None)), KEY, state,
                         jnp.array([0, 7]), CPP)
    assert out[1].shape == (2, 4)


def test_gymnasium_adapter_and_collect_bad_args():
    env = tasks.to_gymnasium("cartpole")
    env.reset(seed=0)
    _fails(r"^action must be an int in \[0, 3\)", env.step, 3)
    _fails(r"^render_mode must be None", tasks.JaxTaskEnv, CP, CPP, render_mode="human")
    _fails(r"^n must be positive", tasks.collect_transitions, env, 0, seed=0)
    _fails(r"^env must be a gymnasium\.Env", tasks.collect_transitions, "CartPole-v1", 5, seed=0)
    _fails(r"^seed must be a non-negative integer", tasks.collect_transitions, env, 5, seed=-1)
    _fails(r"^seed must be a non-negative integer", tasks.collect_transitions, env, 5, seed=0.5)
    _fails(r"^policy must be callable or None", tasks.collect_transitions, env, 5, 0, policy=3)
    _fails(r"^policy returned action 7; expected an integer in \[0, 3\)",
           tasks.collect_transitions, env, 5, 0, policy=lambda obs: 7)
    _fails(r"^policy returned action 1\.0", tasks.collect_transitions, env, 5, 0,
           policy=lambda obs: 1.0)
    box_env = gym.make("Pendulum-v1")
    _fails(r"^env must have a Discrete action space", tasks.collect_transitions, box_env, 5, 0)


def test_collect_transitions_accepts_numpy_integer_actions():
    env = tasks.to_gymnasium("cartpole")
    tr = tasks.collect_transitions(env, 3, 0, policy=lambda obs: np.int64(2))
    assert tr.a_tm1.tolist() == [2, 2, 2]


# ======================================================================================== rl

@pytest.mark.parametrize("kwargs, match", [
    ({"transitions": _tr(d=3)}, r"^basis\.features does not accept a state of dimension 3"),
    ({"transitions": _tr(n=0)}, r"^transitions\.s_tm1 must hold at least 1 rows"),
    ({"transitions": _tr(r_t=np.zeros(3))}, r"^transitions\.r_t must have shape \(4\)"),
    ({"transitions": _tr(a_tm1=np.array([0, 1, 2, 3]))},
     r"^transitions\.a_tm1 must lie in \[0, 3\)"),
    ({"transitions": _tr(s_t=np.full((4, 4), np.nan))}, r"^transitions\.s_t must be finite"),
    ({"transitions": _tr(r_t=np.array([0, np.inf, 0, 0]))}, r"^transitions\.r_t must be finite"),
    ({"mask": np.ones(3, bool)}, r"^mask must have shape \(4\)"),
    ({"num_actions": 0}, r"^num_actions must be positive"),
    ({"num_actions": 2.0}, r"^num_actions must be a positive integer"),
    ({"basis": lambda s: s}, r"^basis must be a Basis"),
    ({"basis": rl.Basis(5, CP_BASIS.features)}, r"basis\.num_features is 5"),
    ({"init_weights": np.zeros(5)}, r"^init_weights must have shape \(246\)"),
    ({"config": LSPI._replace(gamma=-0.1)}, r"^config\.gamma must be in \[0, 1\]"),
    ({"config": LSPI._replace(gamma=1.5)}, r"^config\.gamma must be in \[0, 1\]"),
    ({"config": LSPI._replace(gamma=float("nan"))}, r"^config\.gamma must be in \[0, 1\]"),
    ({"config": LSPI._replace(ridge=-1e-3)}, r"^config\.ridge must be >= 0"),
    ({"config": LSPI._replace(max_iterations=0)}, r"^config\.max_iterations must be positive"),
    ({"config": LSPI._replace(epsilon=-1.0)}, r"^config\.epsilon must be >= 0"),
    ({"config": LSPI._replace(chunk=0)}, r"^config\.chunk must be positive"),
    ({"config": LSPI._replace(solver="lu")}, r"^unknown config\.solver 'lu'"),
    ({"config": {"gamma": 0.9}}, r"^config must be an LSPIConfig"),
])
def test_lspi_bad_input(kwargs, match):
    args = dict(transitions=_tr(), basis=CP_BASIS, num_actions=3, config=LSPI)
    args.update(kwargs)
    _fails(match, rl.lspi, **args)


def test_lspi_ignores_actions_of_masked_out_rows():
    # Padding rows are never used, so their action index is not checked; shapes still are.
    tr = _tr(a_tm1=np.array([0, 1, 2, 9]))
    mask = np.array([True, True, True, False])
    jax.eval_shape(lambda: rl.lspi(tr, CP_BASIS, 3, LSPI, mask=mask))  # traces, no compile
    _fails(r"a_tm1 must lie", rl.lspi, tr, CP_BASIS, 3, LSPI, mask=np.ones(4, bool))


def test_lspi_under_trace_checks_shapes_only():
    nan_tr = _tr(s_tm1=np.full((4, 4), np.nan), a_tm1=np.array([0, 1, 2, 5]))
    spec = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), nan_tr)
    out = jax.eval_shape(lambda tr: rl.lspi(tr, CP_BASIS, 3, LSPI), spec)
    assert out.weights.shape == (246,)
    bad = spec._replace(s_t=jax.ShapeDtypeStruct((4, 3), np.float32))
    _fails(r"transitions\.s_t must have shape \(4, 4\)", jax.eval_shape,
           lambda tr: rl.lspi(tr, CP_BASIS, 3, LSPI), bad)


@pytest.mark.parametrize("kwargs, match", [
    ({"weights_policy": np.zeros(245)}, r"^weights_policy must have shape \(246\)"),
    ({"gamma": -1.0}, r"^gamma must be in \[0, 1\]"), ({"ridge": -1.0}, r"^ridge must be >= 0"),
    ({"mask": None}, r"^mask must be"), ({"solver": "svd"}, r"^unknown solver 'svd'"),
    ({"chunk": -1}, r"^chunk must be positive"),
])
def test_lstdq_bad_input(kwargs, match):
    args = dict(transitions=_tr(), mask=np.ones(4, bool), weights_policy=np.zeros(246),
                basis=CP_BASIS, num_actions=3, gamma=0.9)
    args.update(kwargs)
    _fails(match, rl.lstdq, **args)


def test_q_values_and_greedy_action_check_weights():
    _fails(r"^weights must have shape \(246\)", rl.greedy_action, np.zeros(3), CP_BASIS, 3,
           np.zeros(4))
    _fails(r"^num_actions must be positive", rl.state_action_features, CP_BASIS, jnp.zeros(4),
           0, 0)


@pytest.mark.parametrize("kwargs, match", [
    ({"n_starts": 0}, r"^n_starts must be positive"), ({"cap": -1}, r"^cap must be positive"),
    ({"cap": 10.5}, r"^cap must be a positive integer"),
    ({"starts": np.zeros((2, 3))}, r"^starts must have shape \(2, 4\), got \(2, 3\)"),
    ({"starts": np.full((2, 4), np.nan)}, r"^starts must be finite"),
    ({"policy": None}, r"^policy must be callable"), ({"key": 1}, r"^key must be a PRNG key"),
    ({"policy": _UnhashablePolicy()}, r"^policy must be hashable"),
    ({"task": "cartpole"}, r"^task must be a task \(a task needs name"),
])
def test_evaluate_bad_input(kwargs, match):
    args = dict(key=KEY, task=CP, params=CPP, policy=_policy, policy_params=None, n_starts=2,
                cap=10)
    args.update(kwargs)
    _fails(match, rl.evaluate, **args)


@pytest.mark.parametrize("kwargs, match", [
    ({"num_envs": 0}, r"^num_envs must be positive"),
    ({"samples_per_round": 15}, r"^samples_per_round \(15\) must be a multiple of num_envs"),
    ({"samples_per_round": 0}, r"^samples_per_round must be positive"),
    ({"num_rounds": -1}, r"^num_rounds must be a non-negative integer"),
    ({"num_rounds": 0}, r"^num_rounds must be positive when there is no initial batch"),
    ({"explore_epsilon": 1.5}, r"^explore_epsilon must be in \[0, 1\]"),
    ({"n_eval_starts": 0}, r"^n_eval_starts must be positive"),
    ({"eval_cap": 0}, r"^eval_cap must be positive"),
    ({"config": LSPI._replace(ridge=-1.0)}, r"^config\.ridge must be"),
    ({"basis": MC_TILES}, r"^basis\.features does not accept a state of dimension 4"),
    ({"initial": (_tr(d=2), np.ones(4, bool))}, r"^initial\.s_tm1 must have shape \(n, 4\)"),
    ({"initial": (_tr(a_tm1=np.array([0, 0, 0, 4])), np.ones(4, bool))},
     r"^initial\.a_tm1 must lie"),
    ({"initial": (_tr(), np.ones(2, bool))}, r"^mask must have shape \(4\)"),
    ({"initial": _tr()}, r"^initial must be a \(Transitions, mask\) pair"),
])
def test_online_lspi_bad_input(kwargs, match):
    args = dict(key=KEY, task=CP, params=CPP, basis=CP_BASIS, config=LSPI, num_rounds=2,
                samples_per_round=20, num_envs=10)
    args.update(kwargs)
    _fails(match, rl.online_lspi, **args)


@pytest.mark.parametrize("config, match", [
    (rl.SarsaConfig(num_episodes=0), r"^config\.num_episodes must be positive"),
    (rl.SarsaConfig(max_episode_steps=0), r"^config\.max_episode_steps must be positive"),
    (rl.SarsaConfig(alpha=0.0), r"^config\.alpha must be positive"),
    (rl.SarsaConfig(lam=1.5), r"^config\.lam must be in \[0, 1\]"),
    (rl.SarsaConfig(epsilon=-0.1), r"^config\.epsilon must be in \[0, 1\]"),
    (rl.SarsaConfig(gamma=2.0), r"^config\.gamma must be in \[0, 1\]"),
    ((200, 1000), r"^config must be a SarsaConfig"),
])
def test_train_sarsa_bad_config(config, match):
    _fails(match, rl.train_sarsa, KEY, MC, MCP, MC_TILES, config)


def test_train_sarsa_bad_features_and_names():
    cfg = rl.SarsaConfig(num_episodes=1, max_episode_steps=2)
    _fails(r"^features\.features does not accept a state of dimension 2", rl.train_sarsa, KEY,
           MC, MCP, rl.tile_coding([0.0], [1.0]), cfg)
    _fails(r"^features must be a Basis", rl.train_sarsa, KEY, MC, MCP, np.zeros(3), cfg)
    _fails(r"^key must be a PRNG key", rl.train_sarsa, 0, MC, MCP, MC_TILES, cfg)
    _fails(r"^basis must be a Basis", rl.greedy_policy, np.zeros(3), 2)
    _fails(r"^num_actions must be positive", rl.greedy_policy, MC_TILES, 0)
    _fails(r"^unknown source task 'cartpole'", rl.source_setup, "cartpole")


@pytest.mark.parametrize("fn, args, match", [
    (rl.rbf_basis, (np.zeros(3),), r"^centres must be a non-empty \[c, d\] array"),
    (rl.rbf_basis, (np.zeros((0, 2)),), r"^centres must be a non-empty"),
    (rl.rbf_basis, (np.full((2, 2), np.nan),), r"^centres must be finite"),
    (rl.rbf_basis, (np.zeros((2, 2)), [1.0, 2.0, 3.0]),
     r"^sigma2 must be a scalar or have shape \(2,\)"),
    (rl.rbf_basis, (np.zeros((2, 2)), 0.0), r"^sigma2 must be positive"),
    (rl.rbf_basis, (np.zeros((2, 2)), np.inf), r"^sigma2 must be positive and finite"),
    (rl.grid_centres, ([],), r"^per_dim must hold"),
    (rl.grid_centres, ([[0.0], []],), r"^per_dim must hold"),
    (rl.grid_centres, ([[0.0, np.nan]],), r"^per_dim\[0\] must be finite"),
    (rl.tile_coding, ([1.0], [0.0]), r"need low < high"),
    (rl.tile_coding, ([0.0], [np.inf]), r"^high must be finite"),
    (rl.tile_coding, ([], []), r"^low must hold at least one dimension"),
    (rl.tile_coding, ([0.0], [1.0], 0), r"^num_tilings must be positive"),
    (rl.tile_coding, ([0.0], [1.0], 2.5), r"^num_tilings must be a positive integer"),
    (rl.tile_coding, ([0.0], [1.0], 2, 0), r"^tiles_per_dim must be positive"),
    (rl.tile_coding, ([0.0], [1.0], 2, 2.5), r"^tiles_per_dim must be an int"),
    (rl.tile_coding, ([0.0, 0.0], [1.0, 1.0], 2, [2, 2, 2]),
     r"^tiles_per_dim must be an int or 2 ints"),
    (rl.tile_coding, ([0.0], [1.0], 2, 2, [True, False]), r"^wrap must be a bool or 1 bools"),
])
def test_basis_bad_args(fn, args, match):
    _fails(match, fn, *args)


# ======================================================================================= rbm

RNG = np.random.default_rng(0)
SRC = RNG.normal(size=(40, 5)).astype(np.float32)
TGT = RNG.normal(size=(30, 9)).astype(np.float32)
FT = ftrrbm.init(KEY, 5, 9, 8, 4)


@pytest.mark.parametrize("sizes, kwargs, match", [
    ((0, 9, 8, 4), {}, r"^n_source must be positive"),
    ((5, -1, 8, 4), {}, r"^n_target must be positive"),
    ((5, 9, 0, 4), {}, r"^n_hidden must be positive"),
    ((5, 9, 8, 0), {}, r"^n_factors must be positive"),
    ((5, 9, 8.0, 4), {}, r"^n_hidden must be a positive integer"),
    ((5, 9, 8, 4), {"factor_std": 0.0}, r"^factor_std must be positive"),
])
def test_ftrrbm_init_bad_sizes(sizes, kwargs, match):
    _fails(match, ftrrbm.init, KEY, *sizes, **kwargs)


@pytest.mark.parametrize("sizes, kwargs, match", [
    ((0, 9, 8), {}, r"^n_source must be positive"),
    ((5, 0, 8), {}, r"^n_target must be positive"),
    ((5, 9, -3), {}, r"^n_hidden must be positive"),
    ((5, 9, 8), {"weight_std": -0.1}, r"^weight_std must be positive"),
])
def test_trrbm_init_bad_sizes(sizes, kwargs, match):
    _fails(match, trrbm.init, KEY, *sizes, **kwargs)
CFG = rbm.TrainConfig(batch_size=10, max_epochs=1)


@pytest.mark.parametrize("source, target, match", [
    (SRC[0], TGT, r"^source must be a 2-d array"), (SRC, TGT[None], r"^target must be a 2-d"),
    (SRC[:, :4], TGT, r"^source \(40, 4\) / target \(30, 9\) do not match the model's layer sizes"),
    (SRC, TGT[:, :8], r"^source \(40, 5\) / target \(30, 8\) do not match"),
    (SRC[:0], TGT, r"^source must hold at least 1 rows"),
    (SRC, TGT[:0], r"^target must hold at least 1 rows"),
    (np.where(SRC > 2, np.nan, SRC), TGT, r"^source must be finite, found nan"),
    (SRC, np.where(TGT > 2, np.inf, TGT), r"^target must be finite, found inf"),
])
def test_rbm_train_bad_samples(source, target, match):
    _fails(match, rbm.train, KEY, ftrrbm, FT, source, target, CFG)


@pytest.mark.parametrize("change, match", [
    ({"batch_size": 0}, r"^config\.batch_size must be positive"),
    ({"batch_size": -10}, r"^config\.batch_size must be positive"),
    ({"learning_rate": 0.0}, r"^config\.learning_rate must be positive"),
    ({"learning_rate": -1e-2}, r"^config\.learning_rate must be positive"),
    ({"learning_rate": float("nan")}, r"^config\.learning_rate must be positive and finite"),
    ({"k": 0}, r"^config\.k must be positive"), ({"max_epochs": 0}, r"^config\.max_epochs must be"),
    ({"patience": 0}, r"^config\.patience must be"),
    ({"paired": True}, r"^paired training needs as many source as target rows, got 40 and 30"),
])
def test_rbm_train_bad_config(change, match):
    _fails(match, rbm.train, KEY, ftrrbm, FT, SRC, TGT, CFG._replace(**change))


def test_rbm_train_rejects_non_finite_params():
    bad = FT._replace(target_bias=jnp.full_like(FT.target_bias, jnp.nan))
    _fails(r"^params must be finite", rbm.train, KEY, ftrrbm, bad, SRC, TGT, CFG)


@pytest.mark.parametrize("args, kwargs, match", [
    ((SRC[0], TGT, 8, 4), {}, r"^source must be a 2-d array"),
    ((SRC, TGT[:, 0], 8, 4), {}, r"^target must be a 2-d array"),
    ((SRC[:1], TGT, 8, 4), {}, r"^source must hold at least 2 rows"),
    ((SRC, TGT[:0], 8, 4), {}, r"^target must hold at least 2 rows"),
    ((np.full_like(SRC, np.nan), TGT, 8, 4), {}, r"^source must be finite"),
    ((SRC, TGT, 0, 4), {}, r"^n_hidden must be positive"),
    ((SRC, TGT, 8.0, 4), {}, r"^n_hidden must be a positive integer"),
    ((SRC, TGT, 8, 0), {}, r"^n_factors must be positive"),
    ((SRC, TGT, 8, 4), {"config": CFG._replace(learning_rate=0.0)}, r"^config\.learning_rate"),
    ((SRC, TGT, 8, 4), {"config": CFG._replace(batch_size=-1)}, r"^config\.batch_size"),
])
def test_rbm_fit_bad_input(args, kwargs, match):
    _fails(match, rbm.fit, KEY, ftrrbm, *args, **kwargs)


def test_rbm_mapping_bad_settings():
    _fails(r"^n_hidden must be positive", rbm.rbm_mapping, ftrrbm, 0, 4)
    _fails(r"^k must be positive", rbm.rbm_mapping, ftrrbm, 8, 4, k=0)
    mapping = rbm.rbm_mapping(ftrrbm, 8, 4, config=CFG)
    _fails(r"^source must hold at least 2 rows", mapping.fit, KEY, SRC[:1], TGT)
    _fails(r"^target must be finite", mapping.fit, KEY, SRC, np.full_like(TGT, np.inf))
    # TrRBM too (zero parameters of the right shapes: no random init to run).
    tr_params = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype),
                             jax.eval_shape(lambda k: trrbm.init(k, 5, 9, 8), KEY))
    _fails(r"do not match the model's layer sizes", rbm.train, KEY, trrbm, tr_params, SRC,
           TGT[:, :7], CFG)


# ================================================================ transfer and the baselines

def test_transfer_pieces_that_check_their_input():
    _fails(r"^n must be positive", transfer.random_triplets, KEY, CP, CPP, 0)
    _fails(r"^sizes must be a non-empty list of counts in \[1, 4\]", transfer.prefix_masks, 4, (0,))
    _fails(r"^sizes must be", transfer.prefix_masks, 4, (5,))
    _fails(r"^sizes must be", transfer.prefix_masks, 4, ())
    _fails(r"^triplets must be finite", transfer.label, np.full((2, 9), np.nan), CP, CPP)
    _fails(r"^action_sign must be -1 or \+1", baselines.hand_coded_mapping, action_sign=0.5)
    _fails(r"^force must be positive", baselines.hand_coded_mapping, force=0.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"n_atoms": 0}, r"^n_atoms must be positive"), ({"n_inducing": -1}, r"^n_inducing must be"),
    ({"n_dict_iter": 1.5}, r"^n_dict_iter must be a positive integer"),
    ({"lam": 0.0}, r"^lam must be positive"), ({"gp_learning_rate": -1.0}, r"^gp_learning_rate"),
    ({"n_gp_steps": -1}, r"^n_gp_steps must be a non-negative integer"),
    ({"chunk_size": 0}, r"^chunk_size must be positive"),
    ({"approximation": "vfe"}, r"^unknown approximation 'vfe'"),
    ({"align": "usge"}, r"^unknown align 'usge'.*did you mean 'usage'"),
])
def test_sparse_coded_mapping_bad_settings(kwargs, match):
    _fails(match, baselines.sparse_coded_mapping, **kwargs)


def test_sparse_coded_mapping_bad_samples():
    m = baselines.sparse_coded_mapping(n_atoms=4, n_inducing=8)
    _fails(r"^source must hold at least 8 rows", m.fit, KEY, SRC[:7], TGT)
    _fails(r"^source must be a 2-d array", m.fit, KEY, SRC[0], TGT)
    _fails(r"^target must hold at least 1 rows", m.fit, KEY, SRC, TGT[:0])
    _fails(r"^target must be finite, found nan", m.fit, KEY, SRC, np.full_like(TGT, np.nan))
    # apply checks against the fitted state's source width before any computation.
    fake = sparse_mapping.SparseMappingState(*([jnp.zeros(5)] * 2 + [jnp.zeros(9)] * 2),
                                             jnp.zeros((4, 5)), jnp.zeros((4, 9)),
                                             jnp.zeros(40, jnp.int32), None)
    _fails(r"^source must have shape \(n, 5\), got \(3, 4\)", m.apply, KEY, fake, SRC[:3, :4])
    _fails(r"^source must be finite", m.apply, KEY, fake, np.full((3, 5), np.inf))
    _fails(r"^state must be the SparseMappingState", m.apply, KEY, {"gp": None}, SRC[:3])


def test_sparse_building_blocks_name_bad_shapes():
    _fails(r"^target_codes must have shape \(n, 3\)", sparse_mapping.nearest_code_pairs,
           jnp.zeros((4, 3)), jnp.zeros((5, 2)))
    _fails(r"^source_codes must hold at least 1 rows", sparse_mapping.nearest_code_pairs,
           jnp.zeros((0, 3)), jnp.zeros((5, 3)))
    _fails(r"^codes must have shape \(n, 2\)", sparse_mapping.align_atoms, jnp.eye(2),
           jnp.zeros((3, 4)))
    # Jitted cores: the shape checks run while tracing, before any compile.
    _fails(r"^x must have shape \(3\)", sparse_coding.sparse_codes, jnp.eye(3), jnp.zeros(4), 0.1)
    _fails(r"^x must be a 2-d array", sparse_coding.learn_dictionary, KEY, jnp.zeros(4), 2, 0.1)
    _fails(r"^y must have shape \(10, n\)", sparse_gp.fit_sparse_gp, KEY, jnp.zeros((10, 2)),
           jnp.zeros((9, 1)), n_inducing=4)
    _fails(r"n_inducing \(12\) must not exceed the number of points \(10\)",
           sparse_gp.fit_sparse_gp, KEY, jnp.zeros((10, 2)), jnp.zeros((10, 1)), n_inducing=12)


# =================================================================== sweep, io and the CLI

@pytest.mark.parametrize("seeds", [0, -1, [], [[1, 2]], [0.5], "3", True, [1, -2], [2**32]])
def test_sweep_run_bad_seeds(seeds):
    _fails(r"^seeds ", sweep.run, lambda key: jnp.zeros(()), seeds)


def test_sweep_run_bad_fn_and_devices():
    _fails(r"^fn must be a callable", sweep.run, 3, 2)
    _fails(r"^devices must name at least one device", sweep.run, lambda k: jnp.zeros(()), 2,
           devices=[])


def test_sweep_run_bad_per_seed_args():
    fn = lambda key, *args: jnp.zeros(())
    _fails(r"^per_seed_args\[0\] leaf \['lr'\] has leading axis 3, expected 5 \(one per seed\)",
           sweep.run, fn, 5, {"lr": np.zeros(3)})
    _fails(r"^per_seed_args\[1\] has leading axis 4, expected 2", sweep.run, fn, 2,
           np.zeros(2), np.zeros((4, 3)))
    _fails(r"^per_seed_args\[0\] leaf \[1\] is a scalar, expected a leading axis of 3",
           sweep.run, fn, 3, (np.zeros(3), 0.5))
    _fails(r"^per_seed_args\[0\] leaf \['name'\] must be a numeric array", sweep.run, fn, 2,
           {"name": np.array(["a", "b"])})
    _fails(r"^per_seed_args\[0\] is a PRNG key array", sweep.run, fn, 2,
           jax.random.split(KEY, 2))
    # The chunked path checks the arguments before its first call too.
    _fails(r"^per_seed_args\[0\] has leading axis 6, expected 5", sweep.run, fn, 5,
           np.zeros(6), chunk=2)


def test_sweep_grid_and_unflatten_bad_input():
    _fails(r"^seeds ", sweep.grid, 0, lr=[0.1])
    _fails(r"^lr must be a non-empty list or array", sweep.grid, 2, lr=[])
    _fails(r"^lr must be a non-empty list or array", sweep.grid, 2, lr=0.1)
    _fails(r"^momentum must hold numbers", sweep.grid, 2, momentum=["high"])
    _fails(r"^shape must be a tuple of positive integers", sweep.unflatten, np.zeros(4), (2, 0))
    _fails(r"has no leading axis of 6 = prod\(\(3, 2\)\)", sweep.unflatten, np.zeros(4),
           (3, 2))


def test_io_load_bad_paths_and_files(tmp_path):
    _fails(r"must end in '\.npz'", io.load, tmp_path / "model.pkl")
    _fails(r"^no model file at", io.load, tmp_path / "missing.npz")
    _fails(r"^path must be a file path", io.load, 3)
    path = io.save(tmp_path / "m.npz", {"w": np.arange(6.0).reshape(2, 3)}, kind="test")
    _fails(r"holds a 'test' model, expected kind 'ftrrbm'", io.load, path, kind="ftrrbm")
    _fails(r"does not match the template", io.load, path, like={"w": np.zeros((3, 2))})
    data = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    _fails(str(truncated).replace(".", r"\."), io.load, truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(os.urandom(256))
    _fails(r"garbage\.npz", io.load, garbage)


@pytest.mark.parametrize("seeds", ["0", "-3"])
def test_cli_rejects_non_positive_seeds(seeds, capsys):
    with _NoCompile():
        assert cli.main(["run", "ip-cp", "--seeds", seeds, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--seeds must be a positive integer" in err and seeds in err


# A bare call prints the help and returns 2 (tests/test_cli.py).
@pytest.mark.parametrize("argv", [["frobnicate"], ["run"], ["run", "nope"],
                                  ["run", "ip-cp", "--seeds", "abc"], ["bench", "tasks", "--bogus"],
                                  ["run", "robustness", "--source", "xx"]])
def test_cli_argparse_errors_exit_2(argv, capsys):
    assert cli.main(argv) == 2
    assert "error" in capsys.readouterr().err


def test_cli_turns_a_jobs_value_error_into_exit_2(monkeypatch, capsys):
    def job(args):
        raise ValueError("n_hidden must be positive, got 0")

    monkeypatch.setattr(cli, "_resolve", lambda group, name: job)
    assert cli.main(["run", "ip-cp", "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # nothing on stdout with --json when a job fails
    assert "rbmtransfer: error: n_hidden must be positive, got 0" in captured.err


# ============================================================================ property tests

_FIELDS = ("s_tm1", "a_tm1", "r_t", "s_t", "terminated_t", "truncated_t")


@st.composite
def _transitions_case(draw):
    """Random (n, d) transitions, maybe with one field's shape corrupted; the field or None."""
    n, d = draw(st.integers(1, 6)), draw(st.integers(1, 5))
    tr = _tr(n=n, d=d)
    field = draw(st.sampled_from((None,) + _FIELDS))
    if field is None:
        return tr, d, None
    old = getattr(tr, field).shape
    if draw(st.booleans()) or len(old) == 1:  # change a length (or add an axis)
        axis = draw(st.integers(0, len(old) - 1))
        deltas = [-1, 1, 2] if old[axis] > 1 else [1, 2]
        delta = draw(st.sampled_from(deltas))
        shape = tuple(s + delta if i == axis else s for i, s in enumerate(old))
        if draw(st.booleans()) and len(old) == 1:
            shape = old + (draw(st.integers(1, 3)),)
    else:  # drop an axis
        shape = old[:-1]
    value = np.zeros(shape, getattr(tr, field).dtype)
    if field == "s_tm1":  # d is read from s_tm1: the mismatch then shows on s_t
        return tr._replace(s_tm1=value), d, ("s_tm1", "s_t")
    return tr._replace(**{field: value}), d, (field,)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_transitions_case(), st.integers(1, 4))
def test_property_transition_shapes(case, num_actions):
    tr, d, bad = case
    params = CPP._replace(action_values=jnp.arange(num_actions, dtype=jnp.float32))
    if bad is None:
        # Valid shapes pass the checks (traced only: no compile per random shape).
        out = jax.eval_shape(tasks.to_triplets, tr, params)
        assert out.shape == (tr.s_tm1.shape[0], 2 * d + 1)
        return
    alternatives = "|".join(rf"transitions\.{f} " for f in bad)
    msg = _fails(alternatives, tasks.to_triplets, tr, params)
    assert "transitions." in msg
    basis = rl.rbf_basis(np.zeros((1, d)), 1.0)
    _fails(alternatives + r"|basis\.features", rl.lspi, tr, basis, num_actions, LSPI)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 7), st.integers(1, 7), st.integers(0, 5), st.integers(0, 5),
       st.integers(1, 4), st.integers(1, 4))
def test_property_rbm_layer_sizes(ns, nt, m, n, ns_model, nt_model):
    # Zero parameters of the model's shapes (no random init to run for every drawn shape).
    params = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(
        lambda k: ftrrbm.init(k, ns_model, nt_model, 3, 2), KEY))
    source, target = np.zeros((m, ns), np.float32), np.zeros((n, nt), np.float32)
    ok = m >= 1 and n >= 1 and ns == ns_model and nt == nt_model
    if ok:  # the host checks accept it (training itself is not run here)
        rbm_train.check_inputs(ftrrbm, params, source, target, CFG)
        return
    msg = _fails(r"^(source|target)", rbm.train, KEY, ftrrbm, params, source, target, CFG)
    if m == 0 or n == 0:
        assert "at least 1 rows" in msg
    else:
        assert f"source {(m, ns)} / target {(n, nt)} do not match" in msg


_BAD_SIZES = st.one_of(st.integers(-3, 0), st.floats(allow_nan=True, allow_infinity=True),
                       st.booleans(), st.none(), st.text(max_size=2))


@settings(max_examples=80, deadline=None)
@given(st.sampled_from(["random_transitions", "random_episodes", "rollout", "evaluate",
                        "online_lspi"]), st.integers(0, 1), _BAD_SIZES, st.integers(1, 5))
def test_property_non_positive_sizes(entry, which, bad, good):
    """Any non-positive-integer size is refused by name; a valid one gets past its check."""
    calls = {
        "random_transitions": (("n", "num_envs"),
                               lambda a, b: tasks.random_transitions(KEY, CP, CPP, a, b)),
        "random_episodes": (("n_episodes", "max_len"),
                            lambda a, b: tasks.random_episodes(KEY, CP, CPP, a, b)),
        "rollout": (("num_envs", "num_steps"),
                    lambda a, b: tasks.rollout(KEY, CP, CPP, _policy, None, a, b)),
        "evaluate": (("n_starts", "cap"),
                     lambda a, b: rl.evaluate(KEY, CP, CPP, _policy, None, a, b)),
        "online_lspi": (("num_envs", "n_eval_starts"), lambda a, b: rl.online_lspi(
            KEY, CP, CPP, CP_BASIS, LSPI, num_envs=a, n_eval_starts=b)),
    }
    names, call = calls[entry]
    # The bad size goes in position `which`, the other gets a valid value: the error must
    # name the bad one (so the valid one passed its check).
    args = (bad, good) if which == 0 else (good, bad)
    _fails(rf"^{names[which]} must be", call, *args)


# ============================================ rbm: model, key, optimiser settings, transfer

@pytest.mark.parametrize("change, match", [
    ({"momentum": -0.1}, r"^config\.momentum must be >= 0"),
    ({"weight_decay": -1e-4}, r"^config\.weight_decay must be >= 0"),
    ({"recon_clip": 0.0}, r"^config\.recon_clip must be positive"),
    ({"recon_clip": -5.0}, r"^config\.recon_clip must be positive"),
    ({"max_grad_norm": 0.0}, r"^config\.max_grad_norm must be positive"),
    ({"min_rel_improvement": -1e-3}, r"^config\.min_rel_improvement must be a number in \[0, 1\)"),
    ({"min_rel_improvement": 1.0}, r"^config\.min_rel_improvement must be a number in \[0, 1\)"),
    ({"learning_rate": float("inf")}, r"^config\.learning_rate must be positive and finite"),
    ({"k": -1}, r"^config\.k must be positive"), ({"k": 1.5}, r"^config\.k must be a positive int"),
    ({"optimizer": "sgd"}, r"^config\.optimizer must be an optax GradientTransformation"),
])
def test_rbm_train_bad_optimiser_settings(change, match):
    _fails(match, rbm.train, KEY, ftrrbm, FT, SRC, TGT, CFG._replace(**change))
    _fails(match, rbm.fit, KEY, ftrrbm, SRC, TGT, 8, 4, CFG._replace(**change))
    _fails(match, rbm.rbm_mapping, ftrrbm, 8, 4, CFG._replace(**change))


def test_rbm_default_optimiser_settings_ignored_with_a_custom_optimiser():
    import optax
    cfg = CFG._replace(optimizer=optax.sgd(1e-2), momentum=-1.0, max_grad_norm=0.0)
    rbm_train.check_inputs(ftrrbm, FT, SRC, TGT, cfg)  # accepted: those settings are unused
    for ok in (0.0, 0.5):  # edge values that stay valid
        rbm_train.check_config(CFG._replace(momentum=ok, weight_decay=ok, min_rel_improvement=ok))
    rbm_train.check_config(CFG._replace(recon_clip=None, max_grad_norm=None))


@pytest.mark.parametrize("model", ["ftrrbm", None, rbm.gibbs, 3])
def test_rbm_entry_points_reject_a_non_model(model):
    _fails(r"^model must be a model module", rbm.train, KEY, model, FT, SRC, TGT, CFG)
    _fails(r"^model must be a model module", rbm.fit, KEY, model, SRC, TGT, 8, 4, CFG)
    _fails(r"^model must be a model module", rbm.rbm_mapping, model, 8, 4)
    _fails(r"^model must be a model module", rbm.map_source_to_target, KEY, model, FT, SRC)


@pytest.mark.parametrize("key", [0, np.zeros(3, np.uint32), "key", jax.random.split(KEY, 2)])
def test_rbm_entry_points_reject_a_bad_key(key):
    _fails(r"^key must be", rbm.train, key, ftrrbm, FT, SRC, TGT, CFG)
    _fails(r"^key must be", rbm.fit, key, ftrrbm, SRC, TGT, 8, 4, CFG)
    _fails(r"^key must be", rbm.map_source_to_target, key, ftrrbm, FT, SRC)


def test_rbm_n_factors_must_match_the_model():
    msg = _fails(r"^n_factors must be None for trrbm", rbm.fit, KEY, trrbm, SRC, TGT, 8, 4, CFG)
    assert "got 4" in msg
    _fails(r"^n_factors must be None for trrbm", rbm.rbm_mapping, trrbm, 8, 4)
    _fails(r"^n_factors must be a positive integer", rbm.rbm_mapping, ftrrbm, 8, 2.5)
    _fails(r"^n_factors must be positive", rbm.rbm_mapping, ftrrbm, 8, -1)
    _fails(r"^n_hidden must be a positive integer", rbm.rbm_mapping, trrbm, "8")
    _fails(r"^config must be a TrainConfig", rbm.rbm_mapping, ftrrbm, 8, 4, {"k": 1})
    _fails(r"^k must be positive", rbm.rbm_mapping, ftrrbm, 8, 4, k=-1)
    _fails(r"^init_kwargs \['weight_std'\] are not accepted by", rbm.fit, KEY, ftrrbm, SRC,
           TGT, 8, 4, CFG, weight_std=0.1)
    rbm.rbm_mapping(trrbm, 8, None)  # valid: built without error
    rbm.rbm_mapping(ftrrbm, 8, None)  # valid: FTrRBM's default number of factors


# A trained-looking state without training: zero params and the identity standardisers.
STATE = rbm.TrainedMapping(FT, rbm.standardise.fit(SRC[:, :5]), rbm.standardise.fit(TGT))


@pytest.mark.parametrize("state, source, kwargs, match", [
    (STATE, SRC[0], {}, r"^source_triplets must be a 2-d array"),
    (FT, SRC[0], {}, r"^source_triplets must be a 2-d array"),
    (STATE, SRC[:, :4], {}, r"^source_triplets must have shape \(n, 5\), got \(40, 4\)"),
    (FT, np.zeros((3, 6)), {}, r"^source_triplets must have shape \(n, 5\)"),
    (STATE, SRC[:0], {}, r"^source_triplets must hold at least 1 rows"),
    (STATE, np.where(SRC > 2, np.nan, SRC), {}, r"^source_triplets must be finite, found nan"),
    (FT, np.full((2, 5), np.inf), {}, r"^source_triplets must be finite, found inf"),
    (STATE, SRC, {"k": 0}, r"^k must be positive"),
    (STATE, SRC, {"k": -1}, r"^k must be positive"),
    (STATE, SRC, {"k": 2.0}, r"^k must be a positive integer"),
    (STATE, SRC, {"vt_init": np.zeros((40, 8))}, r"^vt_init must have shape \(40, 9\)"),
    (STATE, SRC, {"vt_init": np.zeros((39, 9))}, r"^vt_init must have shape \(40, 9\)"),
    (STATE, SRC, {"vt_init": np.full((40, 9), np.nan)}, r"^vt_init must be finite"),
    (STATE._replace(source_scaler=rbm.standardise.fit(SRC[:, :4])), SRC[:, :4], {},
     r"^state\.source_scaler has width 4 but state\.params has 5 source units"),
    (STATE._replace(target_scaler=rbm.standardise.fit(TGT[:, :8])), SRC, {},
     r"^state\.target_scaler has width 8 but state\.params has 9 target units"),
    ("ftrrbm", SRC, {}, r"^state must be a TrainedMapping or the model's params"),
])
def test_map_source_to_target_bad_input(state, source, kwargs, match):
    _fails(match, rbm.map_source_to_target, KEY, ftrrbm, state, source, **kwargs)


def test_map_source_to_target_under_trace_checks_shapes_only():
    # Shapes are still refused while tracing (no compile: eval_shape only traces).
    with pytest.raises(ValueError, match=r"^source_triplets must have shape \(n, 5\)"):
        jax.eval_shape(lambda s: rbm.map_source_to_target(KEY, ftrrbm, STATE, s, 2),
                       jax.ShapeDtypeStruct((3, 4), jnp.float32))
    # Values cannot be checked on a tracer: NaN / empty input pass the checks there.
    out = jax.eval_shape(lambda s: rbm.map_source_to_target(KEY, ftrrbm, STATE, s, 2),
                         jax.ShapeDtypeStruct((0, 5), jnp.float32))
    assert out.shape == (0, 9)
    out = jax.eval_shape(lambda k, st, s: rbm.map_source_to_target(k, ftrrbm, st, s, 2),
                         KEY, STATE, jnp.full((3, 5), jnp.nan))
    assert out.shape == (3, 9)
