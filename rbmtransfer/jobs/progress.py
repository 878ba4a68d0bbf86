"""Progress a user can watch: a job's stage and its elapsed time, shown while a call runs.

A compiled sweep is one long call: its seed bar cannot move until the call returns (the
first call of a job also compiles for minutes). `heartbeat` shows, in the bar's postfix,
what is running and for how long, and refreshes it every `EVERY_S` seconds from a
background thread, so a job says where it is at least that often.

>>> import io
>>> from tqdm import tqdm
>>> seeds = tqdm(total=2, file=io.StringIO())
>>> with heartbeat(seeds, "chunk 1/2: sweep", every=0.01):
...     time.sleep(0.05)
>>> seeds.postfix
'chunk 1/2: sweep took 0s'
"""
from __future__ import annotations

import contextlib
import sys
import threading
import time

# Seconds between refreshes: well under the minute a user should wait for a sign of life.
EVERY_S = 20.0


def _clock(seconds: float) -> str:
    """`1m05s` / `42s`.

    >>> _clock(65.2), _clock(4.0)
    ('1m05s', '4s')
    """
    m, s = divmod(int(seconds), 60)
    return f"{m}m{s:02d}s" if m else f"{s}s"


def bar(desc: str, total: int, enabled: bool, unit: str = "seed", initial: int = 0):
    """A tqdm bar on stderr counting `total` seeds (or stages), with room for the stage."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr,
                disable=not enabled,
                bar_format="{desc}: {n}/{total} " + unit + "s {bar} [{elapsed}<{remaining}]"
                           "{postfix}")


@contextlib.contextmanager
def heartbeat(bar, stage, every: float | None = None):
    """Shows `stage` and its elapsed time in `bar`'s postfix while the block runs.

    Refreshed every `every` seconds by a daemon thread; at the end the postfix says how
    long the stage took. A disabled bar (`--quiet`) gets nothing and starts no thread.
    Yields `refresh()`, which shows the stage at once: a block whose `stage` moves on calls
    it, so that a stage shorter than `every` is shown too.

    Args:
        bar: a tqdm bar.
        stage: what the block does, e.g. "chunk 1/4: offline sweep", or a function
          returning it (read at every refresh: a block that moves through stages).
        every: seconds between refreshes (default `EVERY_S`).
    """
    if getattr(bar, "disable", False):
        yield lambda: None
        return
    every = EVERY_S if every is None else every
    t0 = time.perf_counter()
    done = threading.Event()
    name = stage if callable(stage) else lambda: stage

    def show(text):
        bar.set_postfix_str(text, refresh=True)

    def refresh():
        show(f"{name()} {_clock(time.perf_counter() - t0)}")

    def beat():
        while not done.wait(every):
            refresh()

    show(f"{name()} (started)")
    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield refresh
    finally:
        done.set()
        thread.join()
        show(f"{name()} took {_clock(time.perf_counter() - t0)}")


class ChunkClock:
    """The wall times and the heartbeat text of a sweep run chunk by chunk (one
    `rbmtransfer.sweep.run` call with a per-chunk callback).

    `lap()` ends the running chunk: its time goes to `chunk_wall` (the first one, which
    includes the compile, also to `wall["first_chunk_incl_compile"]`) and `wall["total"]`
    is the time since the start. `restart()` starts the next chunk's clock, so that what a
    caller does between chunks (saving partial results) is counted in no chunk; `mark` is
    when the running chunk's clock started.

    >>> clock = ChunkClock(3, 2, "sweep")     # 3 seeds in chunks of 2
    >>> clock.stage()
    'chunk 1/2: sweep (compiles first)'
    >>> _ = clock.lap(); clock.restart(); clock.stage()
    'chunk 2/2: sweep'
    >>> _ = clock.lap(); clock.stage(), len(clock.chunk_wall), sorted(clock.wall)
    ('done', 2, ['first_chunk_incl_compile', 'total'])
    """

    def __init__(self, n_seeds: int, chunk: int, what: str, label: str = ""):
        self.n_chunks, self.what, self.label = -(-n_seeds // chunk), what, label
        self.start = self.mark = time.perf_counter()
        self.wall: dict = {}
        self.chunk_wall: list = []

    def stage(self) -> str:
        """What runs now: "<label>chunk i/n: <what>" (the first chunk compiles), or "done"."""
        i = len(self.chunk_wall) + 1
        if i > self.n_chunks:
            return f"{self.label}done"
        first = " (compiles first)" if i == 1 else ""
        return f"{self.label}chunk {i}/{self.n_chunks}: {self.what}{first}"

    def lap(self) -> float:
        """Ends the running chunk; returns its seconds."""
        now = time.perf_counter()
        took = now - self.mark
        self.chunk_wall.append(took)
        self.wall.setdefault("first_chunk_incl_compile", took)
        self.wall["total"] = now - self.start
        return took

    def restart(self) -> None:
        """Starts the next chunk's clock."""
        self.mark = time.perf_counter()

    def stop(self) -> dict:
        """The wall times at the end of the sweep (`total` up to now)."""
        self.wall["total"] = time.perf_counter() - self.start
        return self.wall

