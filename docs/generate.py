"""The generated parts of the documentation, made at build time so that they cannot go stale.

A page asks for one with a marker line, `<!-- generated: NAME ARGS -->`, which `expand`
replaces with the Markdown that `GENERATORS[NAME](*ARGS)` returns (`docs/hooks.py` calls it
for every page). Every number comes from a committed JSON under `experiments/results/`,
printed by `experiments/tables.py` (the tables the README's own table comes from), and the
CLI reference comes from the parser the `rbmtransfer` command builds. No mkdocs import here,
so the tests can call these functions without the `docs` extra.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import json
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
MARKER = re.compile(r"^<!-- generated: ([\w-]+)((?: [\w./-]+)*) -->$", re.M)
_SEPARATOR = re.compile(r"^(-{3}(?:\|-{3})*)\|$", re.M)
_WIDTH = 96  # the CLI help's line width, whatever the terminal


def _tables():
    spec = importlib.util.spec_from_file_location("_rbmtransfer_tables",
                                                  ROOT / "experiments" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def tables(section: str, *args: str) -> str:
    """What `experiments/tables.py`'s function `section` prints, e.g. `tables figures ip_cp`."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        getattr(_tables(), section)(*args)
    # tables.py ends its separator rows with a pipe where the header has none ("---|---|"),
    # which GitHub reads as a table and Python-Markdown does not: drop that pipe.
    text = _SEPARATOR.sub(r"\1", out.getvalue().strip("\n"))
    if not text:
        raise ValueError(f"experiments/tables.py {section} {' '.join(args)} printed nothing: "
                         "is its JSON under experiments/results/?")
    return text


def _load(rel: str) -> dict:
    return json.loads((RESULTS / rel).read_text())


def _cpu(d: dict) -> str:
    """The CPU a result names in its `environment` block, or what it recorded instead."""
    env = d.get("environment")
    if env and env.get("cpu"):
        cpu = env["cpu"]
        flags = ", ".join(cpu.get("simd_flags", []))
        jax = env.get("versions", {}).get("jaxlib", "?")
        return f"{cpu.get('model', '?')}, {cpu.get('cores', '?')} cores ({flags}); jaxlib {jax}"
    cores = d.get("cpu_count") or d.get("machine", {}).get("cpu_count")
    return ("not recorded: this file predates the `environment` block"
            + (f" (it records {cores} CPU cores)" if cores else ""))


def environments(*paths: str) -> str:
    """A table: each result file (relative to experiments/results/) and its CPU."""
    rows = ["result | CPU", "---|---"]
    for rel in paths:
        rows.append(f"`experiments/results/{rel}` | {_cpu(_load(rel))}")
    return "\n".join(rows)


def workaround_cost() -> str:
    """`experiments/results/workaround_cost.json`: the benches and a 4-seed `run ip-cp` with
    and without the XLA:CPU crash workaround (YNN fusions off), each run twice, taking turns,
    on the CPU it names."""
    d = _load("workaround_cost.json")
    figures = {"bench rbm": (("ratio_single", None), ("ratio_sweep32", None),
                             ("compile_s", "ftrrbm")),
               "bench lspi": (("ratio_single", None), ("ratio_batch32", None),
                              ("compile_single_s", None))}

    def value(r, name, sub):
        if r["result"] is None:
            return "failed"
        v = r["result"][name]
        return f"{v if sub is None else v[sub]:.2f}"

    rows = ["job | figure | with the workaround | without", "---|---|---|---"]
    for job, names in figures.items():
        modes = d["runs"][job]
        for name, sub in names:
            cell = lambda mode: ", ".join(value(r, name, sub) for r in modes[mode])
            label = name if sub is None else f"{name}.{sub}"
            rows.append(f"`{job}` | `{label}` | {cell('workaround')} | {cell('no workaround')}")
    exits = {0: "", -11: " (SIGSEGV)"}
    for job, modes in d["runs"].items():
        cell = lambda mode: ", ".join(
            f"{r['wall_s']:.0f} s" + exits.get(r["returncode"], f" (exit {r['returncode']})")
            for r in modes[mode])
        rows.append(f"`{job}` | process wall time | {cell('workaround')} | "
                    f"{cell('no workaround')}")
    return f"Measured on: {_cpu(d)}.\n\n" + "\n".join(rows)


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, tuple[str, argparse.ArgumentParser]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            return {name: (helps.get(name, ""), p) for name, p in action.choices.items()}
    return {}


def _options(parser: argparse.ArgumentParser) -> list[str]:
    rows = ["option | default | what it does", "---|---|---"]
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if a.option_strings:
            name = ", ".join(a.option_strings)
            if a.choices:
                name += " {" + ",".join(map(str, a.choices)) + "}"
            elif a.nargs != 0:
                name += f" {a.metavar or a.dest.upper()}"
        else:
            name = a.metavar or a.dest
        default = "" if a.default in (None, False, argparse.SUPPRESS) else f"`{a.default}`"
        rows.append(f"`{name}` | {default} | {(a.help or '').replace('|', '/')}")
    return rows


def _usage(parser: argparse.ArgumentParser) -> str:
    parser.formatter_class = lambda prog: argparse.HelpFormatter(prog, width=_WIDTH)
    return parser.format_usage().strip()


def cli_reference() -> str:
    """Every command of `rbmtransfer`, from `rbmtransfer.cli.build_parser()`: its usage line,
    its help line and a table of its options."""
    from rbmtransfer import cli

    parser = cli.build_parser()
    out = ["```text", _usage(parser), "```", "", *_options(parser), ""]
    for group, (help_, sub) in _subcommands(parser).items():
        out += [f"## `rbmtransfer {group}`", "", help_ + ".", ""]
        jobs = _subcommands(sub)
        if not jobs:
            out += ["```text", _usage(sub), "```", "", *_options(sub), ""]
            continue
        for name, (job_help, job) in jobs.items():
            out += [f"### `rbmtransfer {group} {name}`", "", job_help + ".", "",
                    "```text", _usage(job), "```", "", *_options(job), ""]
    return "\n".join(out).strip("\n")


GENERATORS = {
    "tables": tables,
    "environments": environments,
    "workaround-cost": workaround_cost,
    "cli": cli_reference,
}


def expand(markdown: str) -> str:
    """`markdown` with every `<!-- generated: NAME ARGS -->` line replaced by its content.

    Raises:
        ValueError: an unknown NAME, or a generator that fails (the build must not pass
          with a part missing).
    """
    def one(match: re.Match) -> str:
        name, args = match.group(1), match.group(2).split()
        if name not in GENERATORS:
            raise ValueError(f"unknown generated part {name!r} (known: {sorted(GENERATORS)})")
        return GENERATORS[name](*args)

    return MARKER.sub(one, markdown)


def figures() -> dict[str, pathlib.Path]:
    """The result figures the pages show: `results/figures/<path under results/>` -> file."""
    return {f"results/figures/{p.relative_to(RESULTS).as_posix()}": p
            for p in sorted(RESULTS.rglob("*.png")) if "scratch" not in p.parts}
