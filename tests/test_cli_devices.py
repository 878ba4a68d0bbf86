"""The program's host-device setup (`rbmtransfer.cli.use_all_cpu_cores`, `entry`)."""
import json
import os
import subprocess
import sys
import textwrap

import pytest

from rbmtransfer import cli

_SCRIPT = textwrap.dedent("""
    import functools, json, os, sys
    from rbmtransfer import cli
    set_flag = cli.use_all_cpu_cores()
    import jax, numpy as np
    from rbmtransfer import rbm, sweep
    sys.path.insert(0, sys.argv[1])
    import tolerance as tol
    k1, k2, k3 = jax.random.split(jax.random.key(0), 3)
    src, tgt = jax.random.normal(k1, (40, 5)), jax.random.normal(k2, (30, 9))
    config = rbm.TrainConfig(batch_size=10, max_epochs=3)
    fn = functools.partial(rbm.train_core, model=rbm.ftrrbm,
                           params=rbm.ftrrbm.init(k3, 5, 9, 8, 4), source=src, target=tgt,
                           config=config)
    n = 2 * jax.local_device_count()  # two seeds per device, no padding
    many = sweep.run(fn, n)
    one = sweep.run(fn, n, devices=jax.local_devices()[:1])
    pairs = [(np.asarray(a, np.float64), np.asarray(b, np.float64))
             for a, b in zip(jax.tree.leaves(many), jax.tree.leaves(one))]
    diff = max(float(np.nanmax(np.abs(a - b), initial=0.0)) for a, b in pairs)
    # Two programs (batches of 2 seeds per device against n on one). Each epoch's error sums
    # 4 batches x 10 pairs x 14 squared errors of chains through parameters updated 12 times
    # (3 epochs x 4 batches) from averages over 10 chains.
    terms = 4 * 10 * 14 + 12 * 10
    (p_many, h_many), (p_one, h_one) = many, one
    # The free-energy gap is a difference of means of free energies: their magnitude.
    f = jax.vmap(jax.vmap(rbm.ftrrbm.free_energy, (None, 0, 0)), (0, None, None))(
        p_one, src[:10], tgt[:10])
    discrete = ("epochs_run", "best_epoch", "finite", "plateaued")
    rec = np.asarray(h_one.recon_error, np.float64)
    # The epochs' verdicts: each error against the best before it, less the relative margin.
    before = np.minimum.accumulate(rec, axis=1)[:, :-1] * (1 - config.min_rel_improvement)
    closest = np.unravel_index(np.argmin(np.abs(rec[:, 1:] - before)), before.shape)
    try:
        tol.same_math(p_many, p_one, terms=terms)
        tol.same_math(h_many.recon_error, h_one.recon_error, terms=terms)
        tol.same_math(h_many.free_energy_gap, h_one.free_energy_gap, terms=terms,
                      scale=float(np.abs(np.asarray(f)).max()))
        tol.same_choice([getattr(h_many, k) for k in discrete],
                        [getattr(h_one, k) for k in discrete], best=before[closest],
                        runner_up=rec[:, 1:][closest], terms=terms)
        close, error = True, None
    except AssertionError as err:
        close, error = False, str(err)
    print(json.dumps({"set_flag": set_flag, "devices": jax.local_device_count(),
                      "devices_used": len(jax.tree.leaves(many)[0].sharding.device_set),
                      "close": close, "error": error, "max_abs_diff": diff,
                      "cores": len(os.sched_getaffinity(0))}))
""")


def test_all_cores_become_devices_and_rbm_sweep_results_agree_to_round_off():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, os.path.dirname(__file__)], env=env,
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["devices"] == got["cores"]
    assert got["set_flag"] == (got["cores"] >= 2)
    assert got["devices_used"] == got["devices"]
    # The 2-device program runs half the seeds per device, so it is compiled for another
    # batch size, and XLA:CPU may order a reduction differently for it. The results are
    # bit-identical on the CPUs checked (with YNN fusions off; with them on, an AVX2 AMD
    # EPYC differed by 7.45e-9 in one leaf), but only the same program with the same key is
    # exact by construction (tests/test_sweep.py), so this asserts float32 round-off
    # (tests/tolerance.py, in the child).
    assert got["close"], got


def test_use_all_cpu_cores_leaves_a_started_backend_and_user_flags_alone(monkeypatch):
    import jax

    jax.devices()  # the backend is up in this process
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    assert cli.use_all_cpu_cores() is False
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false"


@pytest.mark.parametrize("argv, all_cores", [(["bench", "rbm", "--json"], True),
                                             (["run", "ip-cp", "--quiet"], False),
                                             (["bench", "lspi"], False)])
def test_entry_uses_all_cores_only_for_the_listed_jobs(monkeypatch, argv, all_cores):
    calls, seen = [], []
    monkeypatch.setattr(cli, "use_all_cpu_cores", lambda: calls.append(1) or True)
    monkeypatch.setattr(cli, "main", lambda a: seen.append(a) or 0)
    monkeypatch.setattr(sys, "argv", ["rbmtransfer", *argv])
    with pytest.raises(SystemExit) as exit_info:
        cli.entry()
    assert exit_info.value.code == 0
    assert seen == [argv]
    assert bool(calls) == all_cores
