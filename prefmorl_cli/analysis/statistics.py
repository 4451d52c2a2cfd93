"""Statistics over seeds as rliable reports them: means, interquartile means and bootstrap intervals.

With 3 to 5 seeds per configuration a point estimate alone says little, so every number comes with a
percentile-bootstrap confidence interval (`scipy.stats.bootstrap`, `method="percentile"`). The
interquartile mean (IQM) is the mean of the middle 50% of the values, `scipy.stats.trim_mean(x, 0.25)`,
which rliable recommends as a robust alternative to the mean that is still more efficient than the
median. Every interval is reproducible: each bootstrap draws from `np.random.default_rng(seed)`.

Degenerate samples are handled before scipy sees them: a single value has no interval (nan, nan) and
a constant sample has the zero-width interval (v, v).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any, Literal

import numpy as np
import pandas as pd
from scipy import stats as _scipy_stats

__all__ = ["bootstrap_ci", "compare_table", "curve_band", "difference_ci", "iqm"]

Statistic = Literal["mean", "iqm"]

#: The keyword `scipy.stats.bootstrap` takes for its generator: `rng` since scipy 1.15, `random_state` before.
_RNG_KEYWORD = "rng" if "rng" in inspect.signature(_scipy_stats.bootstrap).parameters else "random_state"


def iqm(x: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean: the mean after dropping the lowest and highest 25% of the values."""
    values = _sample(x)
    if values.size == 0:
        return float("nan")
    return float(_scipy_stats.trim_mean(values, 0.25))


