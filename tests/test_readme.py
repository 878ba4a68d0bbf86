"""The README's short examples run as written (each is read from README.md and executed)."""
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import _runtime

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
_BLOCK = re.compile(r"<!-- tested in tests/test_readme.py: ([\w-]+) -->\n```python\n(.*?)```",
                    re.S)


def _examples() -> dict[str, str]:
    return dict(_BLOCK.findall(README.read_text()))


def test_the_examples_are_there_and_short():
    examples = _examples()
    assert {"lr-sweep", "gymnax-transfer"} <= set(examples)
    for name, code in examples.items():
        assert len(code.rstrip("\n").splitlines()) <= 15, name


def test_lr_sweep_runs_and_compiles_once(compiles):
    lines = _examples()["lr-sweep"].splitlines()
    cut = next(i for i, line in enumerate(lines) if line.startswith("seeds, hp"))
    ns: dict = {}
    exec("\n".join(lines[:cut]), ns)          # tasks and data: compiles of their own
    counter = compiles()
    exec("\n".join(lines[cut:]), ns)          # the 4 x 8 sweep
    assert counter.count == 1
    errors = ns["errors"]
    assert errors.shape == (4, 8, 20) and np.isfinite(errors).all()
    sweep, fit = ns["sweep"], ns["fit"]
    counter = compiles()
    seeds, hp = sweep.grid(8, lr=[2e-3, 5e-3, 2e-2, 5e-2])
    other = sweep.unflatten(sweep.run(fit, seeds, hp), (4, 8))
    assert counter.count == 0                  # other learning rates: the same program
    tol.differ(other[:, :, -1], errors[:, :, -1])


def test_gymnax_transfer_runs_under_one_jit(capsys):
    pytest.importorskip("gymnax")
    exec(_examples()["gymnax-transfer"], {})
    assert capsys.readouterr().out.strip() == "(300, 4)"


@pytest.mark.parametrize("name", ["lr-sweep", "gymnax-transfer"])
def test_each_example_runs_alone_in_a_fresh_process_with_no_warning(name, tmp_path):
    # As a user pastes it: a new interpreter, in an empty folder, warnings shown. The
    # gymnax block imports gymnax and jax before the package.
    if name == "gymnax-transfer":
        pytest.importorskip("gymnax")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if _runtime.USER_XLA_FLAGS is not None:
        env["XLA_FLAGS"] = _runtime.USER_XLA_FLAGS
    cache = os.environ.get(_runtime.CACHE_VARIABLE, "off")
    if cache != "off":  # the session's compile cache, as JAX's own setting
        env.update(JAX_COMPILATION_CACHE_DIR=cache,
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.1")
    proc = subprocess.run([sys.executable, "-W", "always", "-c", _examples()[name]],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Warning" not in proc.stderr, proc.stderr[-2000:]
