"""`rbmtransfer validate acrobot`: gymnax's Acrobot as a task (its reward read from s_t, its
box), the pump policy, the basis, a smoke run and the CLI entry."""
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

gymnax = pytest.importorskip("gymnax")
from gymnax.environments.classic_control.acrobot import EnvState  # noqa: E402

from rbmtransfer import cli, tasks  # noqa: E402
from rbmtransfer.jobs import validate_acrobot as v  # noqa: E402
from rbmtransfer.jobs import validate_goal  # noqa: E402
from rbmtransfer.rl import acrobot_basis, evaluate  # noqa: E402
from rbmtransfer.tasks import acrobot  # noqa: E402

ACRO, ACROP = acrobot.gymnax_acrobot()
ENV, ENV_PARAMS = gymnax.make("Acrobot-v1")


def _height(s):
    """[n, 1] the free end's height, the score gymnax's goal compares with 1."""
    s = np.asarray(s, np.float64)
    return (-np.cos(s[:, 0]) - np.cos(s[:, 0] + s[:, 1]))[:, None]


@jax.jit
def _gymnax_steps(key, s, a):
    """gymnax's own step from each state: (s_t, reward, done)."""
    def one(k, s, a):
        state = EnvState(joint_angle1=s[0], joint_angle2=s[1], velocity_1=s[2],
                         velocity_2=s[3], time=0)
        _, st, r, done, _ = ENV.step_env(k, state, a, ENV_PARAMS)
        return (jnp.stack([st.joint_angle1, st.joint_angle2, st.velocity_1, st.velocity_2]),
                r, done)
    return jax.vmap(one)(jax.random.split(key, s.shape[0]), s, a)


def test_the_reward_is_gymnaxs_on_its_own_steps(key):
    # States over the whole box (a fifth of them reach the goal in one step) and the pump
    # policy's episodes (which end at the goal): the reward of s_t is the step's reward.
    k_s, k_a, k_step, k_roll = jax.random.split(key, 4)
    low, high = acrobot.state_box(ACROP)
    s = jax.random.uniform(k_s, (2000, 4), minval=low, maxval=high)
    a = jax.random.randint(k_a, (2000,), 0, 3)
    s_t, r_gx, done_gx = _gymnax_steps(k_step, s, a)
    tr, _ = tasks.rollout(k_roll, ACRO, ACROP, v.pump_policy, None, 4, 200)
    s_t = np.concatenate([np.asarray(s_t), np.asarray(tr.s_t).reshape(-1, 4)])
    s_tm1 = np.concatenate([np.asarray(s), np.asarray(tr.s_tm1).reshape(-1, 4)])
    a = np.concatenate([np.asarray(a), np.asarray(tr.a_tm1).reshape(-1)])
    r_gx = np.concatenate([np.asarray(r_gx), np.asarray(tr.r_t).reshape(-1)])
    done_gx = np.concatenate([np.asarray(done_gx), np.asarray(tr.terminated_t).reshape(-1)])
    r = np.asarray(jax.vmap(ACRO.reward, in_axes=(0, 0, 0, None))(s_tm1, a, s_t, ACROP))
    done = np.asarray(jax.vmap(ACRO.terminated, in_axes=(0, None))(s_t, ACROP))
    assert 300 < (r_gx == 0).sum() < 1000 and np.asarray(tr.terminated_t).sum() >= 4
    clear = tol.same_flags(r == 0, r_gx == 0, _height(s_t), [1.0], terms=8, allow_unclear=2)
    tol.exact(r[clear], r_gx[clear].astype(np.float32))
    tol.exact(done[clear], done_gx[clear])
    tol.exact(np.unique(r), np.array([-1.0, 0.0], np.float32))


def test_task_actions_box_and_the_missing_gymnax_message(monkeypatch):
    tol.exact(np.asarray(ACROP.action_values), np.array([-1.0, 0.0, 1.0], np.float32))
    low, high = acrobot.state_box(ACROP)
    want = np.array([np.pi, np.pi, 4 * np.pi, 9 * np.pi], np.float32)
    tol.exact(np.asarray(high), want)
    tol.exact(np.asarray(low), -want)
    monkeypatch.setitem(sys.modules, "gymnax", None)    # `import gymnax` raises ImportError
    with pytest.raises(ValueError, match=r"pip install 'rbmtransfer\[gymnax\]'"):
        acrobot.gymnax_acrobot()


