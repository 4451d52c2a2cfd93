"""Statistics over seeds: intervals whose coverage holds at the 3 to 10 seeds a configuration has.

A run's final score is one number, so a configuration trained on n seeds is a sample of n values,
and at n = 3-10 the interval method decides whether a "95%" interval means 95%:

- The mean gets the Student-t interval, mean +- t(n-1) s / sqrt(n) (`mean_ci`). It is exact for
  normal scores and close to its level for moderately skewed ones.
- A difference of means gets Welch's interval (`difference_ci`): the two configurations are
  different runs (not pairs), with variances of their own, on the Welch-Satterthwaite degrees of
  freedom.
- The probability of improvement P(X > Y) that rliable reports, the chance that a run of one
  configuration beats a run of the other (`probability_of_improvement`), is the Mann-Whitney U
  statistic divided by n m (ties count one half). Its interval is the score (Wilson) interval for
  the largest variance the estimate can have whatever the two distributions, p (1 - p) / min(n, m)
  for continuous scores (van Dantzig 1951; Birnbaum 1956 built intervals on it): conservative, but
  a bootstrap over 3-5 seeds, or a score interval on the Hanley-McNeil variance, covers far less
  than it claims. Below 3 seeds a side even this bound's normal approximation falls short, so P
  has no interval there.
- The interquartile mean (IQM, `iqm`) is reported without an interval. Below 8 values the 25%-trimmed
  mean drops at most one value from each end, so it is nearly the median of a handful of values,
  and no interval with honest coverage exists in general at these n: the percentile bootstrap
  undercovers (with 3 values it can only resample those three), and the usual trimmed-mean
  t interval (Tukey-McLaughlin, winsorised variance) covers less than 93% at 5 normal seeds.

The percentile bootstrap (`bootstrap_ci`) undercovers at these n (a nominal 95% interval over 5
seeds covers the mean about 84% of the time); it is kept for what it is right for: many values
within one run, such as the hundred evaluation episodes behind a run's score.
`tests/test_statistics.py` measures the coverage of every interval `compare` prints.

Each interval function takes one sample, or a stack of samples along the last axis (the same
count each) and then returns arrays of the leading shape. A sample with too few values has the
interval (nan, nan); one without spread has the zero-width interval at its estimate.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np
import pandas as pd
from scipy import stats as _scipy_stats

__all__ = [
    "bootstrap_ci",
    "compare_table",
    "curve_band",
    "difference_ci",
    "iqm",
    "mean_ci",
    "probability_of_improvement",
]

Statistic = Literal["mean", "iqm"]
ArrayLike = Sequence[float] | np.ndarray

#: Fewest values per side for which the interval of P(X > Y) is given (see the module docstring).
MIN_IMPROVEMENT_SEEDS = 3

#: The keyword `scipy.stats.bootstrap` takes for its generator: `rng` since scipy 1.15, `random_state` before.
_RNG_KEYWORD = "rng" if "rng" in inspect.signature(_scipy_stats.bootstrap).parameters else "random_state"


def iqm(x: ArrayLike) -> float:
    """Interquartile mean: the mean after dropping the lowest and highest 25% of the values.

    It has no interval here: at 3-10 values none covers honestly (see the module docstring).
    """
    values = _sample(x)
    if values.size == 0:
        return float("nan")
    return float(_scipy_stats.trim_mean(values, 0.25))


def mean_ci(x: ArrayLike, confidence: float = 0.95) -> tuple[Any, Any]:
    """Student-t interval of the mean of `x` (or of each sample of a stack along the last axis).

    (nan, nan) for fewer than two values; (v, v) when every value is v.
    """
    values = _stack(x)
    _check_confidence(confidence)
    n = values.shape[-1]
    mean = values.mean(axis=-1) if n else np.full(values.shape[:-1], np.nan)
    if n < 2:
        nan = np.full(values.shape[:-1], np.nan)
        return _out(nan), _out(nan)
    half = _t_quantile(confidence, n - 1) * values.std(axis=-1, ddof=1) / np.sqrt(n)
    return _out(mean - half), _out(mean + half)


def difference_ci(x: ArrayLike, y: ArrayLike, confidence: float = 0.95) -> tuple[Any, Any, Any]:
    """The difference mean(x) - mean(y) and its Welch interval (or those of each pair of a stack).

    The two samples are independent runs with variances of their own (different seeds are
    different runs, not pairs). Welch's interval is weakest when the sample with fewer seeds has
    the larger spread (3 noisy seeds against 10 steady ones cover a little under 93%). The interval
    is (nan, nan) when either sample has fewer than two values, and zero-width when both are constant.
    """
    a, b = _stack(x), _stack(y)
    _check_confidence(confidence)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    nan = np.full(shape, np.nan)
    na, nb = a.shape[-1], b.shape[-1]
    if na == 0 or nb == 0:
        return _out(nan), _out(nan), _out(nan)
    diff = np.broadcast_to(a.mean(axis=-1) - b.mean(axis=-1), shape)
    if na < 2 or nb < 2:
        return _out(diff), _out(nan), _out(nan)
    va = a.var(axis=-1, ddof=1) / na
    vb = b.var(axis=-1, ddof=1) / nb
    se2 = np.broadcast_to(va + vb, shape)
    spread = se2 > 0
    # Welch-Satterthwaite degrees of freedom, from each side's share of the variance so that tiny
    # variances cannot underflow when squared; with no spread at all the interval is the point.
    with np.errstate(divide="ignore", invalid="ignore"):
        share_a, share_b = va / se2, vb / se2
        df = 1.0 / (share_a**2 / (na - 1) + share_b**2 / (nb - 1))
    half = np.where(spread, _t_quantile(confidence, np.where(spread, df, 1.0)) * np.sqrt(se2), 0.0)
    return _out(diff), _out(diff - half), _out(diff + half)


def probability_of_improvement(x: ArrayLike, y: ArrayLike, confidence: float = 0.95) -> tuple[Any, Any, Any]:
    """P(X > Y): the share of (x, y) pairs in which the x run scores more (ties count 1/2), with
    its interval (or those of each pair of samples of a stack).

    The estimate is `scipy.stats.mannwhitneyu(x, y).statistic / (n m)`. The interval is the
    Wilson score interval on the variance bound p (1 - p) / min(n, m), which holds for any two
    distributions; it is (nan, nan) when either sample has fewer than `MIN_IMPROVEMENT_SEEDS`
    values (too few for the bound's normal approximation to cover what it claims).
    """
    a, b = _stack(x), _stack(y)
    _check_confidence(confidence)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    nan = np.full(shape, np.nan)
    if a.shape[-1] == 0 or b.shape[-1] == 0:
        return _out(nan), _out(nan), _out(nan)
    above = a[..., :, None] > b[..., None, :]
    tied = a[..., :, None] == b[..., None, :]
    p = np.broadcast_to((above.mean(axis=(-2, -1)) + 0.5 * tied.mean(axis=(-2, -1))), shape)
    n = min(a.shape[-1], b.shape[-1])
    if n < MIN_IMPROVEMENT_SEEDS:
        return _out(p), _out(nan), _out(nan)
    z2 = _scipy_stats.norm.ppf(0.5 + confidence / 2) ** 2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = np.sqrt(z2) / (1 + z2 / n) * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return _out(p), _out(np.maximum(centre - half, 0.0)), _out(np.minimum(centre + half, 1.0))


def bootstrap_ci(
    x: ArrayLike,
    statistic: Statistic = "mean",
    confidence: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean or IQM of `x`, for many values within one run
    (e.g. its evaluation episodes); across 3-10 seeds it undercovers: use `mean_ci` there.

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


def compare_table(
    final: pd.DataFrame,
    group_by: Sequence[str] = ("method", "objectives", "gamma"),
    baseline: str = "dqn",
    *,
    baseline_key: str = "method",
    value: str = "deliveries",
    confidence: float = 0.95,
    match: Mapping[str, str] | None = None,
) -> pd.DataFrame:
    """One row per configuration: seeds, the mean with its t interval, the IQM, and the difference
    to a baseline with Welch's interval and the probability of improvement over it with its interval.

    `final` has one row per run with the `group_by` columns, `seed` and `value` (the run's final
    mean evaluation deliveries); runs whose value is missing (NaN) are left out. A configuration may
    hold each seed once: a repeated seed would count one run twice.

    The baseline of a group is every run with `baseline_key == baseline` (by default method == "dqn")
    that agrees with it on the other group keys; a method baseline ignores "objectives" as well (for
    the default keys: the dqn runs with the same gamma; dqn ignores the objectives setting, so its
    runs are pooled whatever it says). Column `diff_vs_<baseline>` is mean(group) - mean(baseline)
    with its interval in `diff_low`, `diff_high`; `p_gt_<baseline>` is P(group run > baseline run)
    with its interval in `p_low`, `p_high` (nan below `MIN_IMPROVEMENT_SEEDS` seeds a side). The
    baseline's own rows have 0.0 and 0.5 with nan intervals, and groups without a baseline have nan
    throughout. The IQM has no interval (see the module docstring). `match` maps a group key to a
    column of `final` whose value (the group's first run's) the baseline runs' key must equal instead
    of the group's own: `{"variant": "baseline_variant"}` matches pmorl runs of the defaults' W with
    the baseline runs of their variant under the paper's W, since a baseline has no W.
    """
    keys = list(group_by)
    if baseline_key not in keys:
        raise ValueError(f"group_by must include {baseline_key!r} to find the baseline of each group")
    per_run = list(dict.fromkeys([*keys, "seed"]))  # grouping by seed lists every run on its own
    match = dict(match or {})
    required = [*per_run, value, *[c for c in match.values() if c not in per_run]]
    missing = [c for c in required if c not in final.columns]
    if missing:
        raise ValueError(f"compare_table: missing columns {', '.join(missing)}")
    diff_col, p_col = f"diff_vs_{baseline}", f"p_gt_{baseline}"
    columns = [*keys, "seeds", "mean", "mean_low", "mean_high", "iqm", diff_col, "diff_low", "diff_high",
               p_col, "p_low", "p_high"]  # fmt: skip
    runs = final.loc[final[value].notna(), required]
    repeated = runs.duplicated(subset=per_run, keep=False)
    if repeated.any():
        first = runs.loc[repeated].iloc[0]
        where = ", ".join(f"{k}={first[k]}" for k in per_run)
        raise ValueError(f"compare_table: more than one run with {where}")
    if runs.empty:
        return pd.DataFrame(columns=columns)

    # dqn sees one objective whatever the setting says, so a method baseline ignores objectives.
    ignored = (baseline_key, "objectives") if baseline_key == "method" else (baseline_key,)
    match_keys = [k for k in keys if k not in ignored]
    is_baseline = runs[baseline_key].astype(str) == str(baseline)
    rows: list[dict[str, Any]] = []
    for group, frame in runs.groupby(keys, sort=True):
        label = dict(zip(keys, group, strict=True))
        values = frame[value].to_numpy(dtype=float)
        row: dict[str, Any] = {**label, "seeds": int(values.size)}
        row["mean"] = float(values.mean())
        row["mean_low"], row["mean_high"] = mean_ci(values, confidence)
        row["iqm"] = iqm(values)
        if str(label[baseline_key]) == str(baseline):
            row[diff_col], row["diff_low"], row["diff_high"] = 0.0, float("nan"), float("nan")
            row[p_col], row["p_low"], row["p_high"] = 0.5, float("nan"), float("nan")
        else:
            mask = is_baseline.copy()
            for k in match_keys:
                mask &= runs[k] == (frame[match[k]].iloc[0] if k in match else label[k])
            reference = runs.loc[mask, value].to_numpy(dtype=float)
            row[diff_col], row["diff_low"], row["diff_high"] = difference_ci(values, reference, confidence)
            row[p_col], row["p_low"], row["p_high"] = probability_of_improvement(
                values, reference, confidence
            )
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
) -> pd.DataFrame:
    """Mean over seeds of `y` at every (by..., x) and the Student-t interval of that mean.

    Each row of `curves` is one seed's value at one point; when a `seed` column is present a seed may
    appear only once per point. Columns of the result: by..., x, mean, low, high, seeds, sorted by
    (by..., x). With a single seed the band collapses to the mean (low = high = mean).
    """
    keys = [by] if isinstance(by, str) else list(by)
    missing = [c for c in [*keys, x, y] if c not in curves.columns]
    if missing:
        raise ValueError(f"curve_band: missing columns {', '.join(missing)}")
    _check_confidence(confidence)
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
    band = points.groupby([*keys, x], sort=True)[y].agg(mean="mean", sd="std", seeds="size").reset_index()
    n = band["seeds"].to_numpy()
    spread = np.where(n > 1, band["sd"].to_numpy(dtype=float), 0.0)
    half = _t_quantile(confidence, np.maximum(n - 1, 1)) * spread / np.sqrt(n)
    band["low"], band["high"] = band["mean"] - half, band["mean"] + half
    band["seeds"] = band["seeds"].astype(int)
    return band[columns]


def _t_quantile(confidence: float, df: Any) -> Any:
    """The two-sided Student-t critical value at `confidence` for `df` degrees of freedom."""
    return _scipy_stats.t.ppf(0.5 + confidence / 2, df)


def _sample(x: ArrayLike) -> np.ndarray:
    values = np.asarray(x, dtype=float).ravel()
    if np.isnan(values).any():
        raise ValueError("the sample contains NaN; drop missing runs first")
    return values


def _stack(x: ArrayLike) -> np.ndarray:
    """One sample as a 1-d array, or a stack of samples along the last axis, without NaN."""
    values = np.asarray(x, dtype=float)
    if values.ndim == 0:
        values = values.reshape(1)
    if np.isnan(values).any():
        raise ValueError("the sample contains NaN; drop missing runs first")
    return values


def _out(value: np.ndarray) -> Any:
    """A float for one sample, an array for a stack."""
    value = np.asarray(value, dtype=float)
    return float(value) if value.ndim == 0 else value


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
