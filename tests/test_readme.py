"""The README's short examples run as written (each is read from README.md and executed)."""
import pathlib
import re

import numpy as np
import pytest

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
    assert not np.allclose(other[:, :, -1], errors[:, :, -1])


def test_gymnax_transfer_runs_under_one_jit(capsys):
    pytest.importorskip("gymnax")
    exec(_examples()["gymnax-transfer"], {})
    assert capsys.readouterr().out.strip() == "(300, 4)"
