"""LSTDQ/LSPI: agreement with a float64 NumPy reference, terminals, masks, a chain MDP."""
import functools
import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol
from bad_input import CP_BASIS, LSPI, fails, trans, transitions_case
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from rbmtransfer import rl
from rbmtransfer.bench.lspi import numpy_lstdq, numpy_rbf_features
from rbmtransfer.rl.basis import grid_centres, rbf_basis
from rbmtransfer.rl.lspi import LSPIConfig, _segment_outer_sum, lspi, lstdq
from rbmtransfer.rl.policy import greedy_action
from rbmtransfer.tasks import Transitions

# The module (rbmtransfer.rl re-exports the function lspi under the same name).
lspi_module = importlib.import_module("rbmtransfer.rl.lspi")

NUM_ACTIONS = 3
CENTRES = grid_centres([[-1.0, 1.0], [-1.0, 1.0]])
SIGMA2 = 1.0


def _problem(seed, n=300, dtype=np.float32):
    rng = np.random.default_rng(seed)
    tr = Transitions(
        s_tm1=rng.uniform(-1.5, 1.5, (n, 2)).astype(dtype),
        a_tm1=rng.integers(0, NUM_ACTIONS, n).astype(np.int32),
        r_t=rng.normal(size=n).astype(dtype),
        s_t=rng.uniform(-1.5, 1.5, (n, 2)).astype(dtype),
        terminated_t=rng.uniform(size=n) < 0.2,
        truncated_t=np.zeros(n, bool))
    w_pi = rng.normal(size=NUM_ACTIONS * (len(CENTRES) + 1)).astype(dtype)
    return tr, w_pi


def _numpy(tr, mask, w_pi, gamma, ridge):
    x0 = numpy_rbf_features(tr.s_tm1, CENTRES, SIGMA2)
    x1 = numpy_rbf_features(tr.s_t, CENTRES, SIGMA2)
    return numpy_lstdq(x0, tr.a_tm1, tr.r_t, x1, tr.terminated_t, mask, w_pi, NUM_ACTIONS,
                       gamma, ridge)


def _jax_lstdq(tr, mask, w_pi, gamma, ridge, solver="qr"):
    basis = rbf_basis(CENTRES, SIGMA2)
    fn = jax.jit(functools.partial(lstdq, basis=basis, num_actions=NUM_ACTIONS, gamma=gamma,
                                   ridge=ridge, solver=solver))
    return np.asarray(fn(jax.tree.map(jnp.asarray, tr), jnp.asarray(mask), jnp.asarray(w_pi)))


@pytest.mark.parametrize("solver", ["qr", "cholesky"])
def test_lstdq_matches_numpy_float64(solver):
    with jax.enable_x64(True):
        tr, w_pi = _problem(0, dtype=np.float64)
        mask = np.ones(len(tr.a_tm1), bool)
        got = _jax_lstdq(tr, mask, w_pi, 0.9, 1e-3, solver)
        assert got.dtype == np.float64
    want = _numpy(tr, mask, w_pi, 0.9, 1e-3)
    # float64 against float64 NumPy: 300-row sums and a 30-unknown solve round 2**29 times
    # finer than one float32 rounding, so within the policy's least tolerance (MIN_TERMS).
    tol.same_math(got, want, terms=1)


@pytest.mark.parametrize("solver,tol", [("qr", 1e-5), ("cholesky", 1e-4)])
def test_lstdq_float32_close_to_float64_reference(solver, tol):
    tr, w_pi = _problem(1)
    mask = np.ones(len(tr.a_tm1), bool)
    got = _jax_lstdq(tr, mask, w_pi, 0.9, 1e-3, solver)
    want = _numpy(tr, mask, w_pi, 0.9, 1e-3)
    # float32: relative error ~ eps * cond(Phi) (QR) or eps * cond(Phi)^2 (Cholesky).
    assert np.linalg.norm(got - want) / np.linalg.norm(want) < tol


