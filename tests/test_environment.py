"""`rbmtransfer.environment_info`, `rbmtransfer info`, and the `environment` of the jobs' JSON."""
import argparse
import json
import math
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest
import tolerance as tol

import rbmtransfer
from rbmtransfer import _runtime, bench, cli, environment
from rbmtransfer.jobs import validate

REQUIRED = ("python", "rbmtransfer", "jax", "jaxlib", "numpy", "optax", "chex", "gymnasium")
STATES = {"flag set", "user", "off", "not needed"}


def test_keys_types_and_json_round_trip():
    info = rbmtransfer.environment_info()
    assert "environment_info" in rbmtransfer.__all__
    v = info["versions"]
    assert set(v) == {*REQUIRED, "gymnax"}
    assert all(isinstance(v[name], str) and v[name] for name in REQUIRED)
    assert v["jax"] == jax.__version__ and v["rbmtransfer"] == rbmtransfer.__version__
    assert v["gymnax"] is None or isinstance(v["gymnax"], str)
    cpu = info["cpu"]
    assert isinstance(cpu["cores"], int) and cpu["cores"] >= 1
    if os.path.exists("/proc/cpuinfo"):
        assert isinstance(cpu["simd_flags"], list)
        assert set(cpu["simd_flags"]) <= set(environment.SIMD_FLAGS)
    assert isinstance(info["platform"], str) and isinstance(info["machine"], str)
    assert info["xla_flags"] == os.environ.get("XLA_FLAGS")
    assert info["user_xla_flags"] == _runtime.USER_XLA_FLAGS
    assert info["xla_workaround"] == _runtime.status()
    assert info["xla_workaround"]["workaround"] in STATES
    assert info["fit_compiler_options"] == _runtime.fit_compiler_options()
    assert info["compiler_options"] == _runtime.compiler_options()
    assert json.loads(json.dumps(info)) == info  # plain JSON types only (no tuples)

    # Once a package program has run, the backend it started is reported without being
    # asked for (JAX has no public way to tell whether a user's computation started it).
    _runtime.jit(lambda v: v + 1.0)(jnp.ones(2))
    backend = rbmtransfer.environment_info()["jax_backend"]
    assert backend["name"] == jax.default_backend()
    assert backend["device_count"] == jax.device_count() and backend["error"] is None


def test_without_proc_cpuinfo(tmp_path, monkeypatch):
    monkeypatch.setattr(environment, "CPUINFO", str(tmp_path / "absent"))
    monkeypatch.setattr(environment.platform, "processor", lambda: "")
    info = environment.environment_info()
    assert info["cpu"]["model"] is None and info["cpu"]["simd_flags"] is None
    json.dumps(info)
    text = environment.format_environment(info)
    assert "cpu         unknown" in text and "simd        unknown" in text

    arm = tmp_path / "cpuinfo"  # Linux on ARM: "Features", no "model name"
    arm.write_text("processor\t: 0\nFeatures\t: fp asimd evtstrm sve\n\nprocessor\t: 1\n")
    monkeypatch.setattr(environment, "CPUINFO", str(arm))
    monkeypatch.setattr(environment.platform, "processor", lambda: "aarch64")
    cpu = environment.environment_info()["cpu"]
    assert cpu["model"] == "aarch64" and cpu["simd_flags"] == ["asimd", "sve"]


def test_a_backend_that_fails_to_start_is_reported(monkeypatch):
    def fail():
        raise AssertionError  # what JAX raises for JAX_PLATFORMS=cuda without the plugin

    monkeypatch.setattr(jax, "devices", fail)
    info = environment.environment_info(start_backend=True)
    assert info["jax_backend"] == {"name": None, "device_count": None, "device_kind": None,
                                   "error": "AssertionError"}
    assert "jax         backend failed to start: AssertionError" in (
        environment.format_environment(info))


def test_readable_info_names_the_workaround(capsys):
    before = _runtime.status()
    cli.main(["info"])
    out = capsys.readouterr().out
    assert _runtime.status() == before  # info leaves the workaround's state as it was
    assert "jax         backend " in out and f"jax {jax.__version__}" in out
    assert f"workaround  {environment._WORKAROUND[before['workaround']]}: " in out
    assert before["reason"] in out
    for state, reason in (("off", "RBMTRANSFER_XLA_WORKAROUND turns it off"),
                          ("user", "XLA_FLAGS already sets it")):
        info = {**environment.environment_info(),
                "xla_workaround": {"workaround": state, "reason": reason}}
        lines = environment.format_environment(info).splitlines()
        assert f"workaround  {environment._WORKAROUND[state]}: {reason}" in lines


