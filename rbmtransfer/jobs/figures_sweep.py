"""The seed sweep of `run ip-cp|mc-cp`: per chunk of seeds, the offline stages, then the
online curves, each a compiled call of the chunk's shape (`run`)."""
from __future__ import annotations

import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _exported, _runtime, sweep
from rbmtransfer.jobs import aligned
from rbmtransfer.jobs.offline import (
    Mappings,
    OfflineResult,
    data_stage,
    fit_stage,
    results_stage,
    sets_stage,
)
from rbmtransfer.jobs.online import online_seed
from rbmtransfer.jobs.preset import FigurePreset, Setup, cached_setup
from rbmtransfer.jobs.progress import ChunkClock, heartbeat
from rbmtransfer.jobs.progress import bar as progress_bar
from rbmtransfer.rl.online import OnlineLSPIResult

__all__ = ["RESULT_LIKE", "STAGE_NAMES", "run", "stage_fns"]

# The per-seed results a run keeps (and a partial file stores): the online learners' final
# weights are left out (not reported, 2 x 246 floats a seed).
RESULT_LIKE = {"offline": OfflineResult(*OfflineResult._fields),
               "diagnostics": aligned.AlignDiagnostics(*aligned.AlignDiagnostics._fields),
               "online_transfer": OnlineLSPIResult(None, *OnlineLSPIResult._fields[1:]),
               "online_nothing": OnlineLSPIResult(None, *OnlineLSPIResult._fields[1:])}
# What the progress bar calls each offline stage.
STAGE_NAMES = {"fit": "fitting the mappings", "data": "drawing the random triplets",
               "sets": "SARSA and the sample sets", "results": "LSPI solves"}
_ONLINE_COMPILED: dict = {}
# One function object per preset and stage, so that `sweep.run` reuses its compiled sweeps.
_STAGE_FNS: dict = {}


def _pad(x, n: int):
    """Pads the leading axis of `x` to `n` rows by repeating its last row."""
    x = np.asarray(x)
    return x if len(x) == n else np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)])


def _online_compiled(setup: Setup, key_data, batch, mask):
    # Compiled ahead of time (so the timed calls exclude compilation), once per preset and
    # number of seeds, through the export cache under the preset's name (as `run_stage`):
    # the keys go in as their data, which `jax.export` serialises.
    cache_key = (setup.preset, key_data.shape[0])
    if cache_key not in _ONLINE_COMPILED:
        online = _runtime.jit(jax.vmap(
            lambda k, b, m: online_seed(jax.random.wrap_key_data(k), setup, b, m)))
        _ONLINE_COMPILED[cache_key] = _exported.compiled(
            online, f"figures.online:{setup.preset!r}", key_data, batch, mask)
    return _ONLINE_COMPILED[cache_key]


def stage_fns(setup: Setup) -> dict:
    """The offline stages of `setup` as per-seed functions of `(key, *per_seed_args)` for
    `sweep.run` (`offline.fit_stage`, `data_stage`, `sets_stage`, `results_stage`), one
    object each per preset: every caller with the same preset and seed count shares their
    compiled sweeps."""
    if setup.preset not in _STAGE_FNS:
        _STAGE_FNS[setup.preset] = {
            "fit": lambda key: fit_stage(key, setup),
            "data": lambda key: data_stage(key, setup),
            "sets": lambda key, maps, src, tgt: sets_stage(key, setup, maps, src, tgt),
            "results": lambda key, hist, st: results_stage(key, setup, hist, st)}
    return _STAGE_FNS[setup.preset]


def run_stage(setup: Setup, name: str, seeds, *args, chunk: int | None = None):
    """`sweep.run` of the stage `name` of `stage_fns(setup)` on `seeds`, under the program
    key `figures.<name>:<repr of the preset>` (the preset names every value the stage closes
    over: `make_setup`), so that the export cache (`rbmtransfer._exported`) serves a later
    process."""
    return sweep.run(stage_fns(setup)[name], seeds, *args, chunk=chunk,
                     program_key=f"figures.{name}:{setup.preset!r}")


def _histories(maps: Mappings) -> tuple:
    return maps.ftrrbm.history, maps.trrbm.history


def _offline_chunk(setup: Setup, block: np.ndarray, chunk: int, maps: Mappings | None,
                   show: Callable[[str], None]) -> tuple:
    """`offline_seed` for the seeds `block` (at most `chunk`), one jitted sweep per stage
    (`stage_fns`), each padded to `chunk` seeds; `show(name)` names the stage that runs.

    Each stage compiles on its own: what a test or a `--load` run shares with the job is
    compiled once; the stages compute what one jit of them would, up to XLA's rounding."""
    def run(name, *args):
        show(name)
        return run_stage(setup, name, block, *args, chunk=chunk)

    if maps is None:
        maps, src, tgt = run("fit")
    else:
        src, tgt = run("data")
    sets = run("sets", maps, src, tgt)
    out, batch = run("results", _histories(maps), sets)
    return out, maps, batch, sets.diagnostics


def _online_chunk(setup: Setup, block: np.ndarray, chunk: int, batch, wall: dict) -> dict:
    """The online curves of the seeds `block` from their transferred `batch` and from
    nothing: one compiled call each of the chunk's shape (padded, then dropped), compiled
    ahead and timed apart (`wall`), so their wall time per round is a measurement."""
    k = len(block)
    t = time.perf_counter()
    keys = jax.random.key_data(jax.vmap(lambda s: jax.random.fold_in(jax.random.key(s), 1))(
        jnp.asarray(_pad(block, chunk), jnp.uint32)))
    batch = jax.tree.map(lambda x: jnp.asarray(_pad(x, chunk)), batch)
    full = jnp.ones((chunk, setup.preset.online_init), bool)
    compiled = _online_compiled(setup, keys, batch, full)
    wall["online_compile"] += time.perf_counter() - t
    res = {}
    for name, mask in (("online_transfer", full), ("online_nothing", jnp.zeros_like(full))):
        t = time.perf_counter()
        on = jax.block_until_ready(compiled(keys, batch, mask))
        wall[name] += time.perf_counter() - t
        res[name] = jax.tree.map(lambda x: np.asarray(x)[:k], on._replace(weights=None))
    return res


