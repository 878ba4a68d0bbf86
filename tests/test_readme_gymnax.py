"""The README's gymnax example runs as printed (README_TASKS_SECTION.md / README.md)."""
import contextlib
import io
import pathlib
import re

import pytest

pytest.importorskip("gymnax")

# Verbatim the README's code block (the test below checks README.md holds the same text).
SNIPPET = '''\
import gymnax, jax
from rbmtransfer import baselines, tasks
from rbmtransfer.transfer import random_triplets, transfer
env, env_params = gymnax.make("Acrobot-v1")  # or any discrete-action gymnax environment
source, source_params = tasks.from_gymnax(env, env_params, env_params.available_torque)
target, target_params = tasks.make("cartpole")
mapping = baselines.sparse_coded_mapping(n_atoms=4, n_inducing=8, n_dict_iter=2, n_gp_steps=0)

@jax.jit
def run(key):  # random triplets of both tasks -> fitted mapping -> Cart-Pole transitions
    k_src, k_tgt, k_fit, k_map = jax.random.split(key, 4)
    src = random_triplets(k_src, source, source_params, 300)
    state = mapping.fit(k_fit, src, random_triplets(k_tgt, target, target_params, 200))
    return transfer(k_map, mapping, state, src, target, target_params)
print(run(jax.random.key(0)).s_t.shape)  # (300, 4)
'''


def test_readme_gymnax_example_runs():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(SNIPPET, "README gymnax example", "exec"), {})
    assert out.getvalue().strip() == "(300, 4)"


def test_readme_block_is_the_snippet():
    root = pathlib.Path(__file__).resolve().parents[1]
    blocks = [b for path in (root / "README.md", root / "README_TASKS_SECTION.md")
              if path.exists()
              for b in re.findall(r"```python\n(.*?)```", path.read_text(), re.S)
              if "tasks.from_gymnax" in b]
    if not blocks:
        pytest.skip("no README block with the gymnax example here")
    for block in blocks:
        assert block == SNIPPET
