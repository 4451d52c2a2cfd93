"""The run store: one folder per run, `runs/<run-id>/`, holding everything a later command needs.

A run folder holds:

* `manifest.json`: the run id, the config (`to_dict(TrainConfig)` verbatim), the seed, library
  versions, the git commit of the source tree, times, status, error and the final eval summary.
  It is written first, so a folder without one is not a run.
* `episodes.parquet`: one row per finished training episode, fixed wide columns.
* `weights.parquet` and `evals.parquet`: metrics in long format, one row per (id, metric), so a new
  metric is new rows and never a new column, and every file of a table has one explicit schema.
* `checkpoint.pt`: the trained agent of a finished run: `torch.save` of state dicts, tensors and
  plain values, read with `torch.load(weights_only=True)`.
* `checkpoints/step-<env step>.pt` while a run is unfinished: the whole training state (networks,
  optimisers, both buffers, the envs, every generator, the metrics so far), from which an
  interrupted run resumes bit for bit. The two newest are kept; they are removed once the run
  finishes.

The manifest's `status` goes running -> finished | failed | killed; while running, the process
refreshes `heartbeat` (and `env_step`) every few seconds, so a run that stopped beating without a
final status (its process was SIGKILLed, the machine died) is reported as "crashed". A process
works in a run only while holding its lock, `<runs dir>/.locks/<run id>.lock` (an `flock`, freed by
the kernel when the process dies, however it dies).

A checkpoint is committed in this order: the checkpoint file, then the metrics tables up to its step,
then the manifest; so a stored metric always has its checkpoint, and the newest checkpoint that
loads is the point to resume from (a corrupt newer one is reported and skipped).

Every file is written atomically: to a dot-prefixed temp file in the same folder, flushed and
fsynced, then moved over the target with `os.replace`, so a reader sees the old file or the new one,
never half of one, and globs (which skip dot files) never see the temp file.

Every failure a user can cause or meet (missing, corrupt or unwritable files, a bad name) is a
`StoreError` with a one-line message naming the run folder.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from prefmorl_cli.config import FORMER_SECTIONS, TrainConfig, identity_of, to_dict
from prefmorl_cli.experiment.atomic import atomic_write, fsync_dir, json_bytes, signals_deferred, temp_path
from prefmorl_cli.experiment.errors import StoreError
from prefmorl_cli.experiment.errors import one_line as _one_line
from prefmorl_cli.experiment.ids import (
    DERIVED_ID,
    SAFE_ID,
    check_run_id,
    config_hash,
    derived_id,
    hash_of,
    run_id_for,
)
from prefmorl_cli.experiment.locks import LOCKS, RunLock, RunLocked
from prefmorl_cli.experiment.provenance import compute_kernels, git_commit, library_versions
from prefmorl_cli.experiment.tables import (
    ID_COLUMNS,
    SCHEMAS,
    check_columns,
    episodes_schema,
    tables_from_frames,
    to_long,
    to_wide,
)
from prefmorl_cli.tasks import (
    TaskError,
    check_config,
    config_from_dict,
    resolve,
    task_label,
    task_of,
    task_versions,
)

# The store's concerns live in their own modules (ids, tables, atomic, locks, provenance); the names
# every reader imports from here stay importable from here.
__all__ = [
    "ID_COLUMNS",
    "LOCKS",
    "atomic_write",
    "check_run_id",
    "config_hash",
    "derived_id",
    "episodes_schema",
    "git_commit",
    "library_versions",
    "signals_deferred",
    "temp_path",
    "RUN_TABLES",
    "SCHEMAS",
    "STATUSES",
    "Run",
    "RunLock",
    "RunLocked",
    "RunRow",
    "StoreError",
    "is_stale",
    "run_row",
    "create_run",
    "list_runs",
    "open_run",
    "resolve_runs",
    "run_id_for",
    "tables_from_frames",
    "to_long",
    "to_wide",
]


MANIFEST = "manifest.json"
CHECKPOINT = "checkpoint.pt"
CHECKPOINTS = "checkpoints"
KEEP_CHECKPOINTS = 2
RUN_TABLES: tuple[str, ...] = ("episodes", "weights", "evals")
STATUSES: tuple[str, ...] = ("running", "finished", "failed", "killed")
#: A running run whose heartbeat is older than this is shown as crashed (it beats every few seconds).
STALE_AFTER_S = 60.0
HEARTBEAT_EVERY_S = 5.0
MANIFEST_KEYS: tuple[str, ...] = (
    "run_id",
    "config",
    "seed",
    "versions",
    "git_commit",
    "created",
    "started",
    "ended",
    "status",
    "error",
    "summary",
)


# -- one run ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """A run folder. `run_id` is the folder name, the name `resolve_runs` accepts."""

    path: Path
    run_id: str

    def __str__(self) -> str:
        return str(self.path)

    def _error(self, message: str) -> StoreError:
        return StoreError(f"{self.path}: {message}")

    # manifest

    @property
    def manifest(self) -> dict[str, Any]:
        """The manifest as stored, read fresh on every access."""
        file = self.path / MANIFEST
        try:
            text = file.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise self._error(f"{MANIFEST} is missing") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise self._error(f"cannot read {MANIFEST} ({_one_line(exc)})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise self._error(f"{MANIFEST} is not valid JSON ({exc})") from None
        _check_manifest(data, self._error)
        return data

    @property
    def config(self) -> TrainConfig:
        """The run's config, rebuilt from the manifest only (never from flags)."""
        manifest = self.manifest
        stored_config = manifest["config"]
        try:
            config = config_from_dict(stored_config)
            check_config(config, env=False)
        except (TypeError, ValueError) as exc:
            raise self._error(f"{MANIFEST} has an invalid config ({_one_line(exc)})") from None
        # A config edited since the run was made would pass for the run: it must hash to what the run
        # stored (every run made since the hash is stored, `--name`d ones too) and to a derived id.
        # A config of the layout before the task model is hashed as stored (it is the layout its id
        # hashed); its conversion is checked to run the same (`run_id_for` gives it the same id or,
        # for spellings the old layout told apart, an id of the same training).
        former = isinstance(stored_config, dict) and any(key in stored_config for key in FORMER_SECTIONS)
        digest = hash_of(identity_of(stored_config)) if former else config_hash(config)
        stored = manifest.get("config_hash")
        if stored is not None and stored != digest:
            raise self._error(f"{MANIFEST} holds a config that does not hash to the run's config_hash")
        if DERIVED_ID.fullmatch(self.run_id):
            try:
                expected = derived_id(resolve(config))  # a config stored with settings left open
            except TaskError:
                expected = derived_id(config)  # a task this process cannot make: as stored
            same_kind = expected.rsplit("-", 1)[0] == self.run_id.rsplit("-", 1)[0]
            as_stored = former and same_kind and self.run_id.endswith(f"-{digest[:8]}")
            if expected != self.run_id and not as_stored:
                raise self._error(f"{MANIFEST} holds a config whose run id is {expected}, not this run's")
        return config

    @property
    def status(self) -> str:
        """ "running", "finished", "failed" or "killed", as stored (see `RunRow.status` for "crashed")."""
        return self.manifest["status"]

    def _update_manifest(self, **changes: Any) -> None:
        manifest = self.manifest
        manifest.update(changes)
        self._write_manifest(manifest)

    def _write_manifest(self, manifest: dict[str, Any]) -> None:
        try:
            payload = json_bytes(manifest)
        except (TypeError, ValueError) as exc:
            raise self._error(f"cannot write {MANIFEST} ({_one_line(exc)})") from None
        self._atomic(MANIFEST, lambda handle: handle.write(payload))

    def mark_started(self) -> None:
        """Status "running" from now, by this process; clears the end time and error of an earlier attempt."""
        now = _now()
        attempts = int(self.manifest.get("attempts") or 0) + 1
        self._update_manifest(
            status="running",
            started=now,
            ended=None,
            error=None,
            heartbeat=now,
            attempts=attempts,
            pid=os.getpid(),
            host=socket.gethostname(),
        )

    def beat(self, env_step: int) -> None:
        """Refresh the heartbeat of a running run, with the env steps done so far."""
        self._update_manifest(heartbeat=_now(), env_step=int(env_step))

    def mark_finished(self, summary: Mapping[str, Any]) -> None:
        """Status "finished" with the final eval metrics (non-finite numbers are stored as null)."""
        self._update_manifest(status="finished", ended=_now(), error=None, summary=_plain(dict(summary)))

    def mark_failed(self, error: str) -> None:
        """Status "failed" with the error message."""
        self._update_manifest(status="failed", ended=_now(), error=str(error))

    def mark_killed(self, reason: str) -> None:
        """Status "killed" (SIGTERM, Ctrl-C): the last checkpoint stays the point to resume from."""
        self._update_manifest(status="killed", ended=_now(), error=str(reason))

    # tables

    def schema(self, name: str) -> pa.Schema:
        """The schema of table `name` in this run (the episodes table's depends on the run's task)."""
        return episodes_schema(self.config) if name == "episodes" else SCHEMAS[name]

    def table_path(self, name: str) -> Path:
        """Where table `name` is stored; StoreError for a name that is not in RUN_TABLES."""
        if name not in RUN_TABLES:
            raise self._error(f"unknown table {name!r}; expected one of {', '.join(RUN_TABLES)}")
        return self.path / f"{name}.parquet"

    def write_table(self, name: str, frame: pd.DataFrame) -> None:
        """Replace table `name` with `frame`, whose columns must be exactly the table's schema."""
        path = self.table_path(name)
        schema = self.schema(name)
        check_columns(frame, schema, lambda msg: self._error(f"cannot write {name}: {msg}"))
        try:
            table = pa.Table.from_pandas(frame[schema.names], schema=schema, preserve_index=False)
        except (pa.ArrowException, TypeError, ValueError) as exc:
            raise self._error(f"cannot write {name}: {_one_line(exc)}") from None
        self._atomic(path.name, lambda handle: pq.write_table(table, handle))

    def read_table(self, name: str) -> pd.DataFrame:
        """Table `name` as stored (long for weights and evals); StoreError if missing or corrupt."""
        path = self.table_path(name)
        if not path.is_file():
            raise self._error(f"{path.name} is missing")
        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError) as exc:
            raise self._error(f"{path.name} is corrupt ({_one_line(exc)})") from None
        expected = self.schema(name)
        if not table.schema.equals(expected):
            raise self._error(f"{path.name} has columns {', '.join(table.schema.names)}, not the schema")
        return table.to_pandas()

    # checkpoint

    def save_checkpoint(self, state: Mapping[str, Any]) -> None:
        """Save the trained agent: state dicts, tensors, NumPy arrays (stored as tensors) and plain values."""
        self._save_state(CHECKPOINT, state)

    def load_checkpoint(self) -> dict[str, Any]:
        """The dict passed to `save_checkpoint`, on the CPU."""
        return self._load_state(self.path / CHECKPOINT)

    def save_resume_point(self, env_step: int, state: Mapping[str, Any]) -> None:
        """Save a training state to resume from at `env_step`; only the newest two are kept."""
        folder = self.path / CHECKPOINTS
        try:
            folder.mkdir(exist_ok=True)
        except OSError as exc:
            raise self._error(f"cannot write {CHECKPOINTS}/ ({_one_line(exc)})") from None
        self._save_state(f"{CHECKPOINTS}/step-{int(env_step):012d}.pt", state)
        for old in self.resume_points()[KEEP_CHECKPOINTS:]:
            old[1].unlink(missing_ok=True)

    def resume_points(self) -> list[tuple[int, Path]]:
        """(env step, file) of the stored training states, newest first."""
        folder = self.path / CHECKPOINTS
        if not folder.is_dir():
            return []
        points = []
        for file in folder.glob("step-*.pt"):  # glob skips the dot-prefixed temp files
            match = re.fullmatch(r"step-(\d+)\.pt", file.name)
            if match:
                points.append((int(match.group(1)), file))
        return sorted(points, reverse=True)

    def load_resume_point(self) -> tuple[int, dict[str, Any], list[str]] | None:
        """The newest training state that loads: (env step, state, problems with newer ones), or None."""
        problems: list[str] = []
        for step, file in self.resume_points():
            try:
                return step, self._load_state(file), problems
            except StoreError as exc:
                problems.append(str(exc))
        return None

    def clear_resume_points(self) -> None:
        """Remove the training states (a finished run keeps only its agent in `checkpoint.pt`)."""
        _remove_quietly(self.path / CHECKPOINTS)

    def _save_state(self, filename: str, state: Mapping[str, Any]) -> None:
        if not isinstance(state, Mapping):
            raise self._error(f"a checkpoint is a dict, got {type(state).__name__}")
        state = _tensors(state)
        problem = _not_plain(state, "state")
        if problem:
            raise self._error(f"cannot save checkpoint: {problem}")
        self._atomic(filename, lambda handle: torch.save(dict(state), handle))

    def _load_state(self, path: Path) -> dict[str, Any]:
        name = str(path.relative_to(self.path))
        if not path.is_file():
            raise self._error(f"{name} is missing")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch.load raises many types (pickle, zip, runtime) on a bad file
            raise self._error(f"{name} is corrupt ({_one_line(exc)})") from None
        if not isinstance(state, dict):
            raise self._error(f"{name} holds a {type(state).__name__}, not a dict")
        return state

    def _atomic(self, filename: str, write: Callable[[IO[bytes]], Any]) -> None:
        try:
            atomic_write(self.path / filename, write)
        except OSError as exc:
            raise self._error(f"cannot write {filename} ({_one_line(exc)})") from None