class _Stage:
    """What the heartbeat shows while a chunk runs: its offline stage, or its online curves.

    `refresh` is the heartbeat's, once it runs."""

    def __init__(self, clock: ChunkClock):
        self.clock, self.online, self.part, self.refresh = clock, False, "", lambda: None

    def __call__(self) -> str:
        if self.online:
            return f"chunk {len(self.clock.chunk_wall) + 1}/{self.clock.n_chunks}: online curves"
        return self.clock.stage() + self.part

    def show(self, name: str) -> None:
        self.part = f", {STAGE_NAMES[name]}"
        self.refresh()  # at once: a compiled stage may end before the next beat


def run(p: FigurePreset, seeds, *, progress: bool = True, maps: Mappings | None = None,
        chunk: int | None = None, on_chunk: Callable | None = None, bar=None) -> dict:
    """Runs the experiment for `seeds` in chunks and returns per-seed NumPy results and timings.

    Per chunk of `chunk` seeds: the offline experiment, one `rbmtransfer.sweep.run` call
    per stage (`stage_fns`: vmapped over seeds, sharded over devices; with `maps`, loaded,
    leaves `[n_seeds, ...]`, the random triplets alone instead of the fits), then the
    online curves, two more jitted vmapped calls (from the transferred batch, from
    nothing), compiled once ahead of time and timed apart, so their wall time per round is
    a measurement, not an estimate. Every call has the chunk's shape (the last chunk
    padded), so each program compiles once; a seed's results do not depend on the chunk it
    ran in (bit for bit for the same `chunk`).

    Args:
        p: the preset.
        seeds: int count or list of int seeds.
        progress: show a tqdm bar on stderr (seeds done / seeds asked), unless `bar` is given.
        maps: optional fitted mappings to reuse, one per seed.
        chunk: seeds per call; default all seeds in one call.
        on_chunk: optional `on_chunk(block_seeds [k], results, wall_s)` after every chunk,
            `results` as the returned `offline` / `online_*` entries for the block (a dict
            of the structure `RESULT_LIKE`, leaves `[k, ...]`) and `wall_s` the times so far.
        bar: a tqdm bar to advance by the seeds of every chunk instead of a new one.

    Returns:
        dict with `offline` (OfflineResult of NumPy arrays `[n_seeds, ...]`), `maps`,
        `online_transfer`, `online_nothing` (`OnlineLSPIResult` of NumPy arrays, `weights`
        None), `wall_s` (summed over chunks), `chunk_wall_s` (per chunk), `chunk` and `seeds`.
    """
    seeds = np.arange(seeds) if isinstance(seeds, (int, np.integer)) else np.asarray(seeds)
    seeds = seeds.astype(np.uint32)
    setup = cached_setup(p)
    chunk = len(seeds) if chunk is None else sweep.check_chunk(chunk)
    own_bar = bar is None
    if own_bar:
        bar = progress_bar(p.experiment, len(seeds), progress)
    clock = ChunkClock(len(seeds), chunk, "offline sweep")
    wall = dict.fromkeys(("offline_sweep", "online_compile", "online_transfer",
                          "online_nothing"), 0.0)
    stage, parts, maps_parts = _Stage(clock), [], []
    with heartbeat(bar, stage) as stage.refresh:
        for start in range(0, len(seeds), chunk):
            block = seeds[start:start + chunk]
            block_maps = None if maps is None else jax.tree.map(
                lambda x: x[start:start + chunk], maps)
            off = _offline_chunk(setup, block, chunk, block_maps, stage.show)
            maps_parts.append(jax.tree.map(np.asarray, off[1]))
            parts.append(_finish_chunk(setup, block, chunk, off, clock, wall, stage))
            if on_chunk is not None:
                on_chunk(block, parts[-1], {**wall, "total": clock.wall["total"]})
            bar.update(len(block))
            clock.restart()
    maps_out = jax.tree.map(lambda *xs: np.concatenate(xs), *maps_parts)
    wall["total"] = clock.stop()["total"]
    if own_bar:
        bar.close()
    raw = jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
    return {**raw, "maps": maps_out, "wall_s": wall, "chunk_wall_s": clock.chunk_wall,
            "chunk": chunk, "seeds": seeds}


def _finish_chunk(setup: Setup, block: np.ndarray, chunk: int, off: tuple, clock: ChunkClock,
                  wall: dict, stage: _Stage) -> dict:
    """Waits for a chunk's offline results (`off`), runs its online curves and ends the
    chunk's clock; returns the chunk's results (the structure `RESULT_LIKE`, leaves `[k, ...]`)."""
    # Wait for the chunk's results: JAX dispatches asynchronously, and the offline time
    # would otherwise be counted as the online calls' compile time.
    out, _, batch, diag = jax.block_until_ready(off)
    k = len(block)
    wall["offline_sweep"] += time.perf_counter() - clock.mark
    stage.online = True
    stage.refresh()
    res = {"offline": jax.tree.map(lambda x: np.asarray(x)[:k], out),
           "diagnostics": jax.tree.map(lambda x: np.asarray(x)[:k], diag),
           **_online_chunk(setup, block, chunk, batch, wall)}
    clock.lap()
    stage.online = False
    return res