def test_terminal_transitions_do_not_bootstrap():
    tr, w_pi = _problem(2)
    mask = np.ones(len(tr.a_tm1), bool)
    base = _jax_lstdq(tr, mask, w_pi, 0.9, 1e-3)
    # Moving the next state of terminal rows changes nothing ...
    moved = tr._replace(s_t=np.where(tr.terminated_t[:, None], tr.s_t + 0.7, tr.s_t))
    # The same program: the terminal rows' next-state features are zeroed before any sum
    # and any greedy choice, so no value that reaches the solve differs.
    tol.same_program(_jax_lstdq(moved, mask, w_pi, 0.9, 1e-3), base)
    # ... while truncation alone does not stop bootstrapping.
    trunc = moved._replace(truncated_t=tr.terminated_t, terminated_t=np.zeros_like(mask))
    assert np.abs(_jax_lstdq(trunc, mask, w_pi, 0.9, 1e-3) - base).max() > 1e-2


def test_masked_samples_change_nothing():
    tr, w_pi = _problem(3, n=200)
    junk, _ = _problem(4, n=100)
    both = jax.tree.map(lambda a, b: np.concatenate([a, b]), tr, junk)
    mask = np.concatenate([np.ones(200, bool), np.zeros(100, bool)])
    got = _jax_lstdq(both, mask, w_pi, 0.9, 1e-3)
    want = _jax_lstdq(tr, np.ones(200, bool), w_pi, 0.9, 1e-3)
    # Two programs (300 rows, 100 masked, against 200): a QR over the 300 rows, then a solve
    # of 3 x 10 unknowns.
    tol.same_math(got, want, terms=300 + 30)


@pytest.mark.parametrize("chunk", [4, 7, 64])
def test_segment_outer_sum_matches_dense(chunk):
    rng = np.random.default_rng(5)
    keys = rng.integers(0, 5, 50)          # 4 = dropped
    x, y = rng.normal(size=(50, 3)), rng.normal(size=(50, 2))
    got = _segment_outer_sum(jnp.asarray(keys), jnp.asarray(x, jnp.float32),
                             jnp.asarray(y, jnp.float32), 4, chunk)
    want = np.stack([(x[keys == q].T @ y[keys == q]) for q in range(4)])
    # float32 chunks against float64 NumPy: each entry sums one segment's rows (at most
    # `rows`), each cast to float32 and multiplied (2 roundings); the sums cancel, so the
    # scale is the sum of the products' magnitudes.
    rows = int(np.bincount(keys[keys < 4]).max())
    mags = np.stack([np.abs(x[keys == q]).T @ np.abs(y[keys == q]) for q in range(4)])
    tol.same_math(got, want, terms=rows + 2, scale=float(mags.max()))


def _chain(seed, n_per_pair=60):
    """L&P's 4-state chain: actions L/R move as intended w.p. 0.9; reward 1 in states 1, 2."""
    rng = np.random.default_rng(seed)
    s = np.repeat(np.arange(4), 2 * n_per_pair)
    a = np.tile(np.repeat([0, 1], n_per_pair), 4)
    move = np.where(a == 1, 1, -1) * np.where(rng.uniform(size=s.size) < 0.9, 1, -1)
    s_next = np.clip(s + move, 0, 3)
    r = np.isin(s, [1, 2]).astype(np.float32)
    tr = Transitions(s[:, None].astype(np.float32), a.astype(np.int32), r,
                     s_next[:, None].astype(np.float32), np.zeros(s.size, bool),
                     np.zeros(s.size, bool))
    return tr


def _chain_optimal_policy(gamma):
    p = np.zeros((2, 4, 4))
    for s in range(4):
        for a, d in ((0, -1), (1, 1)):
            p[a, s, np.clip(s + d, 0, 3)] += 0.9
            p[a, s, np.clip(s - d, 0, 3)] += 0.1
    r = np.isin(np.arange(4), [1, 2]).astype(float)
    q = np.zeros((2, 4))
    for _ in range(2000):
        q = r[None] + gamma * p @ q.max(0)
    return q.argmax(0)


def test_lspi_finds_optimal_chain_policy():
    gamma = 0.9
    basis = rbf_basis(np.arange(4, dtype=np.float32)[:, None], 0.02, constant=False)  # ~tabular
    tr = jax.tree.map(jnp.asarray, _chain(0))
    res = jax.jit(lambda t: lspi(t, basis, 2, LSPIConfig(gamma=gamma)))(tr)
    policy = [int(greedy_action(res.weights, basis, 2, jnp.array([float(s)]))) for s in range(4)]
    assert policy == _chain_optimal_policy(gamma).tolist() == [1, 1, 0, 0]
    assert bool(res.converged) and 1 <= int(res.iterations) < 20
    deltas = np.asarray(res.weight_deltas)
    assert np.isfinite(deltas[:int(res.iterations)]).all()
    assert np.isnan(deltas[int(res.iterations):]).all()


