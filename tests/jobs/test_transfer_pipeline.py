"""Smoke runs of the IP->CP and MC->CP pipelines at tiny sizes (`--small`), through the CLI jobs."""
import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import tasks
from rbmtransfer.jobs import figures, offline, progress
from rbmtransfer.jobs import preset as fig_preset
from rbmtransfer.rl.lspi import lspi
from rbmtransfer.rl.policy import greedy_action


def _args(tmp_path, **kw):
    base = dict(json=True, quiet=True, out=str(tmp_path), seeds=2, save=None, load=None,
                source="ip", small=True)
    base.update(kw)
    return argparse.Namespace(**base)


def _check_layout(res, preset):
    assert res["samples"] == list(preset.sizes)
    assert res["methods"] == list(fig_preset.METHODS)
    for key in ("lspi_iterations", "control_steps"):
        assert set(res[key]) == set(fig_preset.METHODS)
        for m in preset.methods:
            block = res[key][m]
            assert len(block["mean"]) == len(block["ci95"]) == len(preset.sizes)
            assert all(v is not None for v in block["mean"])
    for m in preset.methods:
        its = res["lspi_iterations"][m]["mean"]
        assert all(1 <= v <= preset.lspi_max_iterations for v in its)
        steps = res["control_steps"][m]["mean"]
        assert all(1 <= v <= preset.cap for v in steps)
    # Random target samples are real transitions: their fidelity error is zero.
    assert res["transition_fidelity"]["random"]["normalised_error"]["mean"] < 1e-5
    for key in ("jumpstart", "transfer_ratio", "asymptotic_gain",
                "samples_to_threshold_transfer", "samples_to_threshold_nothing"):
        assert key in res["transfer_metrics"]
    assert len(res["online"]["from_transfer"]["mean"]) == preset.online_rounds + 1
    assert res["wall_s"]["total"] > 0
    # The learned-correspondence rows: per-seed values, paired differences, choices.
    per = res["per_seed_values"]
    assert per["seeds"] == list(range(res["n_seeds"]))
    assert set(per["control_steps"]) == set(preset.methods)
    diff = res["paired_differences"]["search - random"]["mean"]
    a = np.array(per["control_steps"]["search"], float)
    b = np.array(per["control_steps"]["random"], float)
    # The job's float32 difference and float64 mean against NumPy's float64 ones: a
    # difference (which cancels: the steps' scale) and a mean over the seeds.
    tol.same_math(np.asarray(diff, float), (a - b).mean(0), terms=res["n_seeds"] + 1,
                  scale=float(np.abs([a, b]).max()))
    for learner in ("search", "search_dynamics_only", "master", "search_no_dynamics"):
        choice = res["align"][learner]
        assert len(choice["slots"]) == res["n_seeds"]
        assert all(r is None or r >= 0 for r in choice["ratio"])
    json.dumps(res)  # JSON-able


# The programs a `run ip-cp --small` builds in a fresh process: 43 for one seed on jax 0.10.2
# (the test runs two). A ceiling, so that a change that multiplies the programs
# (and the first run's compile time, issue 47) fails; programs this worker already built
# earlier only lower the count.
PROGRAM_CEILING = 50


