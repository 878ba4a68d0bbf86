"""The XLA:CPU crash workaround (`rbmtransfer._runtime`): in effect on every CPU, and the
search's vmapped fit, which segfaults without it on AVX2-only AMD CPUs, runs."""
import json
import os
import platform
import subprocess
import sys
import textwrap

import pytest

from rbmtransfer import _runtime

# A multiply-reduce: XLA:CPU puts such ops into YNN fusions when they are on.
_PROBE = textwrap.dedent("""
    import json, os
    import rbmtransfer
    import jax, jax.numpy as jnp
    f = jax.jit(lambda a, b: jnp.sum(a * b, axis=4))
    x = jnp.ones((14, 2, 16, 3, 30, 1, 1))
    hlo = f.lower(x, x).compile().as_text().lower()
    print(json.dumps({"flags": os.environ.get("XLA_FLAGS"), "ynn": hlo.count("ynn"),
                      **rbmtransfer._runtime.status()}))
""")

# The search's fit under vmap over two seeds: it compiles rank-7 and rank-8 multiply-reduce
# ops, the pattern that crashes jaxlib 0.10.2 with YNN fusions on. It uses the test
# session's compilation cache: XLA's flags are part of every entry's key, so a program
# compiled with the workaround's flag is never loaded in place of one without it, and
# without the flag this compiles afresh (and crashes on an affected CPU).
_VMAPPED_SEARCH_FIT = textwrap.dedent("""
    import jax, jax.numpy as jnp
    import rbmtransfer as rt
    rt._runtime.enable_compilation_cache()
    from rbmtransfer import align, transfer
    ip, ipp = rt.tasks.make("pendulum"); cp, cpp = rt.tasks.make("cartpole")
    k1, k2 = jax.random.split(jax.random.key(7))
    src = transfer.random_triplets(k1, ip, ipp, 300)
    tgt = transfer.random_triplets(k2, cp, cpp, 300)
    m = align.search_mapping(ip, ipp, cp, cpp,
                           align.SearchSettings(n_score_rows=50, n_top=2, sweeps=1))
    keys = jax.random.split(jax.random.key(5), 2)
    out = jax.vmap(m.fit)(keys, jnp.stack([src, src[::-1]]), jnp.stack([tgt, tgt[::-1]]))
    jax.block_until_ready(out)
    print("ok")
""")


def _user_env(**changes):
    """The environment as the user gave it to this process (before the package's flag)."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", _runtime.OPT_OUT_VARIABLE)}
    if _runtime.USER_XLA_FLAGS is not None:
        env["XLA_FLAGS"] = _runtime.USER_XLA_FLAGS
    env["JAX_PLATFORMS"] = "cpu"
    for k, v in changes.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def _run(script, env, timeout=120):
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=timeout)
    return proc


def _probe(**changes):
    proc = _run(_PROBE, _user_env(**changes))
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _knows_flag() -> bool:
    return _runtime._version_tuple(_runtime.jaxlib_version()) >= _runtime.FIRST_JAXLIB_WITH_FLAG


def test_vmapped_search_fit_does_not_segfault_on_any_cpu():
    # Without the workaround this process dies with SIGSEGV (returncode -11) on an AVX2-only
    # AMD EPYC with jaxlib 0.10.2; an AVX-512 Intel Xeon runs it either way.
    proc = _run(_VMAPPED_SEARCH_FIT, _user_env(XLA_FLAGS=None), timeout=300)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-2000:]}"
    assert proc.stdout.strip().endswith("ok")


def test_a_fresh_import_turns_ynn_fusions_off_in_the_compiled_code():
    got = _probe(XLA_FLAGS=None)
    if not _knows_flag():
        assert got["workaround"] == "not needed" and got["flags"] is None
        return
    assert got["workaround"] == "flag set"
    assert got["flags"] == f"{_runtime.YNN_FLAG}="
    assert got["ynn"] == 0  # what XLA compiled: no YNN fusion left


def test_user_flags_are_kept_and_the_flag_is_added_after_them():
    if not _knows_flag():
        pytest.skip("this jaxlib has no YNN fusions")
    got = _probe(XLA_FLAGS="--xla_cpu_enable_fast_math=false")
    assert got["flags"] == f"--xla_cpu_enable_fast_math=false {_runtime.YNN_FLAG}="
    assert got["ynn"] == 0


def test_a_users_own_setting_of_the_flag_is_left_as_it_was():
    if not _knows_flag():  # this jaxlib's XLA aborts on the flag, whoever sets it
        pytest.skip(f"jaxlib {_runtime.jaxlib_version()} does not know {_runtime.YNN_FLAG}")
    mine = f"{_runtime.YNN_FLAG}= --xla_cpu_enable_fast_math=false"
    got = _probe(XLA_FLAGS=mine)
    assert got["flags"] == mine
    assert got["workaround"] == "user"


def test_the_opt_out_variable_leaves_xla_flags_untouched():
    got = _probe(XLA_FLAGS=None, **{_runtime.OPT_OUT_VARIABLE: "off"})
    assert got["workaround"] == "off"
    assert got["flags"] is None
    if (_runtime._version_tuple(_runtime.jaxlib_version()) >= (0, 10)
            and platform.machine().lower() in ("x86_64", "amd64")):
        assert got["ynn"] > 0  # the probe does reach YNN fusions when they are on (x86-64)


def test_importing_after_the_backend_started_warns_and_changes_nothing():
    script = textwrap.dedent("""
        import json, os, warnings
        import jax
        jax.devices()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            import rbmtransfer
        print(json.dumps({"flags": os.environ.get("XLA_FLAGS"),
                          "warned": [str(w.message) for w in caught],
                          **rbmtransfer._runtime.status()}))
    """)
    proc = _run(script, _user_env(XLA_FLAGS=None))
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    if not _knows_flag():
        assert got["workaround"] == "not needed"
        return
    assert got["workaround"] == "too late"
    assert got["flags"] is None
    assert any("import rbmtransfer first" in w.lower() for w in got["warned"])


def test_a_jaxlib_without_the_flag_gets_nothing(monkeypatch):
    # XLA aborts the process on a flag it does not know, so the floor's jaxlib 0.8.0 must
    # never be given it.
    monkeypatch.setattr(_runtime, "_state", {})
    monkeypatch.setattr(_runtime, "USER_XLA_FLAGS", None)
    monkeypatch.setattr(_runtime, "jaxlib_version", lambda: "0.8.0")
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv(_runtime.OPT_OUT_VARIABLE, raising=False)
    assert _runtime.apply_ynn_workaround()["workaround"] == "not needed"
    assert "XLA_FLAGS" not in os.environ