def _check_manifest(data: Any, error: Callable[[str], StoreError]) -> None:
    if not isinstance(data, dict):
        raise error(f"{MANIFEST} is not a JSON object")
    missing = [key for key in MANIFEST_KEYS if key not in data]
    if missing:
        raise error(f"{MANIFEST} lacks {', '.join(missing)}")
    if data["status"] not in STATUSES:
        raise error(f"{MANIFEST} has an unknown status {data['status']!r}")


_PLAIN = (str, int, float, bool, type(None), torch.Tensor)


def _tensors(value: Any) -> Any:
    """A copy of `value` with NumPy arrays as tensors and NumPy scalars as Python ones.

    `torch.load(weights_only=True)` refuses NumPy objects; tensors made from arrays come back
    bit for bit with the same dtype, which is what a bit-exact resume needs.
    """
    if isinstance(value, Mapping):
        return {k: _tensors(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_tensors(v) for v in value)
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.array(value, copy=True, order="C"))
    if isinstance(value, np.generic):
        return value.item()
    return value


def _not_plain(value: Any, where: str) -> str | None:
    """Where `value` holds something `torch.load(weights_only=True)` would refuse, else None."""
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str | int):
                return f"{where} has a {type(key).__name__} key"
            problem = _not_plain(item, f"{where}.{key}")
            if problem:
                return problem
        return None
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            problem = _not_plain(item, f"{where}[{i}]")
            if problem:
                return problem
        return None
    if isinstance(value, _PLAIN):
        return None
    return f"{where} is a {type(value).__name__}; save state dicts, tensors and plain values"


