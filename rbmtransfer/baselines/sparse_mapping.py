"""The sparse-coded inter-task mapping baseline (Bou Ammar, Taylor, Tuyls, Driessens, Weiss,
"Reinforcement learning transfer via sparse coding", AAMAS 2012).

RECONSTRUCTED from the paper's published description, not from its code or full text (neither
is available here): the AAMAS 2012 abstract ("sparse coding, sparse projection learning and
sparse Gaussian processes"), its EUMAS 2011 companion's abstract ("sparse pseudo-input Gaussian
processes") and the ECML 2013 paper's summary ("we relied on a Euclidean distance correlation
between source task and target task triplets"). The steps:

1. Standardise source triplets `[m, ns]` and target triplets `[n, nt]` (scalers kept in the
   state; outputs are returned in target physical units).
2. Learn a target dictionary of `n_atoms` atoms by L1 sparse coding (FISTA codes, least-squares
   dictionary update, atoms renormalised after every update; `sparse_coding.py`).
3. Sparse projection, the variant chosen here: learn a SOURCE dictionary with the same number of
   atoms on the source triplets, code each task's triplets with its own dictionary, and put both
   code spaces in a canonical atom order so that code coordinate `j` means the same thing in
   both: atoms sorted by decreasing usage (mean absolute code over that task's triplets), each
   atom's sign flipped so that its mean code is non-negative (`align="usage"`, the default;
   `align="none"` keeps the learnt order). Why: the two tasks have different dimensions, so the
   codes can only be compared coordinate by coordinate, and two independently learnt
   dictionaries have an arbitrary atom order and sign; without some canonical order the pairing
   of step 4 is a random permutation of the coordinates. A projection learnt into the target's
   codes would need paired data that the setting does not have. Ordering by usage is a
   heuristic: it is exactly the "Euclidean distance correlation" whose weakness on dissimilar
   tasks the 2013 paper points to, and it is the least defensible part of this reconstruction.
4. Pair every source triplet with the target triplet whose (aligned) code is nearest in
   Euclidean distance (`nearest_code_pairs`).
5. Fit one sparse pseudo-input (FITC) Gaussian process per target dimension from standardised
   source triplets to their paired standardised target triplets (`sparse_gp.py`); its
   predictive mean is the mapping.

Step 6 (snapping actions, labelling rewards and terminations with the target task) is the
transfer pipeline's job, as for FTrRBM: `apply` returns raw target triplets.
"""
from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _runtime
from rbmtransfer._checks import check_array, check_key, check_positive
from rbmtransfer._config import (
    check_given,
    count,
    field,
    flag,
    one_of,
    positive,
    positive_int,
    record,
)
from rbmtransfer.baselines.sparse_coding import learn_dictionary, sparse_codes
from rbmtransfer.baselines.sparse_gp import GPState, fit_sparse_gp, predict
from rbmtransfer.mapping import Mapping
from rbmtransfer.rbm import standardise

__all__ = ["SparseMappingConfig", "SparseMappingState", "sparse_coded_mapping",
           "nearest_code_pairs", "align_atoms"]

_ALIGN = ("usage", "none")
_APPROXIMATIONS = ("fitc", "dtc")


@record
class SparseMappingConfig:
    """Static settings of the sparse-coded mapping (hashable: one compile per config).

    Attributes:
        n_atoms: atoms of both dictionaries (the shared code size).
        lam: L1 weight of the codes (on standardised triplets).
        n_dict_iter: coding/dictionary-update alternations.
        n_code_iter: FISTA iterations per coding.
        n_inducing: inducing inputs of the sparse GP (at most the number of source triplets).
        n_gp_steps: Adam steps on the GP marginal likelihood (0: median heuristic only).
        gp_learning_rate: their learning rate.
        n_gp_opt: random subset of pairs the GP hyperparameters are fitted on.
        optimise_inducing: optimise the inducing inputs too (SPGP) or keep a random subset.
        approximation: "fitc" (SPGP) or "dtc".
        align: "usage" (canonical atom order, default) or "none".
        chunk_size: source rows per chunk in the nearest-code search.
    """
    n_atoms: int = field(16, positive_int, static=True, convert=int)
    lam: float = field(0.1, positive, static=True, convert=float)
    n_dict_iter: int = field(30, positive_int, static=True, convert=int)
    n_code_iter: int = field(50, positive_int, static=True, convert=int)
    n_inducing: int = field(32, positive_int, static=True, convert=int)
    n_gp_steps: int = field(30, count, static=True, convert=int)
    gp_learning_rate: float = field(0.05, positive, static=True, convert=float)
    n_gp_opt: int = field(500, positive_int, static=True, convert=int)
    optimise_inducing: bool = field(True, flag, static=True, convert=bool)
    approximation: str = field("fitc", one_of(*_APPROXIMATIONS), static=True)
    align: str = field("usage", one_of(*_ALIGN), static=True)
    chunk_size: int = field(1024, positive_int, static=True, convert=int)


