"""The run's tables: one explicit Parquet schema each; metrics long (one row per id and metric), read wide."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from prefmorl_cli.config import TrainConfig
from prefmorl_cli.experiment.errors import StoreError
from prefmorl_cli.experiment.errors import one_line as _one_line
from prefmorl_cli.tasks import task_of

SCHEMAS: dict[str, pa.Schema] = {
    "episodes": pa.schema(
        [
            pa.field("env_step", pa.int64(), nullable=False),
            pa.field("episode", pa.int64(), nullable=False),
            pa.field("env", pa.int64(), nullable=False),
            pa.field("deliveries", pa.float64(), nullable=False),
            pa.field("charges", pa.float64(), nullable=False),
            pa.field("pickups", pa.float64(), nullable=False),
            pa.field("crashed", pa.bool_(), nullable=False),
            pa.field("length", pa.int64(), nullable=False),
            pa.field("epsilon", pa.float64(), nullable=False),
        ]
    ),
    # Long tables: `value` may be NaN (e.g. holdout accuracy with no strict pair), stored as null.
    "weights": pa.schema(
        [
            pa.field("env_step", pa.int64(), nullable=False),
            pa.field("update", pa.int64(), nullable=False),
            pa.field("metric", pa.string(), nullable=False),
            pa.field("value", pa.float64()),
        ]
    ),
    "evals": pa.schema(
        [
            pa.field("env_step", pa.int64(), nullable=False),
            pa.field("metric", pa.string(), nullable=False),
            pa.field("value", pa.float64()),
        ]
    ),
}


_KINDS = {"float": pa.float64(), "bool": pa.bool_()}


def episodes_schema(config: TrainConfig) -> pa.Schema:
    """The episodes table of a run: the ids, the task's columns (`Task.episode_columns`: by default the
    return of each objective by name, `success` where the task defines it, and `terminated`), the
    length and epsilon."""
    task = task_of(config)
    fields = [pa.field(name, _KINDS[kind], nullable=False) for name, kind in task.episode_columns()]
    head = [pa.field(name, pa.int64(), nullable=False) for name in ("env_step", "episode", "env")]
    tail = [
        pa.field("length", pa.int64(), nullable=False),
        pa.field("epsilon", pa.float64(), nullable=False),
    ]
    return pa.schema(head + fields + tail)


#: The id columns of each long table: `to_wide(run.read_table(name), ID_COLUMNS[name])`.
ID_COLUMNS: dict[str, tuple[str, ...]] = {"weights": ("env_step", "update"), "evals": ("env_step",)}


def to_long(frame: pd.DataFrame, id_columns: Sequence[str]) -> pd.DataFrame:
    """One row per (id, metric): the id columns (int64), `metric` (str) and `value` (float64).

    Every column that is not an id column is a metric and must be numeric (bools become 0/1);
    NaN values are kept. Rows come out in the frame's order, each row's metrics in column order.
    A frame without columns (no records at all) gives an empty long table.
    """
    ids = list(id_columns)
    if frame.columns.empty:
        return _long_frame({c: np.zeros(0, np.int64) for c in ids}, np.zeros(0, object), np.zeros(0))
    missing = [c for c in ids if c not in frame.columns]
    if missing:
        raise StoreError(f"cannot make a long table: no id column {', '.join(missing)}")
    metrics = [c for c in frame.columns if c not in ids]
    try:
        values = frame[metrics].to_numpy(dtype=np.float64, na_value=np.nan)
    except (TypeError, ValueError) as exc:
        raise StoreError(f"cannot make a long table: a metric is not numeric ({_one_line(exc)})") from None
    id_values = {c: _int_column(frame[c]) for c in ids}
    repeated = {c: np.repeat(v, len(metrics)) for c, v in id_values.items()}
    names = np.tile(np.asarray(metrics, dtype=object), len(frame))
    return _long_frame(repeated, names, values.reshape(-1))


def _int_column(column: pd.Series) -> np.ndarray:
    """The values of an id column as int64; StoreError unless every one is a whole number."""
    try:
        values = pd.to_numeric(column).to_numpy()
    except (TypeError, ValueError) as exc:
        raise StoreError(f"cannot make a long table: id column {column.name} ({_one_line(exc)})") from None
    with np.errstate(invalid="ignore"):  # NaN casts to garbage, caught by the comparison below
        ints = values.astype(np.int64)
    if not np.array_equal(ints, values):
        raise StoreError(f"cannot make a long table: id column {column.name} holds non-integers")
    return ints


def _long_frame(ids: dict[str, np.ndarray], metrics: np.ndarray, values: np.ndarray) -> pd.DataFrame:
    columns: dict[str, Any] = dict(ids)
    columns["metric"] = pd.array(metrics, dtype="str")
    columns["value"] = values.astype(np.float64)
    return pd.DataFrame(columns)


def to_wide(long_frame: pd.DataFrame, id_columns: Sequence[str]) -> pd.DataFrame:
    """One column per metric (float64, in order of first appearance) next to the id columns (int64).

    Rows are sorted by the id columns in the order given (env_step, then update). An (id, metric)
    seen twice is a StoreError: the long table is not what the store writes.
    """
    ids = list(id_columns)
    missing = [c for c in [*ids, "metric", "value"] if c not in long_frame.columns]
    if missing:
        raise StoreError(f"cannot make a wide table: no column {', '.join(missing)}")
    if long_frame.empty:
        return pd.DataFrame({c: np.zeros(0, np.int64) for c in ids})
    try:
        wide = long_frame.pivot(index=ids, columns="metric", values="value")
    except ValueError as exc:
        raise StoreError(f"cannot make a wide table: {_one_line(exc)}") from None
    order = list(pd.unique(long_frame["metric"]))
    wide = wide[order].astype(np.float64).reset_index().rename_axis(columns=None)
    wide = wide.sort_values(ids, kind="stable").reset_index(drop=True)
    return wide.astype({c: np.int64 for c in ids})


def tables_from_frames(
    frames: Mapping[str, pd.DataFrame], episodes: pa.Schema | None = None
) -> dict[str, pd.DataFrame]:
    """The stored tables of `TrainResult.frames()`: episodes as they are, W updates and evals made long.

    W updates get an `update` column counting them from 0 in record order; a method without W
    (empty frame) gives an empty table, so every run has all three tables. `episodes` is the
    episodes table's schema (default: Efficient Delivery's), for a run without finished episodes.
    """
    episode_frame = frames["episodes"]
    if episode_frame.columns.empty:
        episode_frame = (episodes or SCHEMAS["episodes"]).empty_table().to_pandas()
    weights = frames["weight_updates"]
    if not weights.columns.empty:
        weights = weights.copy()
        weights.insert(1, "update", np.arange(len(weights), dtype=np.int64))
    return {
        "episodes": episode_frame,
        "weights": to_long(weights, ID_COLUMNS["weights"]),
        "evals": to_long(frames["evals"], ID_COLUMNS["evals"]),
    }


def check_columns(frame: Any, schema: pa.Schema, error: Callable[[str], StoreError]) -> None:
    if not isinstance(frame, pd.DataFrame):
        raise error(f"expected a DataFrame, got {type(frame).__name__}")
    columns = [str(c) for c in frame.columns]
    missing = [c for c in schema.names if c not in columns]
    extra = [c for c in columns if c not in schema.names]
    if missing:
        raise error(f"missing column(s) {', '.join(missing)}")
    if extra:
        raise error(f"unexpected column(s) {', '.join(extra)}")
    if len(set(columns)) != len(columns):
        raise error("duplicate column names")
