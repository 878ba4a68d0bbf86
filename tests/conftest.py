"""Test configuration: strict rank promotion (as equinox's tests) and a PRNG key fixture."""
import os

import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")
# The command's persistent compilation cache stays off in the tests (they count compiles,
# and must not write to the user's cache folder); tests/test_compile_cache.py turns it on.
os.environ.setdefault("RBMTRANSFER_COMPILATION_CACHE", "off")


@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture
def getkey():
    """Returns a function that hands out a fresh key on every call."""
    keys = iter(jax.random.split(jax.random.key(1234), 1000))
    return lambda: next(keys)


_COMPILES: list[str] = []


def _count_compiles(event: str, duration: float, *args, **kwargs) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        _COMPILES.append(event)


jax.monitoring.register_event_duration_secs_listener(_count_compiles)


class _CompileCounter:
    """Counts XLA backend compiles since it was created (`counter.count`); also a context."""

    def __init__(self):
        self.start = len(_COMPILES)

    @property
    def count(self) -> int:
        return len(_COMPILES) - self.start

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


@pytest.fixture(scope="session")
def compiles():
    """Returns `start()`: a new counter of the XLA compiles from that moment on."""
    return _CompileCounter
