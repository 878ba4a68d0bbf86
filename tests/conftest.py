"""Test configuration: strict rank promotion (as equinox's tests), a PRNG key fixture, a
compile counter, one persistent compilation cache shared by the test session and kept
for the next one, and `--test-order` to run the tests in another order."""
import itertools
import os
import random
import shutil
import sys
import tempfile

import jax
import pytest

import rbmtransfer
from rbmtransfer import _exported, _runtime

jax.config.update("jax_numpy_rank_promotion", "raise")
# As the `rbmtransfer` command does: the same random bits, less compile (tests/test_prng.py).
rbmtransfer.use_unrolled_threefry()

# The tests import their helper modules by name from this folder: the tolerance policy
# (`tolerance`), the bad-input checks (`bad_input`), the compile counter (`compile_counter`)
# and the shared cases of a subpackage's tests (`align_cases`, `rbm_cases`); tests/README.md.
sys.path.insert(0, os.path.dirname(__file__))

from compile_counter import CompileCounter  # noqa: E402

# Many tests compile the same programs (the `--small` jobs, each resume test's three runs,
# the command in subprocesses), so the session shares one persistent compilation cache, and
# keeps it for the next session: a developer's second `make test` loads the programs the
# first one compiled (XLA's flags and the jax version are part of every entry's key). The
# folder is `tests-jax` beside the jobs' own cache (`$XDG_CACHE_HOME/rbmtransfer/`), never
# the jobs' folder itself, trimmed to `KEEP_BYTES` when a session starts (the entries
# written longest ago first: JAX does not mark an entry it reads). The xdist workers and
# the subprocesses inherit the folder through the environment. `RBMTRANSFER_TEST_CACHE=fresh`
# gives the session a fresh folder, removed at the end (a cold run, as on a new machine);
# `=off` turns the cache off (every program compiled by the test that needs it); `=DIR`
# names the folder.
_SESSION_CACHE = "RBMTRANSFER_TEST_CACHE"
KEEP_BYTES = 2 * 2**30
KEEP_EXPORT_BYTES = 2**28
_OWNED: list[str] = []


def kept_cache_dir() -> str:
    """The folder the test sessions share by default."""
    return os.path.join(os.path.dirname(_runtime.default_cache_dir()), "tests-jax")


def pytest_configure(config):
    # The controller (or a run without xdist) resolves the folder; the workers get its path.
    # The jobs' saved programs (`rbmtransfer._exported`) go beside the compiled ones, in the
    # folder's sibling `<folder>-export`, kept, trimmed and removed the same way.
    folder = os.environ.get(_SESSION_CACHE)
    if folder == "fresh":
        folder = tempfile.mkdtemp(prefix="rbmtransfer-test-cache-")
        _OWNED.extend([folder, _exports_of(folder)])
    elif folder is None:
        folder = kept_cache_dir()
        for path in (folder, _exports_of(folder)):
            os.makedirs(path, exist_ok=True)
        _runtime.trim_cache(folder, KEEP_BYTES)
        _runtime.trim_cache(_exports_of(folder), KEEP_EXPORT_BYTES)
    os.environ[_SESSION_CACHE] = folder
    os.environ[_runtime.CACHE_VARIABLE] = folder if folder != "off" else "off"
    os.environ[_exported.EXPORT_VARIABLE] = _exports_of(folder) if folder != "off" else "off"
    if folder != "off":
        _runtime.enable_compilation_cache(folder)
        _exported.enable_export_cache(_exports_of(folder))


def _exports_of(folder: str) -> str:
    return f"{folder.rstrip(os.sep)}-export"


def pytest_addoption(parser):
    # xdist hands tests to its workers in an order that changes from run to run, so a test
    # that leans on another having run first in its process passes or fails by chance.
    # These orders make such a test fail on purpose.
    parser.addoption("--test-order", default="collected", metavar="ORDER",
                     help="collected (default), reversed, or shuffled:SEED (shuffled within "
                          "each file, so a file's module fixtures are built once)")


def pytest_collection_modifyitems(config, items):
    order = config.getoption("--test-order")
    if order == "collected":
        return
    if order == "reversed":
        items.reverse()
        return
    name, _, seed = order.partition(":")
    if name != "shuffled" or not seed.isdigit():
        raise pytest.UsageError(f"--test-order must be collected, reversed or shuffled:SEED "
                                f"(SEED an integer), got {order!r}")
    rng = random.Random(int(seed))
    shuffled = []
    for _, group in itertools.groupby(items, key=lambda item: str(item.path)):
        group = list(group)
        rng.shuffle(group)
        shuffled.extend(group)
    items[:] = shuffled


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


@pytest.fixture(scope="session")
def compiles():
    """Returns `start()`: a new counter of the XLA compiles from that moment on."""
    return CompileCounter
