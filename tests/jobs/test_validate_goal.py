"""`rbmtransfer validate mc3d` and `validate mc` (`validate_goal`): their samples, their
reference policies, their bases, and a smoke run."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import cli, tasks
from rbmtransfer.jobs import validate_mc as v2
from rbmtransfer.jobs import validate_mc3d as v
from rbmtransfer.jobs.validate_goal import run_goal, uniform_transitions
from rbmtransfer.rl import evaluate, mountain_car_3d_basis, mountain_car_basis
from rbmtransfer.tasks import mountain_car, mountain_car_3d

MC3, MC3P = tasks.make("mountain_car_3d")
MC, MCP = tasks.make("mountain_car", "gymnasium")


def test_uniform_transitions_cover_the_box_and_follow_the_task(key):
    low, high = mountain_car_3d.state_box(MC3P)
    tr = jax.jit(lambda k: uniform_transitions(k, MC3, MC3P, 4000, low, high))(key)
    s = np.asarray(tr.s_tm1)
    assert np.all((s >= np.asarray(low)) & (s <= np.asarray(high)))
    assert np.all(s.max(0) - s.min(0) >= 0.95 * np.asarray(high - low))
    tol.exact(np.bincount(np.asarray(tr.a_tm1), minlength=5) > 600, np.ones(5, bool))
    want = jax.vmap(MC3.dynamics, in_axes=(None, 0, 0, None))(key, tr.s_tm1, tr.a_tm1, MC3P)
    tol.same_math(tr.s_t, want, terms=10, scale=1.0)   # vmapped in and out of a jit
    tol.exact(tr.terminated_t, np.asarray((want[:, 0] >= 0.5) & (want[:, 1] >= 0.5)))
    tol.exact(tr.r_t, np.full(4000, -1.0, np.float32))


def test_mountain_cars_state_box_is_its_bounds():
    low, high = mountain_car.state_box(MCP)
    tol.exact(np.asarray(low), np.array([-1.2, -0.07], np.float32))
    tol.exact(np.asarray(high), np.array([0.6, 0.07], np.float32))


@pytest.mark.parametrize("task, params, pump, na", [(MC3, MC3P, v.pump_policy, 5),
                                                    (MC, MCP, v2.pump_policy, 3)])
def test_the_pumping_policies_solve_their_task(key, task, params, pump, na):
    ev = evaluate(key, task, params, pump, None, 8, cap=2000)
    steps = np.asarray(ev.steps)
    assert np.all(steps < 1000)                        # well within the 2000 cap
    assert 0 <= int(pump(None, jnp.zeros(task.state_dim))) < na


def test_bases_and_bad_sizes():
    b = mountain_car_3d_basis(3)
    assert b.num_features == 82 and mountain_car_basis(4).num_features == 17
    phi = b.features(jnp.array([-1.2, 0.6, -0.07, 0.07]))
    # The constant, then a centre on that corner of the box: exp(0), exactly 1.
    tol.exact(phi[0], np.float32(1.0))
    tol.exact(phi[1:].max(), np.float32(1.0))
    tol.exact(mountain_car_basis(4).features(jnp.array([0.6, -0.07]))[1:].max(),
              np.float32(1.0))
    for make_basis in (mountain_car_3d_basis, mountain_car_basis):
        with pytest.raises(ValueError, match="per_dim must be at least 2"):
            make_basis(1)


@pytest.mark.parametrize("learner", [v.MC3D, v2.MC])
def test_smoke_run_reports_every_budget_and_seed(learner):
    res = run_goal(learner, seeds=2, budgets=(300,), n_starts=2, cap=30, per_dim=2)
    assert res["budgets"] == [300] and len(res["steps_per_seed"]) == 1
    assert len(res["steps_per_seed"][0]) == 2 and len(res["ci95"]) == 1
    assert all(0 < s <= 30 for s in res["steps_per_seed"][0])
    assert res["development_seeds"] == [101, 102, 103] and res["seed"] == 0
    assert 0.0 <= res["fraction_solved"][0] <= 1.0 and res["pump_policy_mean_steps"] <= 30
    assert res["task"] == learner.title


@pytest.mark.parametrize("name, target", [("mc3d", "validate_mc3d:mc3d_job"),
                                          ("mc", "validate_mc:mc_job")])
def test_cli_lists_the_job_and_refuses_one_seed(tmp_path, capsys, name, target):
    assert cli.JOBS[("validate", name)] == f"rbmtransfer.jobs.{target}"
    assert cli.main(["validate", name, "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "--seeds must be at least 2" in capsys.readouterr().err
