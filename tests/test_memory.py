"""rbmtransfer.memory: seeds per chunk from a per-seed footprint and the host's memory."""
import os

import pytest

from rbmtransfer import memory


def test_chunk_for_memory():
    gb = 1e9
    assert memory.chunk_for_memory(0.5 * gb, fixed_bytes=2 * gb, total_bytes=24 * gb) == 20
    assert memory.chunk_for_memory(0.5 * gb, total_bytes=24 * gb, fraction=0.25) == 12
    assert memory.chunk_for_memory(10 * gb, total_bytes=8 * gb) == 1  # never below one seed
    # Evened out over a sweep: as many chunks as the limit needs, of (nearly) equal size.
    assert memory.chunk_for_memory(0.5 * gb, fixed_bytes=3 * gb, total_bytes=24 * gb,
                                  n_seeds=20) == 10  # limit 18: 2 x 10, not 18 + 2
    assert memory.chunk_for_memory(0.5 * gb, total_bytes=10 * gb, n_seeds=37) == 10  # 4 chunks
    assert memory.chunk_for_memory(0.5 * gb, total_bytes=24 * gb, n_seeds=5) == 5
    assert memory.chunk_for_memory(1.0) >= 1
    assert memory.physical_memory_bytes() == min(
        memory.physical_memory_bytes(), os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    for kw in ({"seed_bytes": 0}, {"seed_bytes": 1, "fraction": 0},
               {"seed_bytes": 1, "fraction": 1.5}, {"seed_bytes": 1, "fixed_bytes": -1}):
        with pytest.raises(ValueError):
            memory.chunk_for_memory(**kw)
