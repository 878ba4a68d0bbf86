"""experiments/mc3d_transfer.py at tiny sizes: one seed, one small budget; every arm is
reported, and the arms draw the seed's own random and uniform target samples."""
import copy
import importlib.util
import pathlib

import jax
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import guard, tasks
from rbmtransfer.jobs.validate_goal import uniform_transitions

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def mc():
    spec = importlib.util.spec_from_file_location("_mc3d_transfer",
                                                  ROOT / "experiments" / "mc3d_transfer.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def small(mc):
    setup = mc.Setup(n_starts=2, cap=30, per_dim=2, map_rows=64, beam_width=4,
                     n_source_random=300, n_target_random=400,
                     guard_config=guard.GuardConfig(horizon=10, n_starts=2,
                                                    lspi_iterations=2))
    return setup, mc.fit(setup, 7)


def test_one_seed_reports_every_arm_and_option(mc, small):
    setup, fitted = small
    r = mc.seed_result(setup, 7, 120, fitted)
    assert r["seed"] == 7 and r["budget"] == 120
    assert tuple(r["arms"]) == mc.ARMS[:-2] + ("map_set_choice", "guard")
    for arm in r["arms"].values():
        assert set(arm) == {"steps", "solved", "iterations", "converged", "goal_share",
                            "cell_coverage", "action_counts", "first_greedy_actions"}
        assert sum(arm["action_counts"]) == 120 and sum(arm["first_greedy_actions"]) == 2
        assert 0 < arm["steps"] <= 30 and 0.0 <= arm["goal_share"] <= 1.0
        assert 0.0 < arm["cell_coverage"] <= 1.0
    assert tuple(r["options"]) == mc.OPTION_NAMES and len(mc.OPTION_NAMES) == 7
    assert all(np.isfinite(o["true_one_step_error"]) for o in r["options"].values())
    assert r["arms"]["map_set_choice"] == r["arms"][r["map_set_choice"]]
    assert r["guard"]["choice"] in guard.CANDIDATES and r["map_set_why"].startswith("kept ")
    assert set(r["guard"]["holds_actions"]) == set(guard.CANDIDATES)
    assert r["guard"]["why"].startswith("guard ")
    s = mc.summary([r, {**copy.deepcopy(r), "seed": 8}], [120])["120"]
    assert s["seeds"] == [7, 8] and s["vs_random"]["random"]["mean"] == 0.0
    assert set(s["mean_steps"]) == set(mc.ARMS)


def test_the_arms_share_the_seeds_own_target_samples(mc, small):
    setup, fitted = small
    x = mc.draw_sets(setup, 7, 120, fitted)
    k = mc._keys(7)
    alone = tasks.random_transitions(k["rand"], setup.t3, setup.p3, 120,
                                     num_envs=mc.RANDOM_ENVS)
    tol.exact(x["sets"]["random"], alone)
    uni = uniform_transitions(k["uni"], setup.t3, setup.p3, 120, setup.low, setup.high)
    got = x["sets"]["uniform"]
    tol.exact([got.s_tm1, got.a_tm1, got.r_t], [uni.s_tm1, uni.a_tm1, uni.r_t])
    tol.same_math(got.s_t, uni.s_t, terms=10, scale=1.0)   # the step in and out of a jit
    # The random arm's result is LSPI on those samples by themselves, and the guard's
    # target-data candidate is the same samples.
    assert mc._solved(setup, alone, k["eval"]) == mc._solved(setup, x["sets"]["random"],
                                                             k["eval"])
    cands = setup.guarded.candidates(k["apply"], x["state"], x["source"],
                                     tasks.to_triplets(alone, setup.p3))
    tol.exact(cands[guard.CANDIDATES.index("target_data")], tasks.to_triplets(alone, setup.p3))
    assert jax.tree.map(np.shape, x["sets"]["injective"]) == jax.tree.map(np.shape, alone)
