"""experiments/mc3d_online.py at tiny sizes: one seed, one online round; the two curves share
the seed's key, the guard's curve is one of them, and the metrics are those of the curves."""
import importlib.util
import pathlib

import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import guard
from rbmtransfer.rl.online import OnlineLSPIConfig

ROOT = pathlib.Path(__file__).resolve().parents[2]
TINY = OnlineLSPIConfig(num_rounds=1, samples_per_round=16, num_envs=8, n_eval_starts=2,
                        eval_cap=30, explore_uniform_until_data=True)


@pytest.fixture(scope="module")
def mo():
    # mc3d_online imports its sibling mc3d_transfer by name, as it does when run as a script.
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(ROOT / "experiments"))
        spec = importlib.util.spec_from_file_location("_mc3d_online",
                                                      ROOT / "experiments" / "mc3d_online.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module


def test_one_seed_online_curves_guard_and_metrics(mo):
    mt = mo.mt
    setup = mt.Setup(n_starts=2, cap=30, per_dim=2, map_rows=64, beam_width=4,
                     n_source_random=300, n_target_random=400,
                     guard_config=guard.GuardConfig(horizon=10, n_starts=2, lspi_iterations=2))
    run = mo.make_online(setup, TINY)
    r = mo.seed_result(setup, run, 7, init_rows=64)
    assert r["seed"] == 7 and r["map_set_choice"] in mt.OPTION_NAMES
    for arm in ("transferred", "none"):
        c = r["curves"][arm]
        assert c["samples_used"] == [0, 16]
        assert len(c["mean_steps"]) == 2 and all(0 < v <= 30 for v in c["mean_steps"])
    # From nothing, round 0 solves on no row: the same curve start for any masked batch.
    assert r["curves"]["guard"] == r["curves"][r["guard"]["starts_from"]]
    assert r["guard"]["choice"] in guard.CANDIDATES
    m = r["metrics"]["transferred"]
    y = lambda a: 30 - np.asarray(r["curves"][a]["mean_steps"])
    # Two float32 subtractions from the cap, one of their results (the policy's tolerance).
    tol.same_math(m["jumpstart"], y("transferred")[0] - y("none")[0], terms=3, scale=30.0)
    assert r["metrics"]["none"]["jumpstart"] == 0.0
    # A threshold above the cap's performance is never reached: null, not infinity.
    assert m["threshold_transfer"] is None and m["threshold_base"] is None
    s = mo.summary([r, {**r, "seed": 8}], TINY)
    assert s["never_counted_as"] == 32
    assert s["none"]["area_gain"]["mean"] == 0.0
    assert s["transferred"]["fraction_reaching_threshold"] == 0.0