def bootstrap_ci(
    x: Sequence[float] | np.ndarray,
    statistic: Statistic = "mean",
    confidence: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean or IQM of `x`.

    Returns (nan, nan) for fewer than two values and (v, v) when every value is v.
    """
    values = _sample(x)
    _check_confidence(confidence)
    if values.size < 2:
        return float("nan"), float("nan")
    if np.all(values == values[0]):
        return float(values[0]), float(values[0])
    result = _scipy_stats.bootstrap(
        (values,),
        _statistic(statistic),
        n_resamples=n_resamples,
        vectorized=True,
        confidence_level=confidence,
        method="percentile",
        **{_RNG_KEYWORD: np.random.default_rng(seed)},
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def difference_ci(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    statistic: Statistic = "mean",
    confidence: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """The difference statistic(x) - statistic(y) and its percentile-bootstrap interval.

    The two samples are resampled independently (different seeds are different runs, not pairs).
    The interval is (nan, nan) when either sample has fewer than two values, and zero-width when
    both are constant.
    """
    a, b = _sample(x), _sample(y)
    _check_confidence(confidence)
    fn = _statistic(statistic)
    if a.size == 0 or b.size == 0:
        return float("nan"), float("nan"), float("nan")
    diff = float(fn(a, axis=-1) - fn(b, axis=-1))
    if a.size < 2 or b.size < 2:
        return diff, float("nan"), float("nan")
    if np.all(a == a[0]) and np.all(b == b[0]):
        return diff, diff, diff

    def difference(u: np.ndarray, v: np.ndarray, axis: int = -1) -> np.ndarray:
        return fn(u, axis=axis) - fn(v, axis=axis)

    result = _scipy_stats.bootstrap(
        (a, b),
        difference,
        n_resamples=n_resamples,
        vectorized=True,
        paired=False,
        confidence_level=confidence,
        method="percentile",
        **{_RNG_KEYWORD: np.random.default_rng(seed)},
    )
    return diff, float(result.confidence_interval.low), float(result.confidence_interval.high)


def compare_table(
    final: pd.DataFrame,
    group_by: Sequence[str] = ("method", "objectives", "gamma"),
    baseline: str = "dqn",
    seed: int = 0,
    *,
    baseline_key: str = "method",
    value: str = "deliveries",
    confidence: float = 0.95,
    n_resamples: int = 10_000,
) -> pd.DataFrame:
    """One row per configuration: seeds, mean and IQM with intervals, and the difference to a baseline.

    `final` has one row per run with the `group_by` columns, `seed` and `value` (the run's final
    mean evaluation deliveries); runs whose value is missing (NaN) are left out. A configuration may
    hold each seed once: a repeated seed would count one run twice.

    The baseline of a group is every run with `baseline_key == baseline` (by default method == "dqn")
    that agrees with it on the other group keys; a method baseline ignores "objectives" as well (for
    the default keys: the dqn runs with the same gamma; dqn ignores the objectives setting, so its
    runs are pooled whatever it says). Column
    `diff_vs_<baseline>` is mean(group) - mean(baseline) with its bootstrap interval in `diff_low`,
    `diff_high`; the baseline's own rows have 0.0 and a nan interval, and groups without a baseline
    have nan throughout. Every bootstrap uses `seed`, so the table is deterministic.
    """
    keys = list(group_by)
    if baseline_key not in keys:
        raise ValueError(f"group_by must include {baseline_key!r} to find the baseline of each group")
    required = [*keys, "seed", value]
    missing = [c for c in required if c not in final.columns]
    if missing:
        raise ValueError(f"compare_table: missing columns {', '.join(missing)}")
    diff_col = f"diff_vs_{baseline}"
    columns = [
        *keys,
        "seeds",
        "mean",
        "mean_low",
        "mean_high",
        "iqm",
        "iqm_low",
        "iqm_high",
        diff_col,
        "diff_low",
        "diff_high",
    ]
    runs = final.loc[final[value].notna(), required]
    repeated = runs.duplicated(subset=[*keys, "seed"], keep=False)
    if repeated.any():
        first = runs.loc[repeated].iloc[0]
        where = ", ".join(f"{k}={first[k]}" for k in [*keys, "seed"])
        raise ValueError(f"compare_table: more than one run with {where}")
    if runs.empty:
        return pd.DataFrame(columns=columns)

    # dqn sees one objective whatever the setting says, so a method baseline ignores objectives.
    ignored = (baseline_key, "objectives") if baseline_key == "method" else (baseline_key,)
    match_keys = [k for k in keys if k not in ignored]
    is_baseline = runs[baseline_key].astype(str) == str(baseline)
    options = {"confidence": confidence, "n_resamples": n_resamples, "seed": seed}
    rows: list[dict[str, Any]] = []
    for group, frame in runs.groupby(keys, sort=True):
        label = dict(zip(keys, group, strict=True))
        values = frame[value].to_numpy(dtype=float)
        row: dict[str, Any] = {**label, "seeds": int(values.size)}
        row["mean"] = float(values.mean())
        row["mean_low"], row["mean_high"] = bootstrap_ci(values, "mean", **options)
        row["iqm"] = iqm(values)
        row["iqm_low"], row["iqm_high"] = bootstrap_ci(values, "iqm", **options)
        if str(label[baseline_key]) == str(baseline):
            row[diff_col], row["diff_low"], row["diff_high"] = 0.0, float("nan"), float("nan")
        else:
            mask = is_baseline.copy()
            for k in match_keys:
                mask &= runs[k] == label[k]
            reference = runs.loc[mask, value].to_numpy(dtype=float)
            row[diff_col], row["diff_low"], row["diff_high"] = difference_ci(values, reference, **options)
        rows.append(row)
    table = pd.DataFrame(rows, columns=columns)
    table["seeds"] = table["seeds"].astype(int)
    return table


def curve_band(
    curves: pd.DataFrame,
    x: str = "env_step",
    y: str = "deliveries",
    by: str | Sequence[str] = ("label",),
    confidence: float = 0.95,
    seed: int = 0,
    *,
    n_resamples: int = 10_000,
) -> pd.DataFrame:
    """Mean over seeds of `y` at every (by..., x) and the bootstrap interval of that mean.

    Each row of `curves` is one seed's value at one point; when a `seed` column is present a seed may
    appear only once per point. Columns of the result: by..., x, mean, low, high, seeds, sorted by
    (by..., x). With a single seed the band collapses to the mean (low = high = mean).
    """
    keys = [by] if isinstance(by, str) else list(by)
    missing = [c for c in [*keys, x, y] if c not in curves.columns]
    if missing:
        raise ValueError(f"curve_band: missing columns {', '.join(missing)}")
    columns = [*keys, x, "mean", "low", "high", "seeds"]
    points = curves.loc[curves[y].notna()]
    if "seed" in points.columns:
        repeated = points.duplicated(subset=[*keys, x, "seed"], keep=False)
        if repeated.any():
            first = points.loc[repeated].iloc[0]
            where = ", ".join(f"{k}={first[k]}" for k in [*keys, x, "seed"])
            raise ValueError(f"curve_band: more than one value with {where}")
    if points.empty:
        return pd.DataFrame(columns=columns)
    rows: list[dict[str, Any]] = []
    for group, frame in points.groupby([*keys, x], sort=True):
        values = frame[y].to_numpy(dtype=float)
        mean = float(values.mean())
        if values.size < 2:
            low = high = mean
        else:
            low, high = bootstrap_ci(values, "mean", confidence, n_resamples, seed)
        point = dict(zip([*keys, x], group, strict=True))
        rows.append({**point, "mean": mean, "low": low, "high": high, "seeds": int(values.size)})
    band = pd.DataFrame(rows, columns=columns)
    band["seeds"] = band["seeds"].astype(int)
    return band


def _sample(x: Sequence[float] | np.ndarray) -> np.ndarray:
    values = np.asarray(x, dtype=float).ravel()
    if np.isnan(values).any():
        raise ValueError("the sample contains NaN; drop missing runs first")
    return values


def _statistic(name: str) -> Callable[..., Any]:
    if name == "mean":
        return _mean
    if name == "iqm":
        return _iqm
    raise ValueError(f"statistic must be 'mean' or 'iqm', got {name!r}")


def _mean(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis)


def _iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return _scipy_stats.trim_mean(x, 0.25, axis=axis)


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
