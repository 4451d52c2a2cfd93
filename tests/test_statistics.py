"""Seed statistics: IQM, bootstrap intervals, differences, the comparison table and curve bands."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from prefmorl_cli.analysis.statistics import bootstrap_ci, compare_table, curve_band, difference_ci, iqm

FAST = 2_000  # resamples where the exact interval does not matter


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


def test_difference_of_well_separated_samples_excludes_zero_with_the_right_sign():
    x = [20.0, 21.0, 22.0, 20.5, 21.5]
    y = [10.0, 11.0, 12.0, 10.5]
    diff, low, high = difference_ci(x, y, n_resamples=FAST)
    assert diff == pytest.approx(np.mean(x) - np.mean(y))
    assert 0 < low < diff < high
    diff_r, low_r, high_r = difference_ci(y, x, n_resamples=FAST)
    assert diff_r == pytest.approx(-diff) and low_r < high_r < 0


def test_difference_of_identical_distributions_contains_zero():
    rng = np.random.default_rng(4)
    x, y = rng.normal(5.0, 1.0, size=30), rng.normal(5.0, 1.0, size=30)
    _, low, high = difference_ci(x, y, n_resamples=FAST)
    assert low < 0 < high


def test_difference_of_constant_samples_is_exact_and_small_samples_have_no_interval():
    assert difference_ci([4.0, 4.0], [1.0, 1.0, 1.0]) == (3.0, 3.0, 3.0)
    diff, low, high = difference_ci([4.0], [1.0, 2.0])
    assert diff == 2.5 and math.isnan(low) and math.isnan(high)


def test_difference_against_a_constant_baseline_keeps_the_spread_of_the_other_sample():
    # Only x varies, so the interval is a bootstrap interval of mean(x) shifted by -10.
    x = [1.0, 4.0, 2.0, 8.0, 5.0]
    diff, low, high = difference_ci(x, [10.0, 10.0, 10.0], n_resamples=FAST)
    assert diff == pytest.approx(4.0 - 10.0)
    assert min(x) - 10 <= low < diff < high <= max(x) - 10
    assert high - low > 1.0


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
    table = compare_table(_final(), n_resamples=FAST)
    assert list(table.columns) == [
        "method",
        "objectives",
        "gamma",
        "seeds",
        "mean",
        "mean_low",
        "mean_high",
        "iqm",
        "iqm_low",
        "iqm_high",
        "diff_vs_dqn",
        "diff_low",
        "diff_high",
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
    table = compare_table(_final(), n_resamples=FAST).set_index(["method", "objectives", "gamma"])
    assert table.loc[("pmorl", 3, 0.9), "diff_vs_dqn"] == pytest.approx(19.0 - 3.0)
    assert table.loc[("pmorl", 2, 0.9), "diff_vs_dqn"] == pytest.approx(10.0 - 3.0)
    assert table.loc[("pmorl", 2, 0.9), "diff_low"] > 0
    baseline = table.loc[("dqn", 1, 0.9)]
    assert baseline["diff_vs_dqn"] == 0.0
    assert math.isnan(baseline["diff_low"]) and math.isnan(baseline["diff_high"])
    orphan = table.loc[("pmorl", 3, 0.99)]
    assert math.isnan(orphan["diff_vs_dqn"]) and math.isnan(orphan["diff_low"])


def test_compare_table_is_deterministic_for_a_seed():
    a = compare_table(_final(), seed=3, n_resamples=FAST)
    b = compare_table(_final(), seed=3, n_resamples=FAST)
    pd.testing.assert_frame_equal(a, b)
    c = compare_table(_final(), seed=4, n_resamples=FAST)
    intervals = ["mean_low", "mean_high", "iqm_low", "iqm_high", "diff_low", "diff_high"]
    assert not a[intervals].equals(c[intervals])


def test_compare_table_names_the_difference_after_the_baseline():
    table = compare_table(_final(), baseline="pmorl", n_resamples=FAST)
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
    band = curve_band(_curves(), n_resamples=FAST)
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
    assert a["low"].iloc[0] == pytest.approx(bootstrap_ci([1.0, 3.0, 5.0], n_resamples=FAST)[0])


def test_curve_band_of_a_single_seed_collapses_to_the_mean():
    band = curve_band(_curves(), n_resamples=FAST)
    b = band[band["label"] == "b"]
    assert (b["low"] == b["mean"]).all() and (b["high"] == b["mean"]).all()


def test_curve_band_groups_by_several_columns_and_refuses_a_repeated_seed():
    curves = _curves().rename(columns={"label": "method"}).assign(gamma=0.9)
    band = curve_band(curves, by=("method", "gamma"), n_resamples=FAST)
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
    table = compare_table(final, ["method", "variant"], "paper", baseline_key="variant", n_resamples=FAST)
    diffs = table.set_index(["method", "variant"])["diff_vs_paper"]
    # Each method's tuned runs against the same method's paper runs, never across methods.
    assert diffs[("pmorl", "tuned")] == 4.0 and diffs[("dqn", "tuned")] == 3.0
    assert diffs[("pmorl", "paper")] == 0.0
    with pytest.raises(ValueError, match="must include 'variant'"):
        compare_table(final, ["method"], "paper", baseline_key="variant")
