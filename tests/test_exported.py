"""The disk cache of the jobs' traced programs (`rbmtransfer._exported`)."""
import json
import os
import subprocess
import sys
import textwrap
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tolerance import same_math, same_program

from rbmtransfer import _exported, _prng, cli, sweep


class Out(NamedTuple):
    noise: jax.Array
    total: jax.Array


TRACES: list[int] = []


def per_seed(key, x):
    TRACES.append(1)  # once per trace: a loaded program never calls it
    return Out(jax.random.normal(key, (3,)) * x[0], jnp.sum(x))


XS = np.arange(6, dtype=np.float32).reshape(3, 2)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A private folder, and a process memo that a test can empty (a new process)."""
    monkeypatch.setattr(_exported, "_folder", [str(tmp_path)])
    monkeypatch.setattr(_exported, "_loaded", {})
    return tmp_path


def _new_process(monkeypatch):
    monkeypatch.setattr(_exported, "_loaded", {})


def test_a_saved_program_is_loaded_without_tracing_and_gives_the_same_numbers(
        cache, monkeypatch):
    first = sweep.run(per_seed, 3, XS, program_key="t")
    assert len(list(cache.glob("*.jaxexport"))) == 1
    _new_process(monkeypatch)
    # Loaded from the file: neither exported nor traced again (JAX's own trace cache would
    # hide a trace within this process; the subprocess test below counts them).
    monkeypatch.setattr(jax.export, "export", lambda *a, **k: pytest.fail("exported again"))
    again = sweep.run(per_seed, 3, XS, program_key="t")
    assert isinstance(again, Out)
    same_program(again, first)  # the same saved program both times
    # The plain jit of the same function: another program around the same math.
    plain = sweep.run(per_seed, 3, XS)
    same_math(again, plain, terms=2)


def test_a_program_compiled_ahead_is_saved_and_loaded_as_a_called_one(cache, monkeypatch):
    from rbmtransfer import _runtime

    jitted = _runtime.jit(jax.vmap(lambda k, x: per_seed(jax.random.wrap_key_data(k), x)))
    keys = jax.random.key_data(jax.random.split(jax.random.key(0), 3))
    first = _exported.compiled(jitted, "ahead", keys, XS)(keys, XS)
    assert len(list(cache.glob("*.jaxexport"))) == 1
    _new_process(monkeypatch)
    monkeypatch.setattr(jax.export, "export", lambda *a, **k: pytest.fail("exported again"))
    same_program(_exported.compiled(jitted, "ahead", keys, XS)(keys, XS), first)
    # Without a name: the plain ahead-of-time compile of the same math.
    same_math(_exported.compiled(jitted, None, keys, XS)(keys, XS), first, terms=2)


def test_the_key_changes_with_the_name_shapes_threefry_lowering_and_package_source(monkeypatch):
    args = (np.zeros(3, np.uint32), XS)
    key = _exported.program_key("t", args)
    assert key == _exported.program_key("t", args)
    assert key != _exported.program_key("u", args)
    assert key != _exported.program_key("t", (args[0], XS[:, :1]))
    assert key != _exported.program_key("t", (args[0], XS.astype(np.int32)))
    monkeypatch.setattr(_prng, "_lowering", ["jax default"])  # reading it installs nothing
    rolled = _exported.program_key("t", args)
    assert _prng._lowering == ["jax default"]
    monkeypatch.setattr(_prng, "_lowering", ["unrolled"])
    assert _exported.program_key("t", args) != rolled
    monkeypatch.setattr(_exported, "package_fingerprint", lambda: "an edited package")
    assert key != _exported.program_key("t", args)


def test_a_damaged_file_is_exported_again(cache, monkeypatch):
    first = sweep.run(per_seed, 3, XS, program_key="damaged")
    (path,) = cache.glob("*.jaxexport")
    path.write_bytes(b"not a program")
    _new_process(monkeypatch)
    again = sweep.run(per_seed, 3, XS, program_key="damaged")
    same_program(again, first)
    assert _exported._load(str(path)) is not None  # written again, whole


class Box:
    """A pytree node jax.export cannot serialise (not a NamedTuple)."""

    def __init__(self, value):
        self.value = value


jax.tree_util.register_pytree_node(Box, lambda b: ((b.value,), None), lambda _, c: Box(*c))


def test_a_program_that_cannot_be_saved_runs_traced_once_and_leaves_no_file(cache):
    traced = len(TRACES)

    def boxed(key, x):
        return Box(per_seed(key, x).total)

    out = sweep.run(boxed, 3, XS, program_key="boxed")
    assert len(TRACES) == traced + 1  # the export's trace serves the call
    assert not list(cache.glob("*"))
    same_math(out.value, XS.sum(axis=1), terms=2)


def test_with_the_cache_off_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.setattr(_exported, "_folder", [])
    sweep.run(per_seed, 3, XS, program_key="off")
    monkeypatch.setenv(_exported.EXPORT_VARIABLE, "off")
    assert _exported.enable_export_cache() is None and _exported.export_folder() is None
    monkeypatch.setenv(_exported.EXPORT_VARIABLE, str(tmp_path / "mine"))
    assert _exported.enable_export_cache() == str(tmp_path / "mine")
    assert not list((tmp_path / "mine").iterdir())


# A fresh process that saves or loads a sweep of a function of its own, and reports how
# often it traced it and a leaf of the result.
_SCRIPT = textwrap.dedent("""
    import json, sys
    from typing import NamedTuple
    import jax, jax.numpy as jnp
    from rbmtransfer import _exported, sweep
    class Pair(NamedTuple):
        a: jax.Array
        b: jax.Array
    traces = []
    def fn(key):
        traces.append(1)
        return Pair(jax.random.uniform(key, (2,)), jnp.ones(()))
    _exported.enable_export_cache(sys.argv[1])
    out = sweep.run(fn, 4, program_key="script")
    print(json.dumps({"traces": len(traces), "a": out.a.tolist(), "pair": type(out).__name__}))
""")


def _run_script(folder):
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, str(folder)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_the_program_without_tracing(tmp_path):
    first = _run_script(tmp_path)
    second = _run_script(tmp_path)
    assert first["traces"] == 1 and second["traces"] == 0
    assert second["pair"] == "Pair" and second["a"] == first["a"]
    assert os.listdir(tmp_path)


@pytest.mark.parametrize("extra, enabled", [([], True), (["--no-compile-cache"], False)])
def test_every_job_enables_the_export_cache_unless_told_not_to(monkeypatch, extra, enabled):
    calls = []
    monkeypatch.setattr(_exported, "enable_export_cache", lambda: calls.append(1))
    monkeypatch.setattr(cli._runtime, "enable_compilation_cache", lambda: None)
    monkeypatch.setattr(cli, "_resolve", lambda group, name: lambda args: {})
    assert cli.main(["bench", "lspi", *extra]) == 0
    assert bool(calls) == enabled


def test_a_folder_that_cannot_be_written_leaves_the_run_going(cache, monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("read-only file system")

    monkeypatch.setattr(_exported.os, "replace", refuse)
    out = sweep.run(per_seed, 3, XS, program_key="read-only")
    assert not list(cache.glob("*"))
    same_math(out.total, XS.sum(axis=1), terms=2)


@pytest.mark.parametrize("bad", ["", 3, b"key"])
def test_a_bad_program_key_is_refused_before_any_trace(bad):
    traced = len(TRACES)
    with pytest.raises(ValueError, match="program_key must be a non-empty string"):
        sweep.run(per_seed, 3, XS, program_key=bad)
    assert len(TRACES) == traced
