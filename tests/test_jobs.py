"""The `run` jobs' package: `rbmtransfer.jobs`, and its old name `rbmtransfer.experiments`."""
import importlib

import pytest

import rbmtransfer.jobs

OLD_MODULES = ("aligned", "checkpoint", "figures", "matrix", "offline", "online", "preset",
               "progress", "report", "robustness", "validate")


@pytest.mark.parametrize("name", OLD_MODULES)
def test_the_old_package_name_gives_the_same_module_objects(name):
    new = importlib.import_module(f"rbmtransfer.jobs.{name}")
    old = importlib.import_module(f"rbmtransfer.experiments.{name}")
    assert old is new
    package = importlib.import_module("rbmtransfer.experiments")
    assert getattr(package, name) is new


def test_the_old_package_name_keeps_the_jobs():
    from rbmtransfer import experiments
    from rbmtransfer.experiments.matrix import matrix_job

    assert matrix_job is rbmtransfer.jobs.matrix_job
    for job in ("ip_cp_job", "mc_cp_job", "matrix_job", "robustness_job"):
        assert getattr(experiments, job) is getattr(rbmtransfer.jobs, job)