# On the xdist worker of the resume test's IP->CP runs: the same 2-seed compiled sweeps.
@pytest.mark.xdist_group("ip_cp_small")
def test_ip_cp_small_job_layout_files_and_loaded_mappings_give_the_same_numbers(
        tmp_path, monkeypatch, capsys, compiles):
    preset = fig_preset.preset("ip_cp", small=True)
    maps = tmp_path / "maps.npz"
    counter = compiles()
    res = figures.ip_cp_job(_args(tmp_path, save=str(maps)))
    assert counter.count <= PROGRAM_CEILING, counter.count
    _check_layout(res, preset)
    assert (tmp_path / "ip_cp.json").exists() and (tmp_path / "ip_cp.png").exists()
    assert (tmp_path / "ip_cp_online.png").exists()
    saved = json.loads((tmp_path / "ip_cp.json").read_text())
    assert saved["control_steps"] == res["control_steps"] and res["saved"] == str(maps)
    # The saved mappings, loaded: the same numbers (the sets and results stages are the
    # compiled ones of the first run); the bar names each stage.
    monkeypatch.setattr(progress, "EVERY_S", 0.01)
    again = figures.ip_cp_job(_args(tmp_path / "again", quiet=False, json=False,
                                    load=str(maps)))
    shown = capsys.readouterr().err
    for stage in ("chunk 1/1: offline sweep (compiles first), drawing the random triplets",
                  "SARSA and the sample sets", "LSPI solves", "chunk 1/1: online curves"):
        assert stage in shown
    assert again["loaded"] == str(maps)
    for key in ("lspi_iterations", "control_steps", "transition_fidelity", "mappings"):
        assert again[key] == res[key]
    assert again["online"]["from_transfer"] == res["online"]["from_transfer"]
    with pytest.raises(ValueError, match="^--load .*does not match"):  # 2 seeds saved, not 3
        figures.ip_cp_job(_args(tmp_path / "other", seeds=3, load=str(maps)))


def test_mc_cp_small_job_marks_hand_coded_not_applicable(tmp_path):
    preset = fig_preset.preset("mc_cp", small=True)
    res = figures.mc_cp_job(_args(tmp_path, seeds=1))
    _check_layout(res, preset)
    assert res["lspi_iterations"]["hand_coded"] is None
    assert "hand_coded" in res["not_applicable"]


@pytest.mark.xdist_group("ip_cp_small")
def test_the_jobs_sample_sets_are_target_samples():
    """Every method's set, as the job's stages make it (the 2-seed sweeps of the small
    job), has Cart-Pole shapes, actions and rewards; the rows LSPI may use are marked."""
    p = fig_preset.preset("ip_cp", small=True)
    setup = fig_preset.cached_setup(p)
    seeds = np.arange(2)
    maps, src, tgt = figures.run_stage(setup, "fit", seeds, chunk=2)
    stage = figures.run_stage(setup, "sets", seeds, maps, src, tgt, chunk=2)
    sets, n_m, n = stage.sets, len(p.methods), p.n_transfer
    assert sets.s_tm1.shape == (2, n_m, n, 4) and sets.s_t.shape == (2, n_m, n, 4)
    assert stage.valid.shape == (2, n_m, n) and stage.valid.dtype == bool
    a = np.asarray(sets.a_tm1)
    assert a.dtype == np.int32 and a.min() >= 0 and a.max() <= 2
    cp, cpp = tasks.make("cartpole")
    flat = jax.tree.map(lambda x: jnp.reshape(x, (2 * n_m,) + x.shape[2:]), sets)
    r = jax.vmap(jax.vmap(cp.reward, in_axes=(0, 0, 0, None)), in_axes=(0, 0, 0, None))(
        flat.s_tm1, flat.a_tm1, flat.s_t, cpp)
    # The job's sweep against an eager vmap of the reward: a cos each (MIN_TERMS).
    tol.same_math(flat.r_t, r, terms=tol.MIN_TERMS)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="experiment"):
        fig_preset.preset("ip_mc")
    with pytest.raises(ValueError, match="seeds"):
        figures.ip_cp_job(_args(tmp_path, seeds=0))


def _solve_terms(setup, tr, mask):
    """float32 roundings of one LSTDQ solve on `tr`'s rows `mask` (`solver="cholesky"`):
    sums over the rows, and the normal equations' error of about eps * cond(C)
    (`rbmtransfer.rl.lspi`), C = Phi_a^T Phi_a / N + ridge I per action a, computed here."""
    phi = np.asarray(jax.vmap(setup.basis.features)(tr.s_tm1), np.float64)
    mask, a = np.asarray(mask), np.asarray(tr.a_tm1)
    eye = np.eye(phi.shape[1])
    conds = [np.linalg.cond(phi[mask & (a == b)].T @ phi[mask & (a == b)] / mask.sum()
                            + setup.lspi_config.ridge * eye) for b in range(setup.num_actions)]
    return phi.shape[0] + int(max(conds))


