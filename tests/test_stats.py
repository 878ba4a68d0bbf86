"""rbmtransfer.stats: the t distribution and the per-seed summary (host float64)."""
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import stats


def test_summarise_matches_scipy_t_interval():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    x = rng.normal(size=(7, 2))
    mean, ci = stats.summarise(x)
    sem = x.std(axis=0, ddof=1) / np.sqrt(7)
    tol.same_program(mean, x.mean(axis=0))  # NumPy's float64 mean, as summarise takes it
    # The table's quantile (9 decimals: within 5e-10 of scipy's) times the same NumPy sem.
    tol.within(ci, scipy_stats.t.ppf(0.975, 6) * sem, atol=1e-9 * float(sem.max()))
    mean1, ci1 = stats.summarise(x, axis=1)
    assert mean1.shape == (7,) and ci1.shape == (7,)


def test_t_quantile_table_and_expansion_match_scipy():
    scipy_stats = pytest.importorskip("scipy.stats")
    for df in [*range(1, 40), 50, 100, 1000, 10**6]:
        assert abs(stats.t_quantile_975(df) - scipy_stats.t.ppf(0.975, df)) < 1e-7, df


def test_summarise_edge_cases():
    mean, ci = stats.summarise([4.0])
    tol.exact(mean, 4.0)
    assert np.isnan(ci)
    with pytest.raises(ValueError, match="at least one value"):
        stats.summarise(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="scalar"):
        stats.summarise(1.0)
    with pytest.raises(ValueError, match="axis"):
        stats.summarise(np.zeros(3), axis=1)
    with pytest.raises(ValueError, match="df"):
        stats.t_quantile_975(0)


@pytest.mark.parametrize("p, df, expected", [
    (0.975, 9, 2.2622), (0.9995, 19, 3.8834), (0.975, 1, 12.7062), (0.995, 30, 2.7500),
    (0.95, 5, 2.0150), (0.9995, 1, 636.6192), (0.025, 9, -2.2622), (0.5, 4, 0.0)])
def test_t_quantile_matches_the_table(p, df, expected):
    tol.within(stats.t_quantile(p, df), expected, atol=5e-5)  # 4-decimal table values


def test_t_quantile_agrees_with_summarises_95_percent_quantile_and_inverts_the_cdf():
    for df in range(1, 61):
        # summarise's table holds 9 decimals to df 30, its expansion 1e-7 beyond.
        tol.within(stats.t_quantile(0.975, df), stats.t_quantile_975(df), atol=1e-6)
    # Host float64 arithmetic (no XLA): the bisection stops within 1e-13 of the quantile, and
    # the CDF's continued fraction is accurate to about 1e-14, far inside 1e-10.
    for p in (0.6, 0.975, 1 - 0.05 / 340, 0.9999999):
        for df in (1, 3, 19, 200):
            tol.within(stats.t_cdf(stats.t_quantile(p, df), df), p, atol=1e-10)
    for bad in ((0.0, 3), (1.0, 3), (0.9, 0), (0.9, -1)):
        with pytest.raises(ValueError):
            stats.t_quantile(*bad)