def test_lspi_vmaps_over_sample_sets_and_masks():
    basis = rbf_basis(np.arange(4, dtype=np.float32)[:, None], 0.02, constant=False)
    sets = [_chain(seed) for seed in range(3)]
    batched = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *sets)
    n = batched.a_tm1.shape[1]
    masks = jnp.stack([jnp.arange(n) < m for m in (n, n, n // 2)])
    cfg = LSPIConfig(gamma=0.9)
    res = jax.jit(jax.vmap(lambda t, m: lspi(t, basis, 2, cfg, mask=m)))(batched, masks)
    single = lspi(jax.tree.map(jnp.asarray, sets[2]), basis, 2, cfg, mask=masks[2])
    assert res.weights.shape == (3, 8)
    # vmapped against one set: two programs. The last solve depends on the earlier ones
    # only through their greedy choices (the same here: their convergence deltas end in an
    # exact 0, the policy unchanged), so the weights round as one LSTDQ solve: sums over
    # the 480 rows, then an 8-unknown solve.
    tol.same_math(res.weights[2], single.weights, terms=480 + 8)
    assert int(res.iterations[2]) == int(single.iterations)


# Bad input: refused early and by name, before any compile (tests/bad_input.py).

@pytest.mark.parametrize("kwargs, match", [
    ({"transitions": trans(d=3)}, r"^basis\.features does not accept a state of dimension 3"),
    ({"transitions": trans(n=0)}, r"^transitions\.s_tm1 must hold at least 1 rows"),
    ({"transitions": trans(r_t=np.zeros(3))}, r"^transitions\.r_t must have shape \(4\)"),
    ({"transitions": trans(a_tm1=np.array([0, 1, 2, 3]))},
     r"^transitions\.a_tm1 must lie in \[0, 3\)"),
    ({"transitions": trans(s_t=np.full((4, 4), np.nan))}, r"^transitions\.s_t must be finite"),
    ({"transitions": trans(r_t=np.array([0, np.inf, 0, 0]))}, r"^transitions\.r_t must be finite"),
    ({"mask": np.ones(3, bool)}, r"^mask must have shape \(4\)"),
    ({"num_actions": 0}, r"^num_actions must be positive"),
    ({"num_actions": 2.0}, r"^num_actions must be a positive integer"),
    ({"basis": lambda s: s}, r"^basis must be a Basis"),
    ({"basis": rl.Basis(5, CP_BASIS.features)}, r"basis\.num_features is 5"),
    ({"init_weights": np.zeros(5)}, r"^init_weights must have shape \(246\)"),
    ({"config": LSPI._replace(gamma=-0.1)}, r"^config\.gamma must be in \[0, 1\]"),
    ({"config": LSPI._replace(gamma=1.5)}, r"^config\.gamma must be in \[0, 1\]"),
    ({"config": LSPI._replace(gamma=float("nan"))}, r"^config\.gamma must be in \[0, 1\]"),
    ({"config": LSPI._replace(ridge=-1e-3)}, r"^config\.ridge must be >= 0"),
    ({"config": LSPI._replace(max_iterations=0)}, r"^config\.max_iterations must be positive"),
    ({"config": LSPI._replace(epsilon=-1.0)}, r"^config\.epsilon must be >= 0"),
    ({"config": LSPI._replace(chunk=0)}, r"^config\.chunk must be positive"),
    ({"config": LSPI._replace(solver="lu")}, r"^unknown config\.solver 'lu'"),
    ({"config": {"gamma": 0.9}}, r"^config must be an LSPIConfig"),
])
def test_lspi_bad_input(kwargs, match):
    args = dict(transitions=trans(), basis=CP_BASIS, num_actions=3, config=LSPI)
    args.update(kwargs)
    fails(match, rl.lspi, **args)


def test_lspi_ignores_actions_of_masked_out_rows():
    # Padding rows are never used, so their action index is not checked; shapes still are.
    tr = trans(a_tm1=np.array([0, 1, 2, 9]))
    mask = np.array([True, True, True, False])
    jax.eval_shape(lambda: rl.lspi(tr, CP_BASIS, 3, LSPI, mask=mask))  # traces, no compile
    fails(r"a_tm1 must lie", rl.lspi, tr, CP_BASIS, 3, LSPI, mask=np.ones(4, bool))


def test_lspi_under_trace_checks_shapes_only():
    nan_tr = trans(s_tm1=np.full((4, 4), np.nan), a_tm1=np.array([0, 1, 2, 5]))
    spec = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), nan_tr)
    out = jax.eval_shape(lambda tr: rl.lspi(tr, CP_BASIS, 3, LSPI), spec)
    assert out.weights.shape == (246,)
    bad = spec._replace(s_t=jax.ShapeDtypeStruct((4, 3), np.float32))
    fails(r"transitions\.s_t must have shape \(4, 4\)", jax.eval_shape,
          lambda tr: rl.lspi(tr, CP_BASIS, 3, LSPI), bad)


@pytest.mark.parametrize("kwargs, match", [
    ({"weights_policy": np.zeros(245)}, r"^weights_policy must have shape \(246\)"),
    ({"gamma": -1.0}, r"^gamma must be in \[0, 1\]"), ({"ridge": -1.0}, r"^ridge must be >= 0"),
    ({"mask": None}, r"^mask must be"), ({"solver": "svd"}, r"^unknown solver 'svd'"),
    ({"chunk": -1}, r"^chunk must be positive"),
])
def test_lstdq_bad_input(kwargs, match):
    args = dict(transitions=trans(), mask=np.ones(4, bool), weights_policy=np.zeros(246),
                basis=CP_BASIS, num_actions=3, gamma=0.9)
    args.update(kwargs)
    fails(match, rl.lstdq, **args)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(transitions_case(), st.integers(1, 4))
def test_property_transition_shapes(case, num_actions):
    # The valid shapes' case is tasks/test_triplets.py's (LSPI is not traced per shape here).
    tr, d, bad = case
    assume(bad is not None)
    alternatives = "|".join(rf"transitions\.{f} " for f in bad)
    basis = rl.rbf_basis(np.zeros((1, d)), 1.0)
    fails(alternatives + r"|basis\.features", rl.lspi, tr, basis, num_actions, LSPI)


def test_rows_first_only_for_wide_bases_with_few_rows():
    # The 626-feature learners on the matrix's 2000 rows; Cart-Pole's 82 on its 5000; MC3D's
    # online buffer of 12000 rows and its largest validation budget.
    assert lspi_module._rows_first(2000, 5, 626)
    assert lspi_module._rows_first(2000, 3, 626)
    assert not lspi_module._rows_first(5000, 3, 82)
    assert not lspi_module._rows_first(12_000, 5, 626)
    assert not lspi_module._rows_first(50_000, 5, 626)


def test_rows_first_lstdq_matches_numpy_float64(monkeypatch):
    # A basis "wide" at any width, and fewer rows than weights: the rows-first product.
    monkeypatch.setattr(lspi_module, "_WIDE", 1)
    with jax.enable_x64(True):
        tr, w_pi = _problem(2, n=12, dtype=np.float64)
        mask = np.ones(len(tr.a_tm1), bool)
        assert lspi_module._rows_first(12, NUM_ACTIONS, len(CENTRES) + 1)
        got = _jax_lstdq(tr, mask, w_pi, 0.9, 1e-3, "cholesky")
    want = _numpy(tr, mask, w_pi, 0.9, 1e-3)
    # float64 against float64 NumPy, as test_lstdq_matches_numpy_float64 (MIN_TERMS).
    tol.same_math(got, want, terms=1)


def test_rows_first_lspi_equals_the_blocks_in_float64(monkeypatch):
    # The whole loop (prepare once, then every iteration's solve) in both orders: float64, so
    # each iteration's greedy choices agree far beyond the orders' rounding.
    basis = rbf_basis(CENTRES, SIGMA2)
    config = LSPIConfig(gamma=0.9, ridge=1e-3, max_iterations=4, epsilon=0.0)
    with jax.enable_x64(True):
        tr, _ = _problem(3, n=14, dtype=np.float64)
        tr = jax.tree.map(jnp.asarray, tr)
        solve = lambda: jax.jit(lambda t: lspi(t, basis, NUM_ACTIONS, config))(tr)
        blocks = solve()
        monkeypatch.setattr(lspi_module, "_WIDE", 1)
        assert lspi_module._rows_first(14, NUM_ACTIONS, basis.num_features)
        rows = solve()
    assert int(rows.iterations) == int(blocks.iterations) == 4
    tol.same_math(rows.weights, blocks.weights, terms=1)