def _greedy_scores(setup, tr, mask, w):
    """(the library's greedy actions, NumPy's, best and runner-up Q of the row closest to a
    tie) at the next states LSTDQ bootstraps from (kept, not terminated). A Q is a dot of
    k features: its rounding scales with sum |w_i phi_i|, so both scores are shifted by
    that magnitude (the argmax is unchanged)."""
    keep = np.asarray(mask) & ~np.asarray(tr.terminated_t)
    s_t = tr.s_t[np.flatnonzero(keep)]
    got = jax.vmap(lambda s: greedy_action(w, setup.basis, setup.num_actions, s))(s_t)
    phi = np.asarray(jax.vmap(setup.basis.features)(s_t), np.float64)
    blocks = np.asarray(w, np.float64).reshape(setup.num_actions, -1)
    q, mag = phi @ blocks.T, np.abs(phi) @ np.abs(blocks).T
    top = np.sort(q, axis=1)
    shift = mag.max(1)
    row = int(np.argmin((top[:, -1] - top[:, -2]) / (top[:, -1] + shift)))
    return got, q.argmax(1), top[row, -1] + shift[row], top[row, -2] + shift[row]


def test_solve_sets_vmapped_over_seeds_equals_seed_by_seed_and_each_count_its_own_slice(key):
    setup = fig_preset.cached_setup(fig_preset.preset("ip_cp", small=True))
    p = setup.preset
    tt, tp = setup.pair.target, setup.pair.target_params

    def seed_sets(k):
        k1, k2 = jax.random.split(k)
        return jax.tree.map(lambda *x: jnp.stack(x),
                            tasks.random_transitions(k1, tt, tp, p.n_transfer),
                            tasks.random_transitions(k2, tt, tp, p.n_transfer))
    keys = jax.random.split(key, 3)
    sets = jax.vmap(seed_sets)(keys)
    valid = jax.random.bernoulli(jax.random.fold_in(key, 1), 0.8, (3, 2, p.n_transfer))
    solve = jax.jit(lambda k, s, v: offline.solve_sets(k, setup, s, v))
    res, steps = jax.jit(jax.vmap(lambda k, s, v: offline.solve_sets(k, setup, s, v)))(
        keys, sets, valid)
    assert steps.shape == res.iterations.shape == (3, 2, len(p.sizes))
    # The vmapped sweep against seed-by-seed calls: two programs, and LSPI's greedy choices
    # and the rollouts' steps turn their rounding into discrete outcomes (iteration counts,
    # control steps), so what is compared is the first solve of every set and count, from
    # the all-zero policy (no choice before it): its weight change.
    for i in range(3):
        res_i, _ = solve(keys[i], jax.tree.map(lambda x: x[i], sets), valid[i])
        terms = max(_solve_terms(setup, jax.tree.map(lambda x: x[i, m, :n], sets),
                                 valid[i, m, :n]) for m in range(2) for n in p.sizes)
        tol.same_math(res.weight_deltas[i][..., 0], res_i.weight_deltas[..., 0], terms=terms)
    # Each count is LSPI on the first n rows alone (the valid ones among them): its weights
    # are LSPI's fixed point there. One LSTDQ solve here (eager, another program) of their
    # greedy policy gives them back, to one solve's rounding, once the greedy choices it
    # evaluates have margins over the rounding of their Q.
    one_step = setup.lspi_config._replace(max_iterations=1)
    for c, n in enumerate(p.sizes):
        tr = jax.tree.map(lambda x: x[0, 1, :n], sets)
        w = res.weights[0, 1, c]
        assert bool(res.converged[0, 1, c])  # a fixed point: its last solve changed nothing
        got, want, best, runner_up = _greedy_scores(setup, tr, valid[0, 1, :n], w)
        tol.same_choice(got, want, best=best, runner_up=runner_up,
                        terms=setup.basis.num_features)
        direct = lspi(tr, setup.basis, setup.num_actions, one_step, mask=valid[0, 1, :n],
                      init_weights=w)
        tol.same_math(direct.weights, w, terms=_solve_terms(setup, tr, valid[0, 1, :n]))
