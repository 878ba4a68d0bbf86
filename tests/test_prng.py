"""`rbmtransfer._prng`: its hash and JAX's own lowering of it (`use_unrolled_threefry`).

The suite runs with the unrolled lowering installed (conftest.py), so JAX's own lowering, the
reference, is computed in a fresh process that opts out."""
import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import tolerance as tol

from rbmtransfer import _prng, use_unrolled_threefry

# Hashes, draws, splits and fold-ins of typed and legacy keys, as uint32 words.
_DRAWS = """
import jax, jax.numpy as jnp, numpy as np
from jax.extend.random import threefry2x32_p
x1 = jnp.arange(257, dtype=jnp.uint32) * jnp.uint32(2654435761)
x2 = x1 ^ jnp.uint32(0x85A308D3)
words = {
    "hash": jnp.stack(threefry2x32_p.bind(jnp.uint32(0xDEADBEEF), jnp.uint32(42), x1, x2)),
    "bits": jax.jit(lambda k: jax.random.bits(k, (1000,), jnp.uint32))(jax.random.key(5)),
    "split": jax.random.key_data(jax.random.split(jax.random.key(7), 300)),
    "fold_in": jax.random.key_data(jax.random.fold_in(jax.random.key(9), 123)),
    "legacy": jax.random.randint(jax.random.PRNGKey(3), (64,), 0, 1 << 30),
}
lowered = jax.jit(lambda k: jax.random.bits(k, (1000,), jnp.uint32)).lower(jax.random.key(5))
"""


def _words(ns: dict) -> dict:
    return {k: [int(w) for w in np.asarray(v).ravel()] for k, v in ns["words"].items()}


def test_the_unrolled_lowering_gives_jaxs_own_bits_without_a_loop():
    tol.exact(use_unrolled_threefry(), "unrolled")
    ns: dict = {}
    exec(_DRAWS, ns)
    assert ns["lowered"].as_text().count("stablehlo.while") == 0
    # JAX's own (rolled) lowering, in a process that opts out.
    script = (f"import json, rbmtransfer\nassert rbmtransfer.use_unrolled_threefry() == "
              f"'jax default'\n{_DRAWS}\nprint(json.dumps({{'loops': lowered.as_text()"
              f".count('stablehlo.while'), 'words': {{k: [int(w) for w in "
              f"np.asarray(v).ravel()] for k, v in words.items()}}}}))")
    env = {**os.environ, _prng.ROLLED_VARIABLE: "1"}
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    jaxs = json.loads(proc.stdout.splitlines()[-1])
    assert jaxs["loops"] > 0  # the opt-out left JAX's rolled loop
    tol.exact(_words(ns), jaxs["words"])  # uint32 words, bit for bit
    ours = _prng.threefry2x32(jnp.uint32(0xDEADBEEF), jnp.uint32(42), ns["x1"], ns["x2"])
    tol.exact([int(w) for w in np.asarray(jnp.stack(ours)).ravel()], jaxs["words"]["hash"])

