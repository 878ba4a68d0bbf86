"""Paper Algorithm 1 as separate pure functions: sample, map, snap, label, solve.

The pieces, each jittable and composable in user code:

1. `random_triplets(key, task, params, n)`: random `<s, a, s'>` triplets `[n, 2 d + 1]`
   (physical units, action as its force/torque) to learn a mapping from.
2. `mapping.fit(key, source, target)` (any `rbmtransfer.mapping.Mapping`: FTrRBM, TrRBM,
   hand-coded, sparse-coded).
3. `policy_transitions(key, task, params, policy, policy_params, n)`: the source task sampled
   greedily with a (near-)optimal source policy.
4. `transfer(key, mapping, state, source_triplets, target, target_params)`: the mapped
   triplets, actions snapped to the target's action set, labelled with the target task's
   own `reward` and `terminated` functions (the mapping carries no rewards, paper section 7)
   -> target `Transitions`.
5. LSPI on those transitions (`rbmtransfer.rl.lspi`), with `prefix_masks` to solve several
   sample counts from one padded set without recompiling.

`algorithm1(...)` composes 1-5 for one seed and one mapping: one jittable function of the key
(vmap it over seeds, e.g. with `rbmtransfer.sweep.run`). It wraps the mapping in the transfer
guard (`rbmtransfer.guard.guarded_mapping`) unless asked not to (`guard=None`: the paper's
Algorithm 1 as it is). `transition_fidelity` is a diagnostic only (never used for
learning): how far each transferred `s'` lies from the target task's true dynamics applied to
the transferred `(s, a)`.

Controls (`rbmtransfer.jobs`) reuse these pieces: `shuffle_columns` builds the
"shuffled source" control.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple, Sequence

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _checks
from rbmtransfer import tasks as _tasks
from rbmtransfer.guard import GuardConfig, GuardedMapping, GuardLearner, guarded_mapping
from rbmtransfer.mapping import Mapping
from rbmtransfer.rl.lspi import lspi
from rbmtransfer.tasks import Task, Transitions, label

Array = jax.Array


def random_triplets(key: Array, task: Task, params, n: int, num_envs: int = 256) -> Array:
    """`n` random-action triplets `[s, action_value, s']` of a task (auto-reset episodes).

    Args:
        key: PRNG key.
        task: a `Task`.
        params: its params.
        n: number of triplets (static).
        num_envs: parallel environments (static; `tasks.random_transitions`).

    Returns:
        [n, 2 d + 1] float32, physical units.

    >>> task, params = _tasks.make("pendulum")
    >>> random_triplets(jax.random.key(0), task, params, 7).shape
    (7, 5)
    """
    return _tasks.to_triplets(_tasks.random_transitions(key, task, params, n, num_envs),
                              params)


def policy_transitions(key: Array, task: Task, params, policy: Callable[[Any, Array], Array],
                       policy_params: Any, n: int, num_envs: int = 100) -> Transitions:
    """`n` transitions of a task under a greedy policy (the paper's `D_S^*`), auto-reset.

    `num_envs` environments each run `ceil(n / num_envs)` steps from the task's reset
    distribution; the rows are then shuffled (so any prefix of the set is a random subset of
    all environments and times, not the start of a few episodes) and cut to `n`.

    Args:
        key: PRNG key.
        task: the (source) task.
        params: its params.
        policy: `policy(policy_params, obs [d]) -> [] int` action index, hashable (static).
        policy_params: its parameters (a pytree, traced), e.g. SARSA weights; or None.
        n: number of transitions (static).
        num_envs: parallel environments (static).

    Returns:
        `Transitions` with leading axis `n`.

    >>> task, params = _tasks.make("pendulum")
    >>> tr = policy_transitions(jax.random.key(0), task, params,
    ...                         lambda _, s: (s[0] + s[1] < 0).astype(jnp.int32), None, 50, 10)
    >>> tr.s_tm1.shape, tr.a_tm1.dtype
    ((50, 2), dtype('int32'))
    """
    k_roll, k_perm = jax.random.split(_checks.check_key("key", key))
    num_envs = min(num_envs, n)
    num_steps = -(-n // num_envs)
    tr, _ = _tasks.rollout(k_roll, task, params, policy, policy_params, num_envs, num_steps)
    flat = jax.tree.map(lambda x: x.reshape((num_envs * num_steps,) + x.shape[2:]), tr)
    order = jax.random.permutation(k_perm, num_envs * num_steps)[:n]
    return jax.tree.map(lambda x: x[order], flat)


def shuffle_rows(key: Array, transitions: Transitions) -> Transitions:
    """The same transitions in a random order (so prefixes are random subsets).

    >>> tr = Transitions(jnp.arange(4.)[:, None], jnp.arange(4), jnp.zeros(4),
    ...                  jnp.arange(4.)[:, None], jnp.zeros(4, bool), jnp.zeros(4, bool))
    >>> sorted(shuffle_rows(jax.random.key(0), tr).a_tm1.tolist())
    [0, 1, 2, 3]
    """
    key = _checks.check_key("key", key)
    n = transitions.a_tm1.shape[0]
    order = jax.random.permutation(key, n)
    return jax.tree.map(lambda x: x[order], transitions)


def shuffle_columns(key: Array, triplets: Array) -> Array:
    """Permutes every column independently across rows (the "shuffled source" control).

    Each dimension keeps its marginal distribution (the same values occur), but which `s`,
    `a` and `s'` values occur together is destroyed. A mapping whose output depends on the
    joint source content (the dynamics, the policy's choice of action in a state) must do
    worse on such input; a mapping that ignores its source layer does not notice. (Shuffling
    whole rows, or shuffling the source rows while the mapping is learnt, would change
    nothing: LSPI is order-invariant and parallel CD re-pairs samples randomly every epoch.)

    Args:
        key: PRNG key.
        triplets: [n, w] rows.

    Returns:
        [n, w] with column `j` a random permutation of `triplets[:, j]`.

    >>> x = jnp.arange(12.).reshape(4, 3)
    >>> y = shuffle_columns(jax.random.key(0), x)
    >>> bool(jnp.all(jnp.sort(y, axis=0) == x))
    True
    """
    key = _checks.check_key("key", key)
    chex.assert_rank(triplets, 2)
    n, w = triplets.shape
    keys = jax.random.split(key, w)
    cols = jax.vmap(lambda k, c: jax.random.permutation(k, c), in_axes=(0, 1), out_axes=1)
    return cols(keys, triplets)


def transfer(key: Array, mapping: Mapping, state: Any, source_triplets: Array, target: Task,
             target_params) -> Transitions:
    """Maps source triplets through a fitted mapping and labels them in the target task.

    Args:
        key: PRNG key, passed to `mapping.apply` as it is (the mapping checks it; its
          inference may be stochastic, e.g. Gibbs steps; a deterministic one may ignore it).
        mapping: a `Mapping`.
        state: the mapping's fitted state (`mapping.fit(...)`).
        source_triplets: [n, 2 d_s + 1] source triplets (physical units).
        target: the target task.
        target_params: its params.

    Returns:
        target `Transitions` [n] with actions in the target's action set.

    >>> from rbmtransfer.baselines import hand_coded_mapping
    >>> m = hand_coded_mapping()
    >>> cp, cpp = _tasks.make("cartpole")
    >>> st = m.fit(None, jnp.zeros((1, 5)), jnp.zeros((1, 9)))
    >>> transfer(None, m, st, jnp.array([[.1, 0., 10., .1, .5]]), cp, cpp).a_tm1.tolist()
    [0]
    """
    chex.assert_rank(source_triplets, 2)
    return label(mapping.apply(key, state, source_triplets), target, target_params)


def prefix_masks(n: int, sizes: Sequence[int]) -> Array:
    """Masks `[len(sizes), n]` selecting the first `sizes[i]` rows (nested sample sets).

    One padded set of `n` rows then serves every sample count with one compiled solver.

    >>> prefix_masks(4, (1, 3)).astype(int).tolist()
    [[1, 0, 0, 0], [1, 1, 1, 0]]
    """
    sizes = np.asarray(sizes, np.int32)
    if sizes.ndim != 1 or sizes.size == 0 or np.any(sizes < 1) or np.any(sizes > n):
        raise ValueError(f"sizes must be a non-empty list of counts in [1, {n}], got {sizes}")
    return jnp.arange(n)[None, :] < jnp.asarray(sizes)[:, None]


class Fidelity(NamedTuple):
    """How far transferred next states lie from the true target dynamics (a diagnostic).

    Attributes:
        rmse: [d] root-mean-square of `s'_transferred - dynamics(s, a)` per state dimension.
        step_rms: [d] the reference scale: root-mean-square of the true one-step change
          `s_t - s_tm1` per dimension in real random target transitions.
        normalised: [] mean over dimensions of `rmse / step_rms`: 0 is a perfect model of the
          target dynamics; 1 means errors as large as a typical real step.
    """
    rmse: Array
    step_rms: Array
    normalised: Array


def transition_fidelity(key: Array, transitions: Transitions, target: Task, target_params,
                        reference: Transitions, mask: Array | None = None) -> Fidelity:
    """Distance of the transferred `s'` from `target.dynamics(s, a)` (never used to learn).

    Args:
        key: PRNG key for the dynamics (deterministic tasks ignore it).
        transitions: transferred target `Transitions` [n].
        target: the target task.
        target_params: its params.
        reference: real target `Transitions` [m] (e.g. random ones) giving the scale.
        mask: optional [n] bool, rows to include.

    Returns:
        `Fidelity`.

    >>> cp, cpp = _tasks.make("cartpole")
    >>> real = _tasks.random_transitions(jax.random.key(0), cp, cpp, 64)
    >>> float(transition_fidelity(jax.random.key(1), real, cp, cpp, real).normalised) < 1e-5
    True
    """
    key = _checks.check_key("key", key)
    n, d = transitions.s_tm1.shape
    chex.assert_shape(transitions.s_t, (n, d))
    mask = jnp.ones((n,), bool) if mask is None else mask
    chex.assert_shape(mask, (n,))
    pred = jax.vmap(target.dynamics, in_axes=(0, 0, 0, None))(
        jax.random.split(key, n), transitions.s_tm1, transitions.a_tm1, target_params)
    w = mask.astype(jnp.float32)[:, None]
    rmse = jnp.sqrt(jnp.sum(w * (transitions.s_t - pred) ** 2, axis=0)
                    / jnp.maximum(jnp.sum(w), 1.0))
    step_rms = jnp.sqrt(jnp.mean((reference.s_t - reference.s_tm1) ** 2, axis=0))
    return Fidelity(rmse, step_rms, jnp.mean(rmse / step_rms))


class Algorithm1Result(NamedTuple):
    """What `algorithm1` returns for one seed.

    Attributes:
        mapping_state: the fitted mapping's state.
        transitions: the transferred target `Transitions` [n_transfer].
        lspi: `rbmtransfer.rl.lspi.LSPIResult` of LSPI on them.
        decision: the guard's `rbmtransfer.guard.GuardDecision` (None when unguarded).
    """
    mapping_state: Any
    transitions: Transitions
    lspi: Any
    decision: Any = None


def algorithm1(key: Array, source: Task, source_params=None, target: Task | None = None,
               target_params=None, mapping: Mapping | None = None,
               policy: Callable[[Any, Array], Array] | None = None, policy_params: Any = None,
               basis=None, lspi_config=None, *,
               n_source_random: int = 3000, n_target_random: int = 2000,
               n_transfer: int = 5000,
               guard: GuardConfig | None = GuardConfig()) -> Algorithm1Result:
    """Paper Algorithm 1 for one seed: one jittable function of `key` (vmap it over seeds).

    Random source/target triplets -> `mapping.fit` -> `n_transfer` source transitions under
    the greedy source `policy` -> `mapping.apply`, snap, label -> LSPI from zero weights.

    Guarded by default: `mapping` is wrapped in `guarded_mapping(mapping, target,
    target_params, GuardLearner(basis, lspi_config), guard)` (a mapping that is already a
    `GuardedMapping` is used as it is, with `guard=None` too), so the learner gets the
    transferred set only where the guard keeps it, else the target's random triplets or
    model episodes. The guard gets no `target_samples`: its "target_data" fallback is the
    `n_target_random` random target triplets the fit learns from (auto-reset episodes of
    `random_triplets`' environments).
    `guard=None` is the paper's unguarded Algorithm 1.

    Args:
        key: PRNG key.
        source, source_params: the source task.
        target, target_params: the target task. Or a `TaskPair` as `source` in place of
          the four (the rest then by keyword: `algorithm1(key, pair, mapping=..., ...)`).
        mapping: any `Mapping` (e.g. `rbmtransfer.rbm.rbm_mapping(ftrrbm, 80, 25)`).
        policy: near-optimal source policy `policy(policy_params, obs) -> [] int` (static).
        policy_params: its parameters (traced; e.g. weights learnt by SARSA in the same
          trace), or None.
        basis: target state basis (`rbmtransfer.rl.basis.Basis`).
        lspi_config: `rbmtransfer.rl.lspi.LSPIConfig`.
        n_source_random, n_target_random: random triplets the mapping learns from (static).
        n_transfer: transferred samples (static).
        guard: `rbmtransfer.guard.GuardConfig` of the guard (static), or None: no guard.

    Returns:
        `Algorithm1Result` (`decision`: the guard's, None when unguarded).

    >>> from rbmtransfer.baselines import hand_coded_mapping
    >>> from rbmtransfer.rl.basis import cartpole_basis
    >>> from rbmtransfer.rl.lspi import LSPIConfig
    >>> ip, ipp = _tasks.make("pendulum")
    >>> cp, cpp = _tasks.make("cartpole")
    >>> run = jax.jit(lambda k: algorithm1(
    ...     k, ip, ipp, cp, cpp, hand_coded_mapping(), lambda _, s: (s[0] + .3 * s[1] < 0) * 1,
    ...     None, cartpole_basis(), LSPIConfig(gamma=0.95), n_source_random=50,
    ...     n_target_random=80, n_transfer=200))
    >>> res = run(jax.random.key(0))
    >>> res.transitions.s_t.shape, res.lspi.weights.shape, res.decision.choice.shape
    ((200, 4), (246,), ())
    """
    source, source_params, target, target_params = _tasks.pair_of(
        "algorithm1", source, source_params, target, target_params)
    for n, v in (("mapping", mapping), ("policy", policy), ("basis", basis),
                 ("lspi_config", lspi_config)):
        if v is None:
            raise ValueError(f"algorithm1 needs {n}")
    key = _checks.check_key("key", key)
    if guard is not None:
        if not isinstance(guard, GuardConfig):
            raise ValueError(f"guard must be a GuardConfig or None (unguarded), got "
                             f"{type(guard).__name__}")
        if not isinstance(mapping, GuardedMapping):
            mapping = guarded_mapping(mapping, target, target_params,
                                      GuardLearner(basis, lspi_config), guard)
    k_s, k_t, k_fit, k_pol, k_map = jax.random.split(key, 5)
    src = random_triplets(k_s, source, source_params, n_source_random)
    tgt = random_triplets(k_t, target, target_params, n_target_random)
    state = mapping.fit(k_fit, src, tgt)
    greedy = policy_transitions(k_pol, source, source_params, policy, policy_params,
                                n_transfer)
    src_greedy = _tasks.to_triplets(greedy, source_params)
    decision, decide = None, getattr(mapping, "decide", None)
    if callable(decide):
        # A guarded mapping's apply is its decide's set: decide once, keep the decision.
        kept, decision = decide(k_map, state, src_greedy)
        mapped = label(kept, target, target_params)
    else:
        mapped = transfer(k_map, mapping, state, src_greedy, target, target_params)
    num_actions = int(np.shape(target_params.action_values)[0])
    return Algorithm1Result(state, mapped, lspi(mapped, basis, num_actions, lspi_config),
                            decision)