def _plain(value: Any) -> Any:
    """JSON-ready copy: NumPy scalars become Python ones, NaN and infinities become None."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# -- creating and finding runs ---------------------------------------------------------------------


def new_manifest(run_id: str, config: TrainConfig) -> dict[str, Any]:
    """The manifest of a run that has just been created: status "running", not yet started."""
    return {
        "run_id": run_id,
        "config": to_dict(config),
        "config_hash": config_hash(config),
        "seed": config.seed,
        "versions": {**library_versions(), **task_versions(config)},
        "kernels": compute_kernels(),
        "git_commit": git_commit(),
        "created": _now(),
        "started": None,
        "ended": None,
        "status": "running",
        "error": None,
        "summary": None,
        "heartbeat": None,
        "env_step": 0,
        "attempts": 0,
        "pid": os.getpid(),
        "host": socket.gethostname(),
    }


def create_run(
    runs_dir: Path, config: TrainConfig, run_id: str | None = None, overwrite: bool = False
) -> Run:
    """Create `runs_dir/<run_id>/` with its manifest (the id defaults to `run_id_for(config)`).

    The folder is built under a dot-prefixed temp name and moved into place, so a run folder never
    exists without a manifest. With `overwrite`, an existing folder is moved aside, the new one moved
    in, and only then the old one deleted: a failure midway leaves the old run or the new one.
    """
    runs_dir = Path(runs_dir)
    try:
        config = resolve(config)  # stored as it runs: what the config leaves open is the task's
        check_config(config, env=False)
    except ValueError as exc:
        raise StoreError(f"invalid config: {exc}") from None
    run_id = run_id_for(config) if run_id is None else run_id
    check_run_id(run_id)
    final = runs_dir / run_id
    if (final.exists() or final.is_symlink()) and not overwrite:
        raise StoreError(f"run {run_id} already exists in {runs_dir}; pass --overwrite to replace it")
    _ensure_writable_dir(runs_dir)
    building = runs_dir / f".{run_id}.tmp-{os.getpid()}"
    try:
        _remove(building)
        building.mkdir()
        payload = json_bytes(new_manifest(run_id, config))
        atomic_write(building / MANIFEST, lambda handle: handle.write(payload))
        _move_into_place(building, final, overwrite)
    except OSError as exc:
        _remove_quietly(building)
        raise StoreError(f"cannot write to {runs_dir}: {_one_line(exc)}") from None
    except BaseException:
        _remove_quietly(building)
        raise
    return Run(final, run_id)


def _ensure_writable_dir(runs_dir: Path) -> None:
    try:
        runs_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"cannot write to {runs_dir}: {_one_line(exc)}") from None
    if not runs_dir.is_dir():
        raise StoreError(f"cannot write to {runs_dir}: not a directory")


def _move_into_place(building: Path, final: Path, overwrite: bool) -> None:
    exists = final.exists() or final.is_symlink()
    if exists and not overwrite:  # created by someone else since the first check
        raise StoreError(f"run {final.name} already exists in {final.parent}; pass --overwrite to replace it")
    if not exists:
        os.rename(building, final)
        fsync_dir(final.parent)
        return
    old = final.with_name(f".{final.name}.old-{os.getpid()}")
    _remove(old)
    os.rename(final, old)
    try:
        os.rename(building, final)
    except BaseException:
        os.rename(old, final)
        raise
    fsync_dir(final.parent)
    _remove_quietly(old)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _remove_quietly(path: Path) -> None:
    try:
        _remove(path)
    except OSError:
        pass


def open_run(path: Path) -> Run:
    """The run in folder `path`; StoreError unless it is a folder with a readable manifest and config."""
    path = Path(path)
    if not path.exists():
        raise StoreError(f"{path} does not exist")
    if not path.is_dir():
        raise StoreError(f"{path} is not a directory")
    if not (path / MANIFEST).exists():
        raise StoreError(f"{path} is not a run folder (no {MANIFEST})")
    run = Run(path, path.name)
    run.config  # noqa: B018 - reads and checks the manifest and its config
    return run


@dataclass(frozen=True)
class RunRow:
    """One line of `list_runs`.

    `status` is the manifest's, except "crashed" for a run left "running" whose process is gone
    (its heartbeat stopped) and "corrupt" for a run whose manifest cannot be read. `health` is
    "ok" (finished, with readable tables and agent), "incomplete" (not finished: it can be resumed)
    or "corrupt" (the reason in `error`).
    """

    run_id: str
    path: Path
    status: str
    health: str = "ok"
    method: str | None = None
    objectives: int | None = None
    gamma: float | None = None
    seed: int | None = None
    steps: int | None = None
    env_step: int | None = None
    final_deliveries: float | None = None
    error: str | None = None
    task: str | None = None
    final_score: float | None = None


def list_runs(runs_dir: Path) -> list[RunRow]:
    """A row for every run folder in `runs_dir` (dot-prefixed folders skipped), sorted by run id.

    A run whose manifest cannot be read is listed as "corrupt" with the reason, so one bad run never
    hides the others. Folders without a manifest are not runs (`figures/`, a folder of runs) and are
    left out: `create_run` renames a run folder into place only once its manifest is written.
    A missing `runs_dir` gives [].
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.exists():
        return []
    if not runs_dir.is_dir():
        raise StoreError(f"{runs_dir} is not a directory")
    try:
        folders = [
            p
            for p in runs_dir.iterdir()
            if p.is_dir() and not p.name.startswith(".") and (p / MANIFEST).exists()
        ]
    except OSError as exc:
        raise StoreError(f"cannot list {runs_dir}: {_one_line(exc)}") from None
    return sorted((run_row(folder) for folder in folders), key=lambda row: row.run_id)


