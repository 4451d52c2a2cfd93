"""Seed statistics: IQM, t, Welch and improvement intervals, their coverage, compare table, curve bands."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from prefmorl_cli.analysis.statistics import (
    _RNG_KEYWORD,
    bootstrap_ci,
    compare_table,
    curve_band,
    difference_ci,
    iqm,
    mean_ci,
    probability_of_improvement,
)

FAST = 2_000  # bootstrap resamples where the exact interval does not matter


def test_iqm_drops_the_lowest_and_highest_quarter():
    # Sorted: 1 2 | 3 4 5 6 | 7 100; the middle half averages to 4.5 whatever the outlier is.
    assert iqm([1, 2, 3, 4, 100, 5, 6, 7]) == pytest.approx(4.5)
    assert iqm([1, 2, 3, 4, 1e9, 5, 6, 7]) == pytest.approx(4.5)
    # Four values: the middle two.
    assert iqm([10, 0, 3, 5]) == pytest.approx(4.0)
    # Three values: 0.25 * 3 rounds down to no trimming, so the plain mean.
    assert iqm([1, 2, 9]) == pytest.approx(4.0)


def test_iqm_is_robust_where_the_mean_is_not():
    x = [1, 2, 3, 4, 100, 5, 6, 7]
    assert np.mean(x) > 15 and iqm(x) < 5


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_bootstrap_interval_contains_the_point_estimate(statistic):
    x = np.random.default_rng(1).normal(10.0, 2.0, size=12)
    point = np.mean(x) if statistic == "mean" else iqm(x)
    low, high = bootstrap_ci(x, statistic=statistic, n_resamples=FAST)
    assert low < point < high
    assert x.min() <= low and high <= x.max()


def test_bootstrap_interval_narrows_with_more_data():
    rng = np.random.default_rng(2)
    small = rng.normal(0.0, 1.0, size=5)
    large = rng.normal(0.0, 1.0, size=500)
    low_s, high_s = bootstrap_ci(small, n_resamples=FAST)
    low_l, high_l = bootstrap_ci(large, n_resamples=FAST)
    assert high_l - low_l < 0.5 * (high_s - low_s)


def test_bootstrap_interval_is_reproducible_for_a_seed_and_varies_across_seeds():
    x = [3.0, 5.0, 4.0, 8.0, 6.5]
    assert bootstrap_ci(x, seed=7, n_resamples=FAST) == bootstrap_ci(x, seed=7, n_resamples=FAST)
    assert bootstrap_ci(x, seed=7, n_resamples=FAST) != bootstrap_ci(x, seed=8, n_resamples=FAST)


def test_bootstrap_interval_of_a_wider_confidence_is_wider():
    x = np.random.default_rng(3).normal(size=20)
    low90, high90 = bootstrap_ci(x, confidence=0.90, n_resamples=FAST)
    low99, high99 = bootstrap_ci(x, confidence=0.99, n_resamples=FAST)
    assert low99 < low90 and high90 < high99


def test_bootstrap_of_a_single_value_is_nan():
    low, high = bootstrap_ci([4.2])
    assert math.isnan(low) and math.isnan(high)


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_bootstrap_of_a_constant_sample_is_that_value_without_warnings(statistic):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert bootstrap_ci([3.5, 3.5, 3.5, 3.5], statistic=statistic) == (3.5, 3.5)


def test_bootstrap_rejects_an_unknown_statistic_and_nan():
    with pytest.raises(ValueError, match="statistic"):
        bootstrap_ci([1.0, 2.0], statistic="median")
    with pytest.raises(ValueError, match="NaN"):
        bootstrap_ci([1.0, float("nan")])


def test_mean_interval_is_the_student_t_interval_of_scipys_one_sample_t_test():
    x = [3.0, 5.0, 4.0, 8.0, 6.5]
    expected = stats.ttest_1samp(x, 0.0).confidence_interval(0.95)
    assert mean_ci(x) == pytest.approx((expected.low, expected.high))
    # By hand: mean 5.3, sd 1.9558, t(0.975, 4) = 2.7764.
    assert mean_ci(x)[1] - np.mean(x) == pytest.approx(2.776445 * np.std(x, ddof=1) / np.sqrt(5))
    wider = mean_ci(x, confidence=0.99)
    assert wider[0] < mean_ci(x)[0] and mean_ci(x)[1] < wider[1]


def test_mean_interval_of_too_few_or_constant_values_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert all(math.isnan(v) for v in mean_ci([4.2]))
        assert all(math.isnan(v) for v in mean_ci([]))
        assert mean_ci([3.5, 3.5, 3.5]) == (3.5, 3.5)
    with pytest.raises(ValueError, match="NaN"):
        mean_ci([1.0, float("nan")])
    with pytest.raises(ValueError, match="confidence"):
        mean_ci([1.0, 2.0], confidence=1.0)


def test_a_stack_of_samples_gets_the_interval_of_each():
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(4, 6)), rng.normal(size=(4, 3))
    lows, highs = mean_ci(x)
    diffs, d_lows, d_highs = difference_ci(x, y)
    ps, p_lows, p_highs = probability_of_improvement(x, y)
    for i in range(4):
        assert (lows[i], highs[i]) == pytest.approx(mean_ci(x[i]))
        assert (diffs[i], d_lows[i], d_highs[i]) == pytest.approx(difference_ci(x[i], y[i]))
        assert (ps[i], p_lows[i], p_highs[i]) == pytest.approx(probability_of_improvement(x[i], y[i]))


def test_difference_interval_is_welchs_interval_of_scipys_unequal_variance_t_test():
    x = [20.0, 21.0, 22.0, 20.5, 21.5]
    y = [10.0, 11.0, 14.0, 10.5]
    diff, low, high = difference_ci(x, y)
    expected = stats.ttest_ind(x, y, equal_var=False).confidence_interval(0.95)
    assert diff == pytest.approx(np.mean(x) - np.mean(y))
    assert (low, high) == pytest.approx((expected.low, expected.high))
    # By hand: Welch-Satterthwaite degrees of freedom of the two variances over their counts.
    va, vb = np.var(x, ddof=1) / 5, np.var(y, ddof=1) / 4
    df = (va + vb) ** 2 / (va**2 / 4 + vb**2 / 3)
    assert high - diff == pytest.approx(stats.t.ppf(0.975, df) * np.sqrt(va + vb))
    diff_r, low_r, high_r = difference_ci(y, x)
    assert diff_r == pytest.approx(-diff) and (low_r, high_r) == pytest.approx((-high, -low))


def test_difference_of_identical_distributions_contains_zero():
    rng = np.random.default_rng(4)
    x, y = rng.normal(5.0, 1.0, size=30), rng.normal(5.0, 1.0, size=30)
    _, low, high = difference_ci(x, y)
    assert low < 0 < high


def test_difference_of_constant_samples_is_exact_and_small_samples_have_no_interval():
    assert difference_ci([4.0, 4.0], [1.0, 1.0, 1.0]) == (3.0, 3.0, 3.0)
    # A variance too small to square in floating point still gives an interval (found by Hypothesis).
    diff, low, high = difference_ci([0.0, 0.0], [0.0, 2.6e-108])
    assert low < diff < high and high - low < 1e-106
    diff, low, high = difference_ci([4.0], [1.0, 2.0])
    assert diff == 2.5 and math.isnan(low) and math.isnan(high)


def test_difference_against_a_constant_baseline_is_the_t_interval_of_the_other_sample_shifted():
    x = [1.0, 4.0, 2.0, 8.0, 5.0]
    diff, low, high = difference_ci(x, [10.0, 10.0, 10.0])
    assert diff == pytest.approx(4.0 - 10.0)
    assert (low, high) == pytest.approx(tuple(v - 10.0 for v in mean_ci(x)))


def test_probability_of_improvement_is_the_mann_whitney_u_over_all_pairs_with_ties_as_half():
    x = [3.0, 5.0, 4.0, 8.0, 6.5]
    y = [1.0, 5.0, 7.0]
    p, low, high = probability_of_improvement(x, y)
    # Pairs x > y: 3: 1; 5: 1 and a tie; 4: 1; 8: 3; 6.5: 2 -> 8 wins and one tie of 15 pairs.
    assert p == pytest.approx(8.5 / 15)
    assert p == pytest.approx(stats.mannwhitneyu(x, y).statistic / 15)
    assert 0.0 <= low < p < high <= 1.0
    # Wilson's score interval at min(n, m) = 3: |p - t| = z sqrt(t (1 - t) / 3) at both ends.
    z = stats.norm.ppf(0.975)
    for end in (low, high):
        assert abs(p - end) == pytest.approx(z * np.sqrt(end * (1 - end) / 3))


def test_probability_of_improvement_has_no_interval_below_three_seeds_a_side():
    p, low, high = probability_of_improvement([5.0, 6.0], [1.0, 2.0, 3.0, 4.0])
    assert p == 1.0 and math.isnan(low) and math.isnan(high)
    p, low, high = probability_of_improvement([5.0, 6.0, 7.0], [1.0, 2.0, 3.0])
    assert p == 1.0 and 0.4 < low < 0.5 and high == 1.0


_samples = st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=12)


@settings(max_examples=100, deadline=None)
@given(_samples, _samples)
def test_improvement_is_complementary_and_every_interval_holds_its_estimate(x, y):
    p, low, high = probability_of_improvement(x, y)
    assert p + probability_of_improvement(y, x)[0] == pytest.approx(1.0)
    assert 0.0 <= p <= 1.0
    if min(len(x), len(y)) >= 3:
        assert 0.0 <= low <= p <= high <= 1.0
    slack = 1e-9 * (1.0 + max(map(abs, x + y)))  # rounding of sums of large values
    if len(x) >= 2:
        mean_low, mean_high = mean_ci(x)
        assert mean_low - slack <= np.mean(x) <= mean_high + slack
    if len(x) >= 2 and len(y) >= 2:
        diff, diff_low, diff_high = difference_ci(x, y)
        assert diff_low - slack <= diff <= diff_high + slack


def _final() -> pd.DataFrame:
    rows = [
        # pmorl, 3 objectives, gamma 0.9: four seeds
        ("pmorl", 3, 0.9, 0, 10.0),
        ("pmorl", 3, 0.9, 1, 12.0),
        ("pmorl", 3, 0.9, 2, 14.0),
        ("pmorl", 3, 0.9, 3, 40.0),
        # pmorl, 2 objectives, gamma 0.9: three seeds
        ("pmorl", 2, 0.9, 0, 8.0),
        ("pmorl", 2, 0.9, 1, 9.0),
        ("pmorl", 2, 0.9, 2, 13.0),
        # pmorl, 3 objectives, gamma 0.99: no dqn at this gamma
        ("pmorl", 3, 0.99, 0, 11.0),
        ("pmorl", 3, 0.99, 1, 15.0),
        # dqn at gamma 0.9
        ("dqn", 1, 0.9, 0, 2.0),
        ("dqn", 1, 0.9, 1, 4.0),
        ("dqn", 1, 0.9, 2, 3.0),
        # a run without a final evaluation is left out
        ("dqn", 1, 0.9, 3, float("nan")),
    ]
    return pd.DataFrame(rows, columns=["method", "objectives", "gamma", "seed", "deliveries"])


def test_compare_table_counts_seeds_means_and_iqm_per_group():
    table = compare_table(_final())
    assert list(table.columns) == [
        "method",
        "objectives",
        "gamma",
        "seeds",
        "mean",
        "mean_low",
        "mean_high",
        "iqm",
        "diff_vs_dqn",
        "diff_low",
        "diff_high",
        "p_gt_dqn",
        "p_low",
        "p_high",
    ]
    keys = list(zip(table["method"], table["objectives"], table["gamma"], strict=True))
    assert keys == [("dqn", 1, 0.9), ("pmorl", 2, 0.9), ("pmorl", 3, 0.9), ("pmorl", 3, 0.99)]
    by = table.set_index(["method", "objectives", "gamma"])
    assert by["seeds"].tolist() == [3, 3, 4, 2]
    assert table["seeds"].dtype.kind == "i"
    assert by.loc[("pmorl", 3, 0.9), "mean"] == pytest.approx(19.0)
    assert by.loc[("pmorl", 3, 0.9), "iqm"] == pytest.approx(13.0)  # middle of 10 12 14 40
    assert by.loc[("pmorl", 2, 0.9), "iqm"] == pytest.approx(10.0)  # three values: the mean
    assert by.loc[("dqn", 1, 0.9), "mean"] == pytest.approx(3.0)
    for _, row in table.iterrows():
        assert row["mean_low"] <= row["mean"] <= row["mean_high"]


def test_compare_table_differences_match_the_baseline_by_gamma():
    table = compare_table(_final()).set_index(["method", "objectives", "gamma"])
    assert table.loc[("pmorl", 3, 0.9), "diff_vs_dqn"] == pytest.approx(19.0 - 3.0)
    assert table.loc[("pmorl", 2, 0.9), "diff_vs_dqn"] == pytest.approx(10.0 - 3.0)
    assert table.loc[("pmorl", 2, 0.9), "diff_low"] > 0
    baseline = table.loc[("dqn", 1, 0.9)]
    assert baseline["diff_vs_dqn"] == 0.0
    assert math.isnan(baseline["diff_low"]) and math.isnan(baseline["diff_high"])
    orphan = table.loc[("pmorl", 3, 0.99)]
    assert math.isnan(orphan["diff_vs_dqn"]) and math.isnan(orphan["diff_low"])


def test_compare_table_intervals_are_t_welch_and_improvement_intervals_computed_independently():
    table = compare_table(_final()).set_index(["method", "objectives", "gamma"])
    pmorl, dqn = [10.0, 12.0, 14.0, 40.0], [2.0, 4.0, 3.0]
    row = table.loc[("pmorl", 3, 0.9)]
    mean = stats.ttest_1samp(pmorl, 0.0).confidence_interval(0.95)
    assert (row["mean_low"], row["mean_high"]) == pytest.approx((mean.low, mean.high))
    diff = stats.ttest_ind(pmorl, dqn, equal_var=False).confidence_interval(0.95)
    assert (row["diff_low"], row["diff_high"]) == pytest.approx((diff.low, diff.high))
    # Every pmorl run beats every dqn run: P = 1, Wilson's lower end at n = 3 is 3 / (3 + z^2).
    z2 = stats.norm.ppf(0.975) ** 2
    assert row["p_gt_dqn"] == 1.0
    assert (row["p_low"], row["p_high"]) == pytest.approx((3 / (3 + z2), 1.0))
    baseline = table.loc[("dqn", 1, 0.9)]
    assert baseline["p_gt_dqn"] == 0.5 and math.isnan(baseline["p_low"])
    # Two seeds, so no interval of P; no baseline at gamma 0.99, so no P at all.
    assert table.loc[("pmorl", 3, 0.99), ["p_gt_dqn", "p_low"]].isna().all()
    pd.testing.assert_frame_equal(compare_table(_final()), compare_table(_final()))


def test_compare_table_names_the_difference_after_the_baseline():
    table = compare_table(_final(), baseline="pmorl")
    assert "diff_vs_pmorl" in table.columns
    dqn = table[table["method"] == "dqn"].iloc[0]
    # Pooled pmorl runs at gamma 0.9 (both objective counts): mean of 7 values.
    pooled = np.mean([10.0, 12.0, 14.0, 40.0, 8.0, 9.0, 13.0])
    assert dqn["diff_vs_pmorl"] == pytest.approx(3.0 - pooled)


def test_compare_table_refuses_a_repeated_seed_and_missing_columns():
    repeated = pd.concat([_final(), _final().iloc[[0]]])
    with pytest.raises(ValueError, match="more than one run"):
        compare_table(repeated)
    with pytest.raises(ValueError, match="deliveries"):
        compare_table(_final().drop(columns="deliveries"))


def _curves() -> pd.DataFrame:
    rows = []
    for seed, offset in enumerate([0.0, 2.0, 4.0]):
        for step in (25_000, 50_000):
            rows.append(("a", seed, step, step / 25_000 + offset))
    rows.append(("b", 0, 25_000, 7.0))
    rows.append(("b", 0, 50_000, 9.0))
    return pd.DataFrame(rows, columns=["label", "seed", "env_step", "deliveries"])


def test_curve_band_gives_one_row_per_label_and_step_with_the_mean_over_seeds():
    band = curve_band(_curves())
    assert list(band.columns) == ["label", "env_step", "mean", "low", "high", "seeds"]
    assert list(zip(band["label"], band["env_step"], strict=True)) == [
        ("a", 25_000),
        ("a", 50_000),
        ("b", 25_000),
        ("b", 50_000),
    ]
    assert band["seeds"].tolist() == [3, 3, 1, 1]
    assert band["mean"].tolist() == pytest.approx([3.0, 4.0, 7.0, 9.0])
    a = band[band["label"] == "a"]
    assert (a["low"] < a["mean"]).all() and (a["mean"] < a["high"]).all()
    # Seeds 1, 3, 5 at the first step: mean 3, sd 2, t(0.975, 2) = 4.3027.
    assert a["low"].iloc[0] == pytest.approx(3.0 - 4.302653 * 2.0 / np.sqrt(3))
    assert a["high"].iloc[0] == pytest.approx(3.0 + 4.302653 * 2.0 / np.sqrt(3))


def test_curve_band_of_a_single_seed_collapses_to_the_mean():
    band = curve_band(_curves())
    b = band[band["label"] == "b"]
    assert (b["low"] == b["mean"]).all() and (b["high"] == b["mean"]).all()


def test_curve_band_groups_by_several_columns_and_refuses_a_repeated_seed():
    curves = _curves().rename(columns={"label": "method"}).assign(gamma=0.9)
    band = curve_band(curves, by=("method", "gamma"))
    assert list(band.columns[:3]) == ["method", "gamma", "env_step"] and len(band) == 4
    with pytest.raises(ValueError, match="more than one value"):
        curve_band(pd.concat([_curves(), _curves().iloc[[0]]]))


def test_compare_table_takes_its_baseline_from_any_grouping_key():
    final = pd.DataFrame(
        [
            ("pmorl", "paper", 0, 5.0),
            ("pmorl", "paper", 1, 7.0),
            ("pmorl", "tuned", 0, 9.0),
            ("pmorl", "tuned", 1, 11.0),
            ("dqn", "paper", 0, 1.0),
            ("dqn", "tuned", 0, 4.0),
        ],
        columns=["method", "variant", "seed", "deliveries"],
    )
    table = compare_table(final, ["method", "variant"], "paper", baseline_key="variant")
    diffs = table.set_index(["method", "variant"])["diff_vs_paper"]
    # Each method's tuned runs against the same method's paper runs, never across methods.
    assert diffs[("pmorl", "tuned")] == 4.0 and diffs[("dqn", "tuned")] == 3.0
    assert diffs[("pmorl", "paper")] == 0.0
    with pytest.raises(ValueError, match="must include 'variant'"):
        compare_table(final, ["method"], "paper", baseline_key="variant")


# Coverage: how often each interval `compare` prints holds the true value, over many simulated
# sets of seeds whose distribution is known. Each set of seeds is a row of a stack, so that every
# interval of a case is one vectorised call.
SIMULATIONS = 4_000
NOMINAL = 0.95
#: The least coverage accepted at a nominal 95%: a little slack for normal scores, more for skewed ones.
BAR = {"normal": 0.93, "lognormal": 0.90}
#: Shifts of X against Y: no difference, a clear one, a large one.
SHIFTS = {"normal": (0.0, 1.0, 2.0), "lognormal": (0.0, 0.25, 0.5)}


def _draw(distribution: str, shift: float, n: int, rng: np.random.Generator, m: int | None = None):
    """X and Y stacks of `SIMULATIONS` sets of n (and m, default n) seeds, and the true mean of X,
    mean(X) - mean(Y) and P(X > Y). X is twice as spread as Y, so the variances differ as Welch allows."""
    size, other = (SIMULATIONS, n), (SIMULATIONS, m or n)
    if distribution == "normal":
        x, y = rng.normal(8.0 + shift, 1.0, size), rng.normal(8.0, 0.5, other)
        mean_x, mean_y = 8.0 + shift, 8.0
        improvement = stats.norm.cdf(shift / np.hypot(1.0, 0.5))
    else:
        # Skewed scores: log X ~ N(log 8 + shift, 0.5), log Y ~ N(log 8, 0.25); P(X > Y) is that of the logs.
        x = np.exp(rng.normal(np.log(8.0) + shift, 0.5, size))
        y = np.exp(rng.normal(np.log(8.0), 0.25, other))
        mean_x, mean_y = np.exp(np.log(8.0) + shift + 0.5**2 / 2), np.exp(np.log(8.0) + 0.25**2 / 2)
        improvement = stats.norm.cdf(shift / np.hypot(0.5, 0.25))
    return x, y, {"mean": mean_x, "difference": mean_x - mean_y, "improvement": improvement}


def _covered(interval, truth) -> float:
    low, high = interval
    return float(np.mean((low <= truth) & (truth <= high)))


def coverage(distribution: str, n: int, seed: int = 0, m: int | None = None) -> dict[str, float]:
    """The least coverage over the shifts of the mean's, the difference's and P(X > Y)'s intervals
    (n seeds of X, m of Y)."""
    rng = np.random.default_rng(seed)
    worst = {"mean": 1.0, "difference": 1.0, "improvement": 1.0}
    for shift in SHIFTS[distribution]:
        x, y, truth = _draw(distribution, shift, n, rng, m)
        measured = {
            "mean": _covered(mean_ci(x, NOMINAL), truth["mean"]),
            "difference": _covered(difference_ci(x, y, NOMINAL)[1:], truth["difference"]),
            "improvement": _covered(probability_of_improvement(x, y, NOMINAL)[1:], truth["improvement"]),
        }
        worst = {name: min(worst[name], measured[name]) for name in worst}
    return worst


@pytest.mark.parametrize("n", [3, 5, 10])
@pytest.mark.parametrize("distribution", ["normal", "lognormal"])
def test_every_interval_compare_prints_covers_the_truth_at_its_nominal_level(distribution, n):
    measured = coverage(distribution, n)
    assert all(value >= BAR[distribution] for value in measured.values()), measured
    # Nor is any of them so wide as to be useless: none covers every time but P at no difference.
    assert measured["mean"] < 0.99 and measured["difference"] < 0.99, measured


# Welch's interval is weakest when the sample with the fewer seeds has the larger spread: 3 seeds of
# X against 10 of Y cover about 0.93 (normal) and 0.89 (lognormal), which is why 3 against 10 is not here.
@pytest.mark.parametrize(("n", "m"), [(10, 3), (5, 10)])
def test_the_intervals_cover_when_a_configuration_and_its_baseline_have_different_seed_counts(n, m):
    for distribution in BAR:
        measured = coverage(distribution, n, m=m)
        assert all(value >= BAR[distribution] for value in measured.values()), (distribution, measured)


def percentile_bootstrap_coverage(distribution: str, n: int, seed: int = 0, resamples: int = 1_000):
    """Coverage of the percentile-bootstrap intervals of the mean and the difference, as `compare`
    drew them before: the same draws as `coverage`, at no shift (the mean's coverage does not
    depend on it)."""
    rng = np.random.default_rng(seed)
    x, y, truth = _draw(distribution, SHIFTS[distribution][0], n, rng)
    x, y = x[: SIMULATIONS // 2], y[: SIMULATIONS // 2]
    options = {
        "n_resamples": resamples,
        "method": "percentile",
        "axis": -1,
        _RNG_KEYWORD: np.random.default_rng(seed),
    }
    mean = stats.bootstrap((x,), np.mean, **options).confidence_interval

    def difference(u, v, axis=-1):
        return np.mean(u, axis=axis) - np.mean(v, axis=axis)

    diff = stats.bootstrap((x, y), difference, **options).confidence_interval
    return {
        "mean": _covered((mean.low, mean.high), truth["mean"]),
        "difference": _covered((diff.low, diff.high), truth["difference"]),
    }


@pytest.mark.parametrize("distribution", ["normal", "lognormal"])
def test_the_percentile_bootstrap_over_five_seeds_falls_short_of_the_coverage_bar(distribution):
    measured = percentile_bootstrap_coverage(distribution, 5)
    assert all(value < BAR[distribution] for value in measured.values()), measured


def test_compare_table_grouped_by_seed_lists_every_run_on_its_own():
    final = pd.DataFrame(
        {"method": ["dqn", "dqn", "pmorl", "pmorl"], "seed": [0, 1, 0, 1], "value": [1.0, 2.0, 4.0, 7.0]}
    )
    table = compare_table(final, group_by=["method", "seed"], value="value")
    assert table["seeds"].tolist() == [1, 1, 1, 1]
    pmorl = table[table["method"] == "pmorl"].set_index("seed")
    assert pmorl["mean"].tolist() == [4.0, 7.0]
    assert pmorl["diff_vs_dqn"].tolist() == [3.0, 5.0]  # each seed against the baseline's same seed


def test_a_matched_column_lets_a_group_meet_baseline_runs_of_another_variant():
    final = pd.DataFrame(
        {
            "method": ["dqn"] * 3 + ["pmorl"] * 3 + ["pmorl"] * 3,
            "objectives": [1] * 3 + [3] * 6,
            "gamma": [0.9] * 9,
            "variant": ["paper"] * 6 + ["unfarmable"] * 3,
            "baseline_variant": ["paper"] * 9,
            "seed": [0, 1, 2] * 3,
            "deliveries": [5.0, 5.1, 4.9, 7.0, 7.2, 6.8, 8.0, 8.1, 7.9],
        }
    )
    keys = ("method", "objectives", "gamma", "variant")
    plain = compare_table(final, keys).set_index("variant")
    assert math.isnan(plain.loc["unfarmable", "diff_vs_dqn"])  # no dqn run is named "unfarmable"
    matched = compare_table(final, keys, match={"variant": "baseline_variant"})
    diffs = dict(zip(matched["variant"] + "/" + matched["method"], matched["diff_vs_dqn"], strict=True))
    assert diffs["unfarmable/pmorl"] == pytest.approx(3.0) and diffs["paper/pmorl"] == pytest.approx(2.0)