class SparseMappingState(NamedTuple):
    """A fitted sparse-coded mapping."""
    source_mean: chex.Array          # [ns]
    source_std: chex.Array           # [ns]
    target_mean: chex.Array          # [nt]
    target_std: chex.Array           # [nt]
    source_dictionary: chex.Array    # [k, ns]  aligned atom order
    target_dictionary: chex.Array    # [k, nt]  aligned atom order
    pairs: chex.Array                # [m] int32, target index paired with each source triplet
    gp: GPState                      # standardised source -> standardised target


def nearest_code_pairs(source_codes: chex.Array, target_codes: chex.Array,
                       chunk_size: int = 1024) -> chex.Array:
    """Index of the target code nearest (Euclidean) to each source code.

    Source rows are processed in chunks of `chunk_size` so memory stays `O(chunk_size * n)`;
    squared distances are formed as `|a|^2 - 2 a.b + |b|^2`. Ties go to the lowest index.

    Args:
        source_codes: `[m, k]`.
        target_codes: `[n, k]`.
        chunk_size: source rows per chunk (static).

    Returns:
        `[m]` int32 indices into `target_codes`.

    >>> nearest_code_pairs(jnp.array([[0.0, 1.0], [5.0, 5.0]]),
    ...                    jnp.array([[4.0, 6.0], [0.0, 0.9]])).tolist()
    [1, 0]
    """
    check_array("source_codes", source_codes, ndim=2, min_len=1, finite=False)
    check_array("target_codes", target_codes, shape=(None, source_codes.shape[1]), min_len=1,
                finite=False)
    check_positive("chunk_size", chunk_size, integer=True)
    m, k = source_codes.shape
    chunk = max(1, min(chunk_size, m))
    n_chunks = -(-m // chunk)
    padded = jnp.zeros((n_chunks * chunk, k), source_codes.dtype).at[:m].set(source_codes)
    t_sq = jnp.sum(target_codes * target_codes, 1)                         # [n]

    def one_chunk(a):
        # |a|^2 is constant per row, so it does not change the argmin.
        d = t_sq[None, :] - 2.0 * a @ target_codes.T                       # [chunk, n]
        return jnp.argmin(d, axis=1).astype(jnp.int32)

    idx = jax.lax.map(one_chunk, padded.reshape(n_chunks, chunk, k))
    return idx.reshape(-1)[:m]


def align_atoms(dictionary: chex.Array, codes: chex.Array):
    """Puts atoms in canonical order: by decreasing usage, each signed to a non-negative mean code.

    Args:
        dictionary: `[k, d]` atoms as rows.
        codes: `[n, k]` the codes of a task's triplets under `dictionary`.

    Returns:
        `(dictionary [k, d], codes [n, k])` permuted and sign-flipped consistently, so that
        `codes @ dictionary` is unchanged.

    >>> codes = jnp.array([[0.5, -2.0], [0.0, -1.0]])
    >>> d, c = align_atoms(jnp.eye(2), codes)
    >>> c.tolist()
    [[2.0, 0.5], [1.0, 0.0]]
    >>> bool(jnp.allclose(c @ d, codes @ jnp.eye(2)))
    True
    """
    check_array("dictionary", dictionary, ndim=2, finite=False)
    check_array("codes", codes, shape=(None, dictionary.shape[0]), finite=False)
    sign = jnp.where(jnp.mean(codes, 0) < 0, -1.0, 1.0).astype(codes.dtype)   # [k]
    order = jnp.argsort(-jnp.mean(jnp.abs(codes), 0), stable=True)           # [k]
    return (dictionary * sign[:, None])[order], (codes * sign[None, :])[:, order]


def _codes(config: SparseMappingConfig, key, x):
    dictionary = learn_dictionary(key, x, config.n_atoms, config.lam, config.n_dict_iter,
                                  config.n_code_iter)
    codes = jax.vmap(sparse_codes, in_axes=(None, 0, None, None))(
        dictionary, x, config.lam, config.n_code_iter)
    if config.align == "usage":
        dictionary, codes = align_atoms(dictionary, codes)
    return dictionary, codes


def _fit(config: SparseMappingConfig, key, source, target) -> SparseMappingState:
    chex.assert_rank([source, target], [2, 2])
    k_src, k_tgt, k_gp = jax.random.split(key, 3)
    # A column with std at most 1e-6 (constant up to round-off, e.g. a single action value)
    # is left unscaled rather than divided by almost zero.
    s_scaler = standardise.fit(source, min_std=1e-6)
    t_scaler = standardise.fit(target, min_std=1e-6)
    s, t = standardise.transform(s_scaler, source), standardise.transform(t_scaler, target)
    t_dict, t_codes = _codes(config, k_tgt, t)
    s_dict, s_codes = _codes(config, k_src, s)
    pairs = nearest_code_pairs(s_codes, t_codes, config.chunk_size)
    gp = fit_sparse_gp(k_gp, s, t[pairs], config.n_inducing, config.n_gp_steps,
                       config.gp_learning_rate, config.n_gp_opt, config.optimise_inducing,
                       config.approximation)
    return SparseMappingState(s_scaler.mean, s_scaler.scale, t_scaler.mean, t_scaler.scale,
                              s_dict, t_dict, pairs, gp)


def _apply(state: SparseMappingState, source):
    s = standardise.transform(standardise.Standardiser(state.source_mean, state.source_std),
                              source)
    t = jax.vmap(predict, in_axes=(None, 0))(state.gp, s)
    return standardise.inverse(standardise.Standardiser(state.target_mean, state.target_std), t)


_fit_jit = _runtime.jit(_fit, static_argnums=0)
_apply_jit = _runtime.jit(_apply)


def sparse_coded_mapping(config: SparseMappingConfig | None = None, **settings) -> Mapping:
    """The sparse-coded inter-task mapping (AAMAS 2012, reconstructed; see the module doc).

    Args:
        config: `SparseMappingConfig` (default `SparseMappingConfig()`).
        **settings: its fields as keywords instead (`n_atoms=4, n_inducing=8`; the errors
          then name the bare keyword).

    The defaults are sized for the paper's problem (3000 source x 5, 1000 target x 9): one fit
    takes about 1.2-2.8 s of CPU time on the shared 2-core development machine after a compile
    of about 10 s CPU (measured with other jobs running; the GP's hyperparameter fit dominates
    both, the dictionaries take about 0.2 s).

    Returns:
        A `Mapping` whose `fit(key, source [m, ns], target [n, nt]) -> SparseMappingState`
        and `apply(key, state, source [p, ns]) -> [p, nt]` (target physical units; the key is
        unused, the GP mean is deterministic). Both check their arguments on the host (shape
        checks only under a trace, so they also work inside the caller's `jit`/`vmap`) and
        call a jitted core that is compiled once per settings and shapes.

    >>> mapping = sparse_coded_mapping(SparseMappingConfig(n_atoms=4, n_inducing=8,
    ...                                                    n_dict_iter=2, n_gp_steps=0))
    >>> src = jax.random.normal(jax.random.key(0), (40, 5))
    >>> tgt = jax.random.normal(jax.random.key(1), (30, 9))
    >>> state = mapping.fit(jax.random.key(2), src, tgt)
    >>> mapping.apply(jax.random.key(3), state, src[:3]).shape
    (3, 9)
    """
    config = check_given(config, SparseMappingConfig, settings, "config", "sparse_coded_mapping")

    def fit(key, source, target) -> SparseMappingState:
        key = check_key("key", key)  # before the jit: one compile for both key kinds
        source = check_array("source", source, ndim=2, min_len=config.n_inducing)
        target = check_array("target", target, ndim=2, min_len=1)
        return _fit_jit(config, key, jnp.asarray(source, jnp.float32),
                        jnp.asarray(target, jnp.float32))

    def apply(key, state: SparseMappingState, source) -> chex.Array:
        del key  # the GP predictive mean is deterministic
        if not isinstance(state, SparseMappingState):
            raise ValueError(f"state must be the SparseMappingState returned by fit, got "
                             f"{type(state).__name__}")
        ns = state.source_mean.shape[-1]
        source = check_array("source", source, ndim=2, shape=(None, ns))
        return _apply_jit(state, jnp.asarray(source, jnp.float32))

    return Mapping("sparse-coding", fit, apply)