def run_row(folder: Path) -> RunRow:
    """The `list_runs` row of one run folder; never raises for a bad run."""
    try:
        run = open_run(folder)
        manifest, config = run.manifest, run.config
    except StoreError as exc:
        return RunRow(run_id=folder.name, path=folder, status="corrupt", health="corrupt", error=str(exc))
    status, health, error = manifest["status"], "incomplete", manifest["error"]
    if status == "running" and is_stale(manifest):
        status = "crashed"
    if status == "finished":
        problem = finished_problem(run)
        health, error = ("corrupt", problem) if problem else ("ok", error)
    summary = manifest["summary"] if isinstance(manifest["summary"], dict) else {}
    deliveries = summary.get("deliveries")
    score = summary.get(_score_column(config))
    return RunRow(
        run_id=run.run_id,
        path=folder,
        status=status,
        health=health,
        method=config.method,
        objectives=len(config.objective_indices),
        gamma=config.dqn.gamma,
        seed=config.seed,
        steps=config.total_steps,
        env_step=config.total_steps if status == "finished" else manifest.get("env_step"),
        final_deliveries=float(deliveries) if isinstance(deliveries, int | float) else None,
        error=error,
        task=task_label(config),
        final_score=float(score) if isinstance(score, int | float) else None,
    )


