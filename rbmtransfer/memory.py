"""Memory sizing for seed sweeps: how many seeds one compiled call may hold.

`chunk_for_memory` turns a job's measured per-seed footprint into the `chunk` of
`rbmtransfer.sweep.run`, from the host's physical memory (or its cgroup limit).
"""
from __future__ import annotations

import os

__all__ = ["chunk_for_memory", "physical_memory_bytes"]


def physical_memory_bytes() -> int:
    """This host's physical memory in bytes, or the cgroup (v2) limit where that is lower.

    >>> physical_memory_bytes() > 0
    True
    """
    total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    try:  # a container's limit; "max" (no limit) or no cgroup v2: keep the host's
        with open("/sys/fs/cgroup/memory.max") as f:
            total = min(total, int(f.read().strip()))
    except (OSError, ValueError):
        pass
    return int(total)


def chunk_for_memory(seed_bytes: float, *, fixed_bytes: float = 0.0, fraction: float = 0.5,
                     total_bytes: int | None = None, n_seeds: int | None = None) -> int:
    """The most seeds per chunk whose estimated peak memory fits in a share of the memory.

    The peak of a chunk of `c` seeds is estimated as `fixed_bytes + c * seed_bytes` (a
    process's memory before its first seed, plus a per-seed footprint: both measured per
    job, see the jobs' `SEED_BYTES`), and `c` is the largest count with that estimate at
    most `fraction * total_bytes`; at least 1. With `n_seeds`, the chunks are then evened
    out without raising the peak (20 seeds at a limit of 18 run as 2 x 10, not as 18 and 2
    padded to 18).

    Args:
        seed_bytes: estimated peak bytes per seed of one call (> 0).
        fixed_bytes: estimated bytes that do not grow with the seeds (>= 0).
        fraction: share of the memory a sweep may use, in (0, 1].
        total_bytes: the memory; default `physical_memory_bytes()`.
        n_seeds: the sweep's seed count, to even out its chunks (optional).

    Returns:
        A positive int chunk size.

    >>> chunk_for_memory(0.25e9, fixed_bytes=1e9, total_bytes=24e9)
    44
    >>> chunk_for_memory(1e9, fixed_bytes=5e9, total_bytes=8e9)
    1
    >>> chunk_for_memory(0.5e9, fixed_bytes=3e9, total_bytes=24e9, n_seeds=20)
    10
    """
    if not (isinstance(seed_bytes, (int, float)) and seed_bytes > 0):
        raise ValueError(f"seed_bytes must be a positive number, got {seed_bytes!r}")
    if not (isinstance(fixed_bytes, (int, float)) and fixed_bytes >= 0):
        raise ValueError(f"fixed_bytes must be a number >= 0, got {fixed_bytes!r}")
    if not (isinstance(fraction, (int, float)) and 0 < fraction <= 1):
        raise ValueError(f"fraction must lie in (0, 1], got {fraction!r}")
    total = physical_memory_bytes() if total_bytes is None else total_bytes
    limit = max(1, int((fraction * total - fixed_bytes) // seed_bytes))
    if n_seeds is None:
        return limit
    return -(-n_seeds // -(-n_seeds // limit))  # ceil(n / number of chunks)
