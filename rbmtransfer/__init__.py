"""rbmtransfer: automatically mapped transfer between RL tasks via three-way RBMs.

Subpackages (each re-exports its public API by name):

- `rbmtransfer.tasks`: the control tasks as pure JAX functions, the task protocol
  (`make_task`), samplers, gymnasium and gymnax interop.
- `rbmtransfer.rbm`: TrRBM, FTrRBM, Gibbs chains and the paper's Parallel CD trainer.
- `rbmtransfer.rl`: basis functions, LSTDQ/LSPI, SARSA(lambda), greedy policies and their
  evaluation.
- `rbmtransfer.align`: mappings learnt from the target's own dynamics (the search, refine,
  paired RBMs, fallbacks).
- `rbmtransfer.guard`: the guard that judges a mapping's transferred samples from target data.
- `rbmtransfer.transfer`: paper Algorithm 1 as composable pure functions (guarded by default).
- `rbmtransfer.baselines`: the hand-coded and sparse-coded inter-task mappings.
- `rbmtransfer.sweep`: vmapped seed and hyperparameter sweeps sharded over devices and
  processes.
- `rbmtransfer.io`: saving and loading trained mappings.
- `rbmtransfer.metrics`: the transfer metrics of Taylor & Stone (2009).
- `rbmtransfer.stats`: the mean over seeds with its 95% interval, and Student's t.
- `rbmtransfer.memory`: seeds per compiled call from the host's memory.
- `environment_info`: the versions, CPU and XLA settings of this process (recorded in every
  result of the CLI's jobs; printed by `rbmtransfer info`).

Every function that takes a PRNG key takes a typed key (`jax.random.key(seed)`) or a legacy
one (`jax.random.PRNGKey(seed)`, uint32[2]) alike: the same key data gives the same results.

>>> import rbmtransfer
>>> task, params = rbmtransfer.tasks.make("cartpole")
>>> task.state_dim
4
"""
from rbmtransfer import _runtime

# Before anything can start JAX's CPU backend (see `rbmtransfer._runtime`).
_runtime.apply_ynn_workaround()

from rbmtransfer import (  # noqa: E402
    align,
    baselines,
    guard,
    io,
    mapping,
    memory,
    metrics,
    rbm,
    rl,
    stats,
    sweep,
    tasks,
    transfer,
)
from rbmtransfer._prng import use_unrolled_threefry  # noqa: E402
from rbmtransfer._version import __version__  # noqa: E402
from rbmtransfer.environment import environment_info  # noqa: E402
from rbmtransfer.mapping import Mapping  # noqa: E402

__all__ = [
    "Mapping", "__version__", "align", "baselines", "environment_info", "guard", "io", "mapping",
    "memory", "metrics", "rbm", "rl", "stats", "sweep", "tasks", "transfer",
    "use_unrolled_threefry",
]
