"""Test configuration: strict rank promotion (as equinox's tests), a PRNG key fixture, a
compile counter, and one persistent compilation cache shared by the whole test session."""
import os
import shutil
import tempfile

import jax
import pytest

from rbmtransfer import _runtime

jax.config.update("jax_numpy_rank_promotion", "raise")

# Many tests compile the same programs (the `--small` jobs, each resume test's three runs,
# the command in subprocesses), so the session shares one persistent compilation cache: a
# fresh folder per session, never the user's, removed at the end. The xdist workers and the
# subprocesses inherit the folder through the environment. `RBMTRANSFER_TEST_CACHE=off`
# turns it off (every program compiled by the test that needs it).
_SESSION_CACHE = "RBMTRANSFER_TEST_CACHE"
_OWNED: list[str] = []


def pytest_configure(config):
    folder = os.environ.get(_SESSION_CACHE)
    if folder is None:  # the controller (or a run without xdist): make the folder
        folder = tempfile.mkdtemp(prefix="rbmtransfer-test-cache-")
        os.environ[_SESSION_CACHE] = folder
        _OWNED.append(folder)
    os.environ[_runtime.CACHE_VARIABLE] = folder if folder != "off" else "off"
    if folder != "off":
        _runtime.enable_compilation_cache(folder)


def pytest_unconfigure(config):
    for folder in _OWNED:
        shutil.rmtree(folder, ignore_errors=True)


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


def _count_cache_hits(event: str, *args, **kwargs) -> None:
    # A program the session cache hands back was built all the same: it counts as a compile.
    if event == "/jax/compilation_cache/cache_hits":
        _COMPILES.append(event)


jax.monitoring.register_event_duration_secs_listener(_count_compiles)
jax.monitoring.register_event_listener(_count_cache_hits)


class _CompileCounter:
    """Counts the programs XLA built (compiled, or taken from the session's cache) since it
    was created (`counter.count`); also a context."""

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
