"""The suite's one tolerance policy: how closely two results must agree, by kind of comparison.

Every comparison of numbers in `tests/` goes through one of these functions
(`tests/test_tolerance.py` checks that no test calls NumPy's, JAX's, chex's or pytest's
comparisons itself). Pick the function by what the two sides are:

- `same_program`: the same program run twice on the same inputs (the same key twice, a
  resume against a run straight through, a cache hit, a save and a load). XLA compiles a
  program to the same instructions on one machine, so the results are equal bit for bit.
- `exact`: values no float rounding touches (integers, booleans, shapes, data that was only
  copied, gathered or permuted, numbers written in the test). Equal bit for bit anywhere.
- `same_math`: two programs that compute the same thing (jit against eager, a fit against its
  core, 1 device against 2, vmap against a loop, the library against a NumPy reference).
  Their float32 roundings differ with the order of the sums, the fusions and the CPU's
  kernels, so they agree to a tolerance derived from float32 rounding (below).
- `same_choice`: a discrete outcome chosen by comparing float scores (chosen slots, signs,
  actions, verdicts). Exact, and only where the margin between the winner's score and the
  runner-up's exceeds the rounding of those scores: the margin is asserted first.
- `within`: an estimate against the truth it estimates (a recovered scale, a fitted
  parameter). The tolerance is the method's accuracy, which the caller states; it must be
  far above rounding, or it would be a `same_math` in disguise.
- `differ`: two results that must not agree (other keys, other pairings): some element
  differs by more than the rounding `same_math` allows.

The rounding bound. Summing `n` float32 terms in any order is within (n - 1) u sum|x_i| of the
exact sum (u = 2**-24, Higham's gamma_n), so two programs that sum in different orders differ
by at most 2 n u = n * EPS32 times the sum of the magnitudes. `terms` is that n: the number of
float32 roundings that feed each compared value along its longest chain (a reduction's size,
times the chained steps or sweeps that reuse it). `rtol = terms * EPS32`, and, since a signed
sum's error scales with its terms' magnitudes rather than with its value, `atol = rtol * scale`
with `scale` the magnitude of the terms (by default the largest |expected|). An elementwise
op (exp, tanh, a division) rounds a few times, so `terms` is at least `MIN_TERMS`.
"""
from __future__ import annotations

import jax
import numpy as np

EPS32 = float(np.finfo(np.float32).eps)  # 2**-23 = 2u: one rounding on each side
# exp, log and tanh are correctly rounded to a few ulp, and XLA's fast-math approximations of
# them (the perturbed run of `make test-rounding`) to about 8.
MIN_TERMS = 8
# A `within` tolerance below this is a rounding tolerance: use `same_math`.
MIN_METHOD_RTOL = 1e-4


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _pairs(actual, expected):
    a, e = _leaves(actual), _leaves(expected)
    assert len(a) == len(e), f"the trees hold {len(a)} and {len(e)} leaves"
    return zip(a, e)


def _equal(actual, expected, what: str):
    for a, e in _pairs(actual, expected):
        np.testing.assert_array_equal(a, e, err_msg=what, strict=False)


def same_program(actual, expected):
    """The same program twice: bit for bit (pytrees, arrays or scalars; NaNs equal)."""
    _equal(actual, expected, "the same program twice must agree bit for bit")


def exact(actual, expected):
    """Values no float rounding touched: bit for bit (pytrees, arrays or scalars)."""
    _equal(actual, expected, "values that no rounding touches must be equal")


def rounding_rtol(terms: int) -> float:
    """The relative tolerance of two float32 programs summing `terms` terms: terms * EPS32."""
    assert terms >= 1, f"terms must be a positive count, got {terms}"
    return max(int(terms), MIN_TERMS) * EPS32


def _rounding_atol(expected, terms: int, scale: float | None) -> float:
    if scale is None:
        mags = [float(np.max(np.abs(e))) for e in _leaves(expected) if np.size(e)]
        scale = max([m for m in mags if np.isfinite(m)], default=0.0)
    return rounding_rtol(terms) * float(scale)


def same_math(actual, expected, *, terms: int, scale: float | None = None):
    """Two programs computing the same values: within float32 rounding for `terms` terms.

    Args:
      actual, expected: pytrees of arrays or scalars, of float32 (or wider) values.
      terms: float32 roundings feeding each compared value (module docstring).
      scale: the magnitude of the summed terms, where it exceeds the result's (a sum that
        cancels); by default the largest |expected|.
    """
    rtol = rounding_rtol(terms)
    atol = _rounding_atol(expected, terms, scale)
    for a, e in _pairs(actual, expected):
        np.testing.assert_allclose(
            a, e, rtol=rtol, atol=atol, equal_nan=True,
            err_msg=f"two programs of the same math, {terms} terms: rtol {rtol:.2g}, "
                    f"atol {atol:.2g}")