def _score_column(config: TrainConfig) -> str:
    """The summary key of the run's score; "deliveries" when its task cannot be looked up."""
    try:
        return task_of(config).score_column
    except ValueError:
        return "deliveries"


def finished_problem(run: Run) -> str | None:
    """Why a finished run cannot be read back (a table or its agent missing or corrupt), or None.

    Only the Parquet footers are read; the agent is loaded as every reader loads it
    (`torch.load(weights_only=True)`), so a run listed as ok is one `eval` can play.
    """
    for name in RUN_TABLES:
        path = run.table_path(name)
        if not path.is_file():
            return f"{run.path}: {path.name} is missing"
        try:
            schema = pq.read_schema(path)
        except (pa.ArrowException, OSError) as exc:
            return f"{run.path}: {path.name} is corrupt ({_one_line(exc)})"
        try:
            expected = run.schema(name)
        except ValueError as exc:  # the task's package is missing, or the task is unknown here
            return f"{run.path}: {_one_line(exc)}"
        if not schema.equals(expected):
            return f"{run.path}: {path.name} does not have the table's schema"
    try:
        run.load_checkpoint()
    except StoreError as exc:
        return str(exc)
    return None


def is_stale(manifest: Mapping[str, Any], now: datetime | None = None) -> bool:
    """Whether a "running" manifest's process is gone: dead on this host, or silent for too long."""
    if manifest.get("host") == socket.gethostname() and isinstance(manifest.get("pid"), int):
        if not _pid_alive(manifest["pid"]):
            return True
    beat = manifest.get("heartbeat") or manifest.get("started") or manifest.get("created")
    try:
        last = datetime.fromisoformat(beat)
    except (TypeError, ValueError):
        return True
    now = now or datetime.now(UTC)
    return (now - last).total_seconds() > STALE_AFTER_S


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # alive, owned by someone else
    except OSError:
        return False
    return True


def resolve_runs(runs_dir: Path, names: Sequence[str]) -> list[Run]:
    """The runs named by id (a folder of `runs_dir`) or by path, in order, each once.

    An id wins over a path of the same name. Names that are neither give one StoreError listing all
    of them; a named folder that is not a readable run gives its own StoreError.
    """
    runs_dir = Path(runs_dir)
    runs: list[Run] = []
    seen: set[Path] = set()
    unknown: list[str] = []
    for name in names:
        folder = _locate(runs_dir, str(name))
        if folder is None:
            unknown.append(str(name))
            continue
        key = folder.resolve()
        if key not in seen:
            seen.add(key)
            runs.append(open_run(folder))
    if unknown:
        raise StoreError(f"unknown run(s) {', '.join(unknown)}: neither a run id in {runs_dir} nor a folder")
    return runs


def _locate(runs_dir: Path, name: str) -> Path | None:
    if SAFE_ID.fullmatch(name) and (runs_dir / name).is_dir():
        return runs_dir / name
    path = Path(name)
    return path if path.is_dir() else None


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")
