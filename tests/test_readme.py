"""The README and the documentation, as a user meets them.

- **Every ```python block** of README.md and docs/**/*.md runs on its own, as a user pastes
  it: in a fresh interpreter (`python -c`), in an empty temporary folder, and again in that
  folder where its first run wrote files there. So a block must import what it uses, never
  lean on an earlier block, never write outside its folder, and not fail when the files it
  wrote exist. Identical blocks (the README's first
  example is also the getting-started page's) run once. Each block is its own test item,
  with no xdist group, so `make test`'s `-n 2 --dist loadgroup` spreads them over both
  workers; the subprocesses get the session's compilation cache, so a block's second run
  loads what its first compiled. The docs' generated parts are made at build time
  (docs/hooks.py) and hold no code blocks.
- **Shell blocks are not run**: they start jobs of minutes to hours. Instead every
  `rbmtransfer ...` command line they show, and every inline `rbmtransfer ...` code span, must
  parse with the command's own parser (`rbmtransfer.cli.build_parser()`, argparse's
  `parse_args`; no job runs), so that a renamed job or option fails here. An inline span
  that only names a command (`rbmtransfer compare`) must name one that exists.
- **The README** is at most 300 lines, its first python block starts within its first 60,
  its IP->CP table is exactly what `python experiments/tables.py headline` prints now, and
  every figure it quotes as "N s (`experiments/results/....json`, `key.path`)" equals that
  JSON's value.
- **The generated parts** (docs/generate.py: tables from the committed JSON, the CLI
  reference) expand in every page, so `make test` catches a broken one without the docs
  extra.
- The blocks marked `<!-- tested in tests/test_readme.py: NAME -->` get checks of their own:
  they run with no warning, the learning-rate sweep compiles once, and the gymnax block runs
  under one jit. A block that imports gymnax is skipped where gymnax is not installed.
"""
import argparse
import contextlib
import functools
import importlib.util
import io
import json
import os
import pathlib
import re
import shlex
import subprocess
import sys

import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import _runtime, cli

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MAX_README_LINES = 300
FIRST_BLOCK_BY = 60
_FENCE = re.compile(r"^(\s*)```\s*([\w-]*)\s*$")
_MARKED = re.compile(r"<!-- tested in tests/test_readme.py: ([\w-]+) -->\n```python\n(.*?)```",
                     re.S)


def _pages() -> list[pathlib.Path]:
    return [README, *sorted(DOCS.rglob("*.md"))]