def test_fit_compiler_options_compile_here_and_yield_to_a_newer_jaxlib_or_the_user(
        monkeypatch):
    options = _runtime.fit_compiler_options()
    checked = (_runtime._version_tuple(_runtime.jaxlib_version())
               <= _runtime.LAST_JAXLIB_CHECKED_FOR_OPTION)
    assert options == ({_runtime.FUSION_EMITTERS: False} if checked else {})
    # XLA refuses a compile option it does not know: this jaxlib compiles with them.
    f = jax.jit(lambda x: jnp.sin(x) * 2.0, compiler_options=options)
    # XLA's float32 sine against Python's: a sine and a product (elementwise, MIN_TERMS).
    tol.same_math(f(jnp.float32(0.5)), 2.0 * math.sin(0.5), terms=tol.MIN_TERMS)
    monkeypatch.setattr(_runtime, "jaxlib_version", lambda: "0.11.0")
    assert _runtime.fit_compiler_options() == {}
    monkeypatch.setattr(_runtime, "jaxlib_version", lambda: "0.8.0")
    assert _runtime.fit_compiler_options() == {_runtime.FUSION_EMITTERS: False}
    monkeypatch.setattr(_runtime, "USER_XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    assert _runtime.fit_compiler_options() == {}


def test_info_json_in_a_fresh_process():
    env = {k: v for k, v in os.environ.items()
           if k not in ("XLA_FLAGS", _runtime.OPT_OUT_VARIABLE)}
    root = str(pathlib.Path(rbmtransfer.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run([sys.executable, "-m", "rbmtransfer", "info", "--json"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    info = json.loads(lines[0])
    jaxlib = _runtime._version_tuple(info["versions"]["jaxlib"])
    flagged = jaxlib >= _runtime.FIRST_JAXLIB_WITH_FLAG
    assert info["xla_workaround"]["workaround"] == ("flag set" if flagged else "not needed")
    assert info["user_xla_flags"] is None
    assert (info["xla_flags"] == f"{_runtime.YNN_FLAG}=") == flagged
    assert info["jax_backend"]["name"] == "cpu" and info["jax_backend"]["device_count"] >= 1


def test_bench_and_validate_results_record_the_environment(tmp_path):
    args = argparse.Namespace(out=str(tmp_path), json=True, quiet=True)
    got = bench.write_json(args, "x", {"seconds": 1.0})
    on_disk = json.loads((tmp_path / "bench_x.json").read_text())
    assert got["environment"] == on_disk["environment"]
    assert on_disk["environment"]["versions"]["jax"] == jax.__version__
    res = {"passed": True}
    validate._write(res, str(tmp_path), "validate_x")
    on_disk = json.loads((tmp_path / "validate_x.json").read_text())
    assert res["environment"]["xla_workaround"] == on_disk["environment"]["xla_workaround"]
    assert on_disk["environment"]["xla_workaround"] == _runtime.status()


def test_info_is_a_one_word_command():
    assert cli._resolve("info", None) is environment.info_job
    assert cli.build_parser().parse_args(["info", "--json"]).json
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["info", "lspi"])


def test_validate_jobs_check_seeds_then_run_one_stage_into_the_output_folder(tmp_path):
    args = lambda seeds: argparse.Namespace(out=str(tmp_path / "v"), json=True, quiet=True,
                                            seeds=seeds)
    calls = []
    res, out = validate._run_stage(args(3), "x", 8, lambda seeds: calls.append(seeds) or {},
                                   "{} seeds")
    assert calls == [3] and res == {} and out == str(tmp_path / "v")
    validate._run_stage(args(None), "x", 8, lambda seeds: calls.append(seeds) or {}, "{}")
    assert calls == [3, 8]                                       # the job's default count
    for job in (validate.lspi_job, validate.sarsa_job):          # before any computation
        with pytest.raises(ValueError, match="--seeds must be at least 2"):
            job(args(1))
