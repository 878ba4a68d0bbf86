"""JAX's persistent compilation cache for the command (`_runtime.enable_compilation_cache`)."""
import json
import os
import subprocess
import sys
import textwrap

import pytest

from rbmtransfer import _runtime, cli

# Enables the cache, compiles one program (slow enough to pass the cache's threshold), and
# reports the folder and whether JAX took the program from the cache.
_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp
    from rbmtransfer import _runtime
    hits = []
    jax.monitoring.register_event_listener(
        lambda event, **kw: hits.append(1) if event == "/jax/compilation_cache/cache_hits"
        else None)
    folder = _runtime.enable_compilation_cache()
    def f(x):
        for i in range(60):
            x = jnp.sin(x) @ x + i
        return x
    jax.block_until_ready(jax.jit(f)(jnp.ones((8, 8))))
    print(json.dumps({"folder": folder, "hits": len(hits)}))
""")


def _run(tmp_path, **env):
    base = {k: v for k, v in os.environ.items()
            if k not in ("JAX_COMPILATION_CACHE_DIR", _runtime.CACHE_VARIABLE)}
    proc = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True,
                          env={**base, "XDG_CACHE_HOME": str(tmp_path), **env}, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_the_program_from_the_users_cache_folder(tmp_path):
    first = _run(tmp_path)
    assert first["folder"] == os.path.join(str(tmp_path), "rbmtransfer", "jax")
    assert first["hits"] == 0 and os.listdir(first["folder"])
    second = _run(tmp_path)
    assert second["hits"] >= 1


def test_the_variable_turns_it_off_or_names_the_folder(tmp_path):
    assert _run(tmp_path, **{_runtime.CACHE_VARIABLE: "off"}) == {"folder": None, "hits": 0}
    mine = str(tmp_path / "mine")
    assert _run(tmp_path, **{_runtime.CACHE_VARIABLE: mine})["folder"] == mine


def test_a_folder_the_user_gave_jax_is_kept(tmp_path):
    theirs = str(tmp_path / "theirs")
    assert _run(tmp_path, JAX_COMPILATION_CACHE_DIR=theirs)["folder"] == theirs


@pytest.mark.parametrize("extra, enabled", [([], True), (["--no-compile-cache"], False)])
def test_every_job_enables_the_cache_unless_told_not_to(monkeypatch, extra, enabled):
    calls = []
    monkeypatch.setattr(_runtime, "enable_compilation_cache", lambda: calls.append(1))
    monkeypatch.setattr(cli, "_resolve", lambda group, name: lambda args: {})
    assert cli.main(["bench", "lspi", *extra]) == 0
    assert bool(calls) == enabled


def test_trimming_removes_the_oldest_files_first(tmp_path):
    for i, name in enumerate(("old", "mid", "new")):
        path = tmp_path / name
        path.write_bytes(b"x" * 100)
        os.utime(path, (1000 + i, 1000 + i))
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "kept").write_bytes(b"y" * 500)
    assert _runtime.trim_cache(str(tmp_path), 250) == 200
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mid", "new", "sub"]
    assert _runtime.trim_cache(str(tmp_path), 1000) == 200
    assert _runtime.trim_cache(str(tmp_path), 0) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]


def test_trimming_a_folder_not_made_yet_is_a_no_op(tmp_path):
    # A first test session on a new machine trims its cache before anything was cached.
    assert _runtime.trim_cache(str(tmp_path / "never-made"), 0) == 0
    assert not (tmp_path / "never-made").exists()