def _rel(path: pathlib.Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _fenced(path: pathlib.Path) -> list[tuple[str, int, str]]:
    """The fenced blocks of a Markdown file: `(language, first code line, code)`."""
    blocks, lines, i = [], path.read_text().splitlines(), 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, lang, start = m.group(1), m.group(2), i + 1
        i += 1
        while i < len(lines) and lines[i].strip() != "```":
            i += 1
        code = "\n".join(line[len(indent):] for line in lines[start:i])
        blocks.append((lang, start + 1, code + "\n"))
        i += 1
    return blocks


@functools.cache
def _python_blocks() -> dict[str, str]:
    """`"file:line"` of each distinct python block (the first place it appears) -> code."""
    seen: dict[str, str] = {}
    for path in _pages():
        for lang, line, code in _fenced(path):
            if lang == "python" and code not in seen.values():
                seen[f"{_rel(path)}:{line}"] = code
    return seen


def _subprocess_env() -> dict[str, str]:
    """The environment of a user's fresh process: their own XLA_FLAGS (not the ones this
    process was given), and the session's compilation cache as JAX's own setting."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if _runtime.USER_XLA_FLAGS is not None:
        env["XLA_FLAGS"] = _runtime.USER_XLA_FLAGS
    cache = os.environ.get(_runtime.CACHE_VARIABLE, "off")
    if cache != "off":
        env.update(JAX_COMPILATION_CACHE_DIR=cache,
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=str(
                       _runtime.CACHE_MIN_COMPILE_SECONDS))
    return env


def _run_alone(code: str, cwd: pathlib.Path, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *flags, "-c", code], cwd=cwd, env=_subprocess_env(),
                          capture_output=True, text=True, timeout=600)


def test_the_pages_have_python_blocks():
    where = {key.split(":")[0] for key in _python_blocks()}
    assert "README.md" in where and len(where) >= 5, where


@pytest.mark.parametrize("where", list(_python_blocks()))
def test_each_python_block_runs_alone_and_again_over_its_files(where, tmp_path):
    code = _python_blocks()[where]
    if re.search(r"^import gymnax", code, re.M):
        pytest.importorskip("gymnax")  # an optional extra (`make test` installs it)
    marked = code in _marked().values()
    for attempt in ("first", "second"):
        proc = _run_alone(code, tmp_path, "-W", "always")
        assert proc.returncode == 0, (
            f"{where}: the python block starting there exited {proc.returncode} on its "
            f"{attempt} run in a fresh process (in {tmp_path}):\n{proc.stderr[-3000:]}")
        if marked:  # the marked blocks also run with no warning
            assert "Warning" not in proc.stderr, f"{where}:\n{proc.stderr[-2000:]}"
        if not any(tmp_path.iterdir()):
            break  # it wrote nothing: a second run would start from the same empty folder


# --- the command lines ----------------------------------------------------------------------

_COMMAND = re.compile(r"^(?:\$ )?(?:\S*/)?(rbmtransfer|python -m rbmtransfer) (.*)$")
_INLINE = re.compile(r"`((?:\S*/)?rbmtransfer [^`]+)`")


def _command_lines() -> list[tuple[str, str, bool]]:
    """`("file:line", arguments, inline)` of every rbmtransfer command shown in a shell block
    or an inline code span of the README and the docs."""
    found = []
    for path in _pages():
        for lang, line, code in _fenced(path):
            if lang == "python":
                continue
            for k, text in enumerate(code.splitlines()):
                m = _COMMAND.match(text.strip())
                if m:
                    found.append((f"{_rel(path)}:{line + k}", m.group(2), False))
        for k, text in enumerate(path.read_text().splitlines()):
            for m in _INLINE.finditer(text):
                found.append((f"{_rel(path)}:{k + 1}", m.group(1).split(" ", 1)[1], True))
    return found


def _names_a_command(parser, words: list[str]) -> bool:
    """Whether `words` is the name of a command (`compare`, `run ip-cp`), as prose cites one
    in an inline span, rather than a command line to run."""
    for word in words:
        choices = next((a.choices for a in parser._actions
                        if isinstance(a, argparse._SubParsersAction)), {})
        if word not in choices:
            return False
        parser = choices[word]
    return bool(words)


def test_the_pages_show_commands():
    assert len(_command_lines()) >= 20


def test_every_command_shown_parses():
    parser = cli.build_parser()
    bad = []
    for where, args, inline in _command_lines():
        argv = shlex.split(args, comments=True)
        if inline and _names_a_command(parser, argv):
            continue
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                parser.parse_args(argv)
        except SystemExit as exit_:
            if exit_.code != 0:  # 0: --version or --help
                bad.append(f"{where}: rbmtransfer {args}\n  {err.getvalue().strip()}")
    assert not bad, "commands that do not parse:\n" + "\n".join(bad)


# --- the README itself ----------------------------------------------------------------------

def test_the_readme_is_short_and_starts_with_an_example():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, len(lines)
    first = next(i for i, line in enumerate(lines) if line.strip() == "```python") + 1
    assert first <= FIRST_BLOCK_BY, first


def _tables_py():
    spec = importlib.util.spec_from_file_location("_tables", ROOT / "experiments" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_readme_table_is_what_tables_py_prints():
    m = re.search(r"<!-- python experiments/tables.py headline -->\n(.*?)<!-- end -->",
                  README.read_text(), re.S)
    assert m, "the README's table must sit between its two markers"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        _tables_py().headline()
    assert m.group(1).strip() == out.getvalue().strip(), (
        "the README's table is stale: paste `python experiments/tables.py headline`")


_QUOTE = re.compile(r"(\d+(?:\.\d+)?) s\s+\(`(experiments/results/[^`]+\.json)`, `([\w.]+)`")


def test_the_readme_quotes_its_figures_from_the_json():
    text = README.read_text()
    quotes = _QUOTE.findall(text)
    assert len(quotes) >= 2, quotes
    for value, path, key in quotes:
        got = json.loads((ROOT / path).read_text())
        for part in key.split("."):
            got = got[part]
        digits = len(value.partition(".")[2])
        assert f"{got:.{digits}f}" == value, f"{path} {key} is {got}, the README says {value}"


def test_every_generated_part_expands():
    spec = importlib.util.spec_from_file_location("_generate", DOCS / "generate.py")
    generate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generate)
    pages = sorted(DOCS.rglob("*.md"))
    expanded = 0
    for page in pages:
        text = page.read_text()
        out = generate.expand(text)
        assert "<!-- generated:" not in out, page
        expanded += out != text
    assert expanded >= 7
    assert all(p.exists() for p in generate.figures().values())


# --- the marked blocks' own checks ----------------------------------------------------------

def _marked() -> dict[str, str]:
    found: dict[str, str] = {}
    for path in _pages():
        found.update(_MARKED.findall(path.read_text()))
    return found


def test_the_marked_blocks_are_there_and_short():
    examples = _marked()
    assert {"lr-sweep", "gymnax-transfer"} <= set(examples)
    for name, code in examples.items():
        assert len(code.rstrip("\n").splitlines()) <= 15, name


def test_lr_sweep_runs_and_compiles_once(compiles):
    lines = _marked()["lr-sweep"].splitlines()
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
    exec(_marked()["gymnax-transfer"], {})
    assert capsys.readouterr().out.strip() == "(300, 4)"