def test_the_pump_policy_reaches_the_goal(key):
    ev = evaluate(key, ACRO, ACROP, v.pump_policy, None, 16, cap=500)
    steps = np.asarray(ev.steps)
    assert np.all(steps < 300)                          # well within gymnax's 500 steps
    assert int(v.pump_policy(None, jnp.array([0.0, 0.0, 1.0, 0.0]))) == 0   # torque -1


def test_basis_shape_values_and_bad_sizes():
    b = acrobot_basis()
    assert b.num_features == 626 and acrobot_basis(3).num_features == 82
    # The first centre: both angles at -pi, both velocities at -0.4 of their limits.
    corner = jnp.array([-np.pi, -np.pi, -0.4 * 4 * np.pi, -0.4 * 9 * np.pi])
    phi = b.features(corner)
    tol.exact(phi[:2], np.array([1.0, 1.0], np.float32))
    # Its neighbour along theta2_dot: one spacing away, exp(-1/2).
    tol.same_math(phi[2], np.float32(np.exp(-0.5)), terms=8)
    # The angles are periodic: a full turn of either gives the same features.
    s = jnp.array([0.3, -1.1, 0.5, -2.0])
    for turn in (jnp.array([2 * np.pi, 0, 0, 0]), jnp.array([0, -2 * np.pi, 0, 0])):
        tol.same_math(b.features(s + turn), b.features(s), terms=16, scale=1.0)
    with pytest.raises(ValueError, match="per_dim must be at least 2"):
        acrobot_basis(1)
    with pytest.raises(ValueError, match="velocity_fraction"):
        acrobot_basis(5, 0.0)


def test_start_transitions_are_random_steps_from_the_starts(key):
    tr = jax.jit(lambda k: v.start_transitions(k, ACRO, ACROP, 512, None))(key)
    first = np.asarray(tr.s_tm1)[:v.NUM_ENVS]           # time-major: each env's first row
    assert np.all(np.abs(first) <= 0.1)                 # gymnax's starts
    assert tr.s_tm1.shape == (512, 4) and not np.asarray(tr.terminated_t).any()


def test_smoke_run_of_both_samplers():
    for learner in (v.ACROBOT, v.ACROBOT_BOX):
        res = validate_goal.run_goal(learner, seeds=2, budgets=(300,), n_starts=2, cap=30,
                                     per_dim=2)
        assert res["budgets"] == [300] and len(res["steps_per_seed"][0]) == 2
        assert all(0 < s <= 30 for s in res["steps_per_seed"][0])
        assert res["development_seeds"] == [101, 102, 103] and res["seed"] == 0
        assert res["samples"] == learner.samples and res["gamma"] == 0.99
        assert 0.0 <= res["fraction_solved"][0] <= 1.0 and res["pump_policy_mean_steps"] <= 30


def test_cli_runs_both_samplers_and_refuses_one_seed(tmp_path, capsys, monkeypatch):
    assert cli.JOBS[("validate", "acrobot")] == "rbmtransfer.jobs.validate_acrobot:acrobot_job"
    assert cli.main(["validate", "acrobot", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "--seeds must be at least 2" in capsys.readouterr().err
    run_goal = validate_goal.run_goal
    monkeypatch.setattr(validate_goal, "run_goal", lambda learner, seeds: run_goal(
        learner, seeds, budgets=(200,), n_starts=2, cap=20, per_dim=2))
    assert cli.main(["validate", "acrobot", "--seeds", "2", "--out", str(tmp_path)]) == 0
    d = json.loads((tmp_path / "validate_acrobot.json").read_text())
    assert d["samples"] == v.ACROBOT.samples and "environment" in d
    assert d["also"]["acrobot_box"]["samples"] == "uniform over the state box"
    assert capsys.readouterr().out.count("hand-written pumping policy") == 2