def same_choice(actual, expected, *, best, runner_up, terms: int):
    """A discrete choice made by comparing scores: asserts the margin, then equality.

    Args:
      actual, expected: the chosen outcomes (pytrees of ints, bools or exact floats).
      best, runner_up: the winning score and the best losing score (floats), from either side.
      terms: float32 roundings feeding each score, as in `same_math`.
    """
    best, runner_up = float(best), float(runner_up)
    tol = rounding_rtol(terms) * max(abs(best), abs(runner_up))
    margin = abs(runner_up - best)
    assert margin > 2 * tol, (
        f"the margin between the choice and the runner-up ({best:.9g} against "
        f"{runner_up:.9g}, {margin:.3g}) is within float32 rounding for {terms} terms "
        f"(2 x {tol:.3g}): this choice may differ on another CPU and cannot be asserted")
    _equal(actual, expected, f"a choice with margin {margin:.3g} over rounding {tol:.3g}")


def within(actual, expected, *, rtol: float = 0.0, atol: float = 0.0):
    """An estimate against its truth, to the method's stated accuracy (not rounding's)."""
    assert rtol >= MIN_METHOD_RTOL or atol > 0, (
        f"rtol {rtol} is a rounding tolerance: compare two programs with same_math")
    for a, e in _pairs(actual, expected):
        np.testing.assert_allclose(a, e, rtol=rtol, atol=atol,
                                   err_msg="an estimate against its truth")


def differ(actual, expected, *, terms: int = MIN_TERMS):
    """Results that must differ: some element by more than `same_math`'s rounding."""
    rtol = rounding_rtol(terms)
    atol = _rounding_atol(expected, terms, None)
    for a, e in _pairs(actual, expected):
        if a.shape != e.shape or not np.allclose(a, e, rtol=rtol, atol=atol, equal_nan=True):
            return
    raise AssertionError(f"the results agree within rounding ({terms} terms): they must differ")


def step_scale(s_tm1, s_t, wrapped: bool = False) -> float:
    """The `scale` of a state update's comparison: each coordinate is the last one plus an
    increment, so its terms are as large as |s_tm1| + |s_t - s_tm1| (large where they
    cancel); the wrap of an angle into [-pi, pi) rounds at the scale of |theta| + pi."""
    s_tm1, s_t = np.asarray(s_tm1, np.float64), np.asarray(s_t, np.float64)
    return float(np.max(np.abs(s_tm1) + np.abs(s_t - s_tm1))) + (np.pi if wrapped else 0.0)


def same_flags(flags, expected, scores, thresholds, *, terms, any_: bool = True,
               allow_unclear: int = 0):
    """Flags set by comparisons `scores > thresholds` against another program's, as
    `same_choice` at the row whose deciding comparison has the smallest margin.

    A row's flag is set where any (`any_`) or all of its comparisons hold. A flag that one
    comparison settles is decided by the widest such one; otherwise by the narrowest. Of
    many random states a few may lie within rounding of a threshold, where another CPU may
    decide either way: at most `allow_unclear` such rows are left out.

    Args:
      flags, expected: [...] the two programs' flags (or values the flags choose).
      scores: [..., c] the compared values; thresholds: [c].
      terms: the roundings of each score (a count, or one per row).

    Returns:
      [...] bool, the rows compared.
    """
    shape = np.shape(flags)
    scores = np.asarray(scores, np.float64).reshape(-1, np.shape(thresholds)[-1])
    thresholds = np.broadcast_to(np.asarray(thresholds, np.float64), scores.shape)
    terms = np.broadcast_to(terms, (scores.shape[0],))
    rel = np.abs(scores - thresholds) / np.maximum(np.abs(scores), np.abs(thresholds))
    held = scores > thresholds
    settles = held == any_                          # a comparison that settles the flag alone
    one_decides = settles.any(1)
    decided = np.where(one_decides, np.where(settles, rel, -np.inf).max(1), rel.min(1))
    rounding = np.array([rounding_rtol(int(n)) for n in terms])
    clear = decided > 2 * rounding
    assert (~clear).sum() <= allow_unclear, (
        f"{(~clear).sum()} rows lie within rounding of a threshold")
    row = int(np.argmin(np.where(clear, decided / rounding, np.inf)))
    col = int(np.argmax(np.where(settles[row], rel[row], -np.inf)) if one_decides[row]
              else np.argmin(rel[row]))
    flat = lambda x: np.asarray(x).reshape(-1)[clear] if np.ndim(x) else x
    same_choice(flat(flags), flat(expected), best=scores[row, col],
                runner_up=thresholds[row, col], terms=int(terms[row]))
    return clear.reshape(shape)
