"""Sweeps: a grid of configs from a small TOML file, run on this machine or as Ray tasks.

A sweep file names settings by their config field (`method`, `seed`, `dqn.gamma`, `env.size`, ...):

    [base]                      # shared by every run of the sweep
    total_steps = 300_000
    seed = [0, 1, 2, 3, 4]      # a list is an axis of the grid

    [[grid]]                    # one block per family of settings; the sweep is their union
    method = "pmorl"
    objectives = [2, 3]
    dqn.gamma = 0.9

The task is `task = "minigrid-doorkey"` (a registered task) or `env.id = "mo-lunar-lander-v3"` (a
Gymnasium id), with `env.kwargs = {...}`, `primary` and `helpers` (short for `task.env_kwargs`,
`task.primary`, `task.helpers`); what a task leaves open (its helpers) is filled in from the task.

Each `[[grid]]` block, merged over `[base]`, is expanded into the product of its lists. A field that
itself holds a sequence (`expert_weights`, `dqn.hidden`) takes a list as its value; a list of lists
is an axis of such values.

Runs are trained by `run_group(configs, runs_dir)` (`runner.train_and_store_many`: each run under its
lock, the seeds of one setting as one ensemble), so a sweep is idempotent (finished runs are skipped,
interrupted ones resume from their checkpoint) and any number of sweeps can share a runs folder. The
`local` engine runs each group in its own subprocess over a bounded pool (one crashed worker costs
only its runs); the `ray` engine submits the same `run_group` as Ray tasks.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
import typing
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from prefmorl_cli.arguments import check_arguments, check_folder
from prefmorl_cli.config import (
    GYM_TASK,
    ConfigError,
    TrainConfig,
    from_dict,
    preset_settings,
    to_dict,
    with_settings,
)
from prefmorl_cli.tasks import check_config, check_task, registered_tasks, resolve, unalias

ENGINES: tuple[str, ...] = ("local", "ray")
LOGS = ".sweep-logs"
#: Seconds the local engine gives its workers to mark their runs killed before it SIGKILLs them.
STOP_GRACE_S = 30.0


class SweepError(Exception):
    """A sweep cannot start: a bad sweep file, an engine that is missing or unreachable. One line."""


# -- the sweep file --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sweep:
    """The configs of a sweep file, in file order, each once."""

    name: str
    configs: tuple[TrainConfig, ...]


def load_sweep(path: Path) -> Sweep:
    """Read and expand a sweep file; SweepError naming the file and the setting on any problem."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepError(f"{path}: no such sweep file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"{path}: cannot read it ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML ({exc})") from None
    try:
        configs = expand(data)
    except (ValueError, TypeError) as exc:
        raise SweepError(f"{path}: {exc}") from None
    return Sweep(str(data.get("name", path.stem)), tuple(configs))


def expand(data: Mapping[str, Any]) -> list[TrainConfig]:
    """The configs of a parsed sweep file (see the module docstring); duplicates are dropped.

    A problem is a ValueError naming where it is (`[base]` or `grid block N`) and the setting's
    dotted path, checked by `config.validate` as every config is.
    """
    unknown = sorted(set(data) - {"name", "base", "grid"})
    if unknown:
        raise ValueError(f"unknown top-level key(s) {', '.join(unknown)}; expected name, [base], [[grid]]")
    if "name" in data and not isinstance(data["name"], str):
        raise ValueError(f"name must be a string, got {data['name']!r}")
    if not data.get("base") and "grid" not in data:
        raise ValueError("no settings: give a [base] table and/or [[grid]] blocks (see sweeps/fig3.toml)")
    base = _flatten(data.get("base", {}), "[base]")
    for path in _aliased(base):  # the task's short names (`task`, `env.id`, ...) are valid here too
        _in_block("[base]", lambda path=path: _field_hint(path))
    blocks = data.get("grid", [{}])
    if not isinstance(blocks, list) or not all(isinstance(b, dict) for b in blocks):
        raise ValueError("grid must be an array of tables: [[grid]] blocks")
    configs: list[TrainConfig] = []
    seen: set[str] = set()
    for number, block in enumerate(blocks, start=1):
        where = f"grid block {number}" if "grid" in data else "[base]"
        own = _flatten(block, where)
        settings = _aliased({**base, **own})
        axes = _in_block(where, lambda settings=settings: {p: _values(p, v) for p, v in settings.items()})
        for combination in itertools.product(*axes.values()):
            try:
                config = _config(dict(zip(axes, combination, strict=True)))
            except ConfigError as error:
                # Blame the table that gave the value: the block's own, else [base]'s.
                origin = "[base]" if error.path in base and error.path not in own else where
                raise ValueError(f"{origin}: {error}") from None
            except ValueError as error:
                raise ValueError(f"{where}: {error}") from None
            key = json.dumps(to_dict(config), sort_keys=True)
            if key not in seen:
                seen.add(key)
                configs.append(config)
    if not configs:
        raise ValueError("the sweep has no runs (an axis is an empty list)")
    return configs


def _in_block(where: str, step: Callable[[], Any]) -> Any:
    try:
        return step()
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from None


#: Short names of the task's settings in a sweep file.
ALIASES: dict[str, str] = {
    "task": "task.name",
    "env.id": "task.env_id",
    "env.kwargs": "task.env_kwargs",
    "primary": "task.primary",
    "helpers": "task.helpers",
}
#: Settings whose value is itself a table (kept whole, not read as nested settings).
_TABLE_SETTINGS = ("env.kwargs", "task.env_kwargs")


def _aliased(settings: Mapping[str, Any]) -> dict[str, Any]:
    out = {ALIASES.get(path, path): value for path, value in settings.items()}
    if "task.env_id" in out and "task.name" not in out:
        out["task.name"] = GYM_TASK  # an env id alone names the task
    return out


def _flatten(table: Any, where: str, prefix: str = "") -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table")
    flat: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and path not in _TABLE_SETTINGS:
            flat.update(_flatten(value, where, f"{path}."))
        else:
            flat[path] = value
    return flat


def _field_hint(path: str) -> Any:
    """The type of the config field at a dotted path; ValueError naming an unknown setting."""
    if path == "preset":
        return str
    for task in registered_tasks():  # a task's own spelling of a setting
        if task.alias_hints and path in task.alias_hints:
            return task.alias_hints[path]
    cls: Any = TrainConfig
    parts = path.split(".")
    for i, part in enumerate(parts):
        hints = typing.get_type_hints(cls)
        if part not in hints:
            raise ValueError(f"unknown setting {path!r}")
        hint = hints[part]
        if dataclasses.is_dataclass(hint) and i < len(parts) - 1:
            cls = hint
        elif i < len(parts) - 1 or dataclasses.is_dataclass(hint):
            raise ValueError(f"unknown setting {path!r}")
    return hint


def _values(path: str, value: Any) -> list[Any]:
    """The values an axis takes: a list is an axis, a scalar one value (sequence fields: see above)."""
    hint = _field_hint(path)
    if type(None) in typing.get_args(hint):  # an optional sequence (helpers) holds a sequence too
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    holds_sequence = typing.get_origin(hint) is tuple
    if isinstance(value, list) and (not holds_sequence or all(isinstance(v, list) for v in value)):
        if holds_sequence and not value:
            return [value]
        return value
    return [value]


def _config(settings: Mapping[str, Any]) -> TrainConfig:
    settings = dict(settings)
    start = TrainConfig()
    if "preset" in settings:
        preset = settings.pop("preset")
        if not isinstance(preset, str):
            raise ValueError(f"preset must be a string, got {preset!r}")
        start = with_settings(start, preset_settings(preset))  # the block's own settings override it
    paths = unalias(settings)  # a task's own spellings (`objectives`, `env.size`), refused on others
    kwargs = paths.pop("task.env_kwargs", None)
    config = with_settings(start, paths)
    if kwargs is not None:
        config = with_settings(config, {"task.env_kwargs": {**config.task.env_kwargs, **kwargs}})
    config = resolve(config)
    check_config(config)  # types, domains and relations, the task's too, as for every config
    if config.task.name != TrainConfig().task.name:
        check_task(config)  # an env that cannot be made fails the sweep file, not its runs
    return config


# -- one run ---------------------------------------------------------------------------------------


def run_group(
    configs: Sequence[Mapping[str, Any] | TrainConfig], runs_dir: str | Path
) -> list[dict[str, Any]]:
    """Train a group of a sweep's runs in this process; one outcome per run as a plain dict.

    `status` is "trained", "skipped" (finished before), "elsewhere" (another process holds the
    run's lock), "failed" or "killed". Seeds of one setting in a group train as one ensemble.
    """
    from prefmorl_cli.experiment.runner import train_and_store_many, training_process
    from prefmorl_cli.experiment.store import run_id_for

    training_process()
    configs = [c if isinstance(c, TrainConfig) else from_dict(TrainConfig, dict(c)) for c in configs]
    start = time.monotonic()
    try:
        outcomes = train_and_store_many(configs, Path(runs_dir))
    except KeyboardInterrupt:
        return [_outcome(run_id_for(c), "killed", "interrupted") for c in configs]
    seconds = time.monotonic() - start
    return [
        _outcome(o.run_id, o.action, o.message, o.summary.get("deliveries"), seconds if o.result else 0.0)
        for o in outcomes
    ]


def groups(configs: Sequence[TrainConfig], workers: int, largest: int = 5) -> list[list[TrainConfig]]:
    """The configs in groups a worker trains together: seeds of one setting, at most `largest`.

    Groups are cut small enough that every worker gets one when there are few runs, and only the
    NumPy backend groups (the torch reference trains one run per process).
    """
    from prefmorl_cli.training.loop import schedule

    size = max(1, min(largest, math.ceil(len(configs) / workers)))
    by_setting: dict[str, list[TrainConfig]] = {}
    for i, config in enumerate(configs):
        key = json.dumps(schedule(config), sort_keys=True) if config.dqn.backend == "numpy" else str(i)
        by_setting.setdefault(key, []).append(config)
    return [members[i : i + size] for members in by_setting.values() for i in range(0, len(members), size)]


def _outcome(
    run_id: str, status: str, message: str, deliveries: float | None = None, seconds: float = 0.0
) -> dict[str, Any]:
    return {
        "run_id": run_id,
        "status": status,
        "message": message,
        "deliveries": deliveries,
        "seconds": seconds,
    }


# -- running a sweep -------------------------------------------------------------------------------


@dataclass
class SweepState:
    """What the progress display shows, updated as runs end."""

    total: int
    outcomes: list[dict[str, Any]] = field(default_factory=list)
    running: int = 0

    def count(self, status: str) -> int:
        return sum(1 for o in self.outcomes if o["status"] == status)

    @property
    def done(self) -> int:
        return len(self.outcomes)


Report = Callable[[SweepState], None]


def run_sweep(
    configs: Sequence[TrainConfig],
    runs_dir: Path,
    engine: str = "local",
    workers: int | None = None,
    address: str | None = None,
    report: Report | None = None,
) -> SweepState:
    """Run every config not finished yet in `runs_dir`; one outcome per config, in completion order.

    Runs that already finished are skipped here without starting a worker, so a second run of a
    finished sweep takes seconds.
    """
    from prefmorl_cli.experiment.runner import finished_run
    from prefmorl_cli.experiment.store import run_id_for

    if engine not in ENGINES:
        raise SweepError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    try:
        check_arguments(workers=workers)
        check_folder("--runs-dir", Path(runs_dir))
    except ValueError as exc:
        raise SweepError(str(exc)) from None
    workers = workers if workers is not None else os.cpu_count() or 1
    runs_dir = Path(runs_dir).resolve()
    state = SweepState(total=len(configs))
    todo = []
    for config in configs:
        if finished_run(config, runs_dir) is not None:
            state.outcomes.append(_outcome(run_id_for(config), "skipped", ""))
        else:
            todo.append(config)
    report = report or (lambda s: None)
    report(state)
    if todo:
        runner = _run_local if engine == "local" else _run_ray
        runner(todo, runs_dir, workers, address, state, report)
    return state


def _run_local(
    todo: list[TrainConfig],
    runs_dir: Path,
    workers: int,
    address: str | None,
    state: SweepState,
    report: Report,
) -> None:
    from prefmorl_cli.experiment.runner import sigterm_as_interrupt

    if address:
        raise SweepError("--address is for the ray engine")
    logs = runs_dir / LOGS
    logs.mkdir(parents=True, exist_ok=True)
    pending = deque(groups(todo, workers))
    running: dict[subprocess.Popen, Path] = {}
    try:
        with sigterm_as_interrupt():  # SIGTERM to the sweep stops it as Ctrl-C does
            while pending or running:
                while pending and len(running) < workers:
                    process, outcome_file = _start_worker(pending.popleft(), runs_dir, logs)
                    running[process] = outcome_file
                for process in [p for p in running if p.poll() is not None]:
                    state.outcomes.extend(_read_outcomes(process, running.pop(process)))
                state.running = sum(len(p.run_ids) for p in running)  # type: ignore[attr-defined]
                report(state)
                time.sleep(0.1)
    except KeyboardInterrupt:
        _stop_workers(running)
        for process, outcome_file in running.items():
            state.outcomes.extend(_read_outcomes(process, outcome_file))
        state.running = 0
        report(state)
        raise


def _start_worker(members: list[TrainConfig], runs_dir: Path, logs: Path) -> tuple[subprocess.Popen, Path]:
    from prefmorl_cli.experiment.store import run_id_for

    run_ids = [run_id_for(c) for c in members]
    outcome_file = logs / f"{run_ids[0]}.{uuid.uuid4().hex[:8]}.json"
    log = open(logs / f"{run_ids[0]}.log", "ab")  # noqa: SIM115 - the child holds it; closed below
    try:
        process = subprocess.Popen(
            [sys.executable, "-m", "prefmorl_cli.experiment.sweeps", str(runs_dir), str(outcome_file)],
            stdin=subprocess.PIPE,
            stdout=log,
            stderr=subprocess.STDOUT,
            # Its own session: a Ctrl-C in the terminal reaches only the sweep, which stops its
            # workers with SIGTERM so that each marks its runs killed exactly once.
            start_new_session=True,
        )
        assert process.stdin is not None
        process.stdin.write(json.dumps([to_dict(c) for c in members]).encode())
        process.stdin.close()
    finally:
        log.close()
    process.run_ids = run_ids  # type: ignore[attr-defined]
    return process, outcome_file


def _read_outcomes(process: subprocess.Popen, outcome_file: Path) -> list[dict[str, Any]]:
    run_ids = process.run_ids  # type: ignore[attr-defined]
    try:
        outcomes = json.loads(outcome_file.read_text())
        outcome_file.unlink()
        return outcomes
    except (OSError, ValueError):
        log = outcome_file.parent / f"{run_ids[0]}.log"
        message = f"worker exited with code {process.returncode} (log: {log})"
        return [_outcome(run_id, "failed", message) for run_id in run_ids]


def _stop_workers(running: Mapping[subprocess.Popen, Path]) -> None:
    for process in running:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    for process in running:
        try:
            process.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


# -- Ray -------------------------------------------------------------------------------------------


def _run_ray(
    todo: list[TrainConfig],
    runs_dir: Path,
    workers: int,
    address: str | None,
    state: SweepState,
    report: Report,
) -> None:
    try:
        import ray
    except ImportError:
        raise SweepError("the ray engine needs Ray: pip install 'prefmorl[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        _init_ray(ray, address, workers)
    try:
        check_shared_storage(ray, runs_dir)
        task = ray.remote(num_cpus=1, max_retries=1)(run_group)
        refs = {
            task.remote([to_dict(c) for c in members], str(runs_dir)): members
            for members in groups(todo, workers)
        }
        report(state)
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            for ref in ready:
                members = refs.pop(ref)
                state.outcomes.extend(_ray_outcomes(ray, ref, members))
            state.running = sum(len(m) for m in list(refs.values())[:workers])
            report(state)
    except KeyboardInterrupt:
        for ref in refs:
            ray.cancel(ref)  # SIGINT in each worker: its run is marked killed and resumes later
        raise
    finally:
        if started_here:
            ray.shutdown()


def _init_ray(ray: Any, address: str | None, workers: int) -> None:
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
    try:
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=workers, **options)
    except ConnectionError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SweepError(f"cannot connect to a Ray cluster at {address!r}: {first}") from None


def _ray_outcomes(ray: Any, ref: Any, members: list[TrainConfig]) -> list[dict[str, Any]]:
    from prefmorl_cli.experiment.store import run_id_for

    try:
        return ray.get(ref)
    except Exception as exc:  # a task that raised or whose worker died: these runs only
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return [_outcome(run_id_for(c), "failed", f"Ray task failed: {first}") for c in members]


def check_shared_storage(ray: Any, runs_dir: Path) -> None:
    """Refuse to start unless every Ray node can read and write `runs_dir` (shared storage).

    A probe file written here must be visible to one task pinned to each alive node, and the file
    each task writes must be visible here.
    """
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    runs_dir.mkdir(parents=True, exist_ok=True)
    token = uuid.uuid4().hex
    probe = runs_dir / f".probe-{token}"
    probe.write_text(token)
    try:
        nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
        check = ray.remote(num_cpus=0)(_probe)
        refs = [
            check.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote(
                str(probe), token
            )
            for node in nodes
        ]
        for node, (seen, written) in zip(nodes, ray.get(refs), strict=True):
            reply = Path(written) if written else None
            if not seen or reply is None or not reply.exists():
                raise SweepError(
                    f"Ray node {node[:12]} cannot share the runs folder {runs_dir}: it must be on storage "
                    "every node mounts at the same path (e.g. NFS); pass --runs-dir on such storage"
                )
            reply.unlink()
    finally:
        probe.unlink(missing_ok=True)


def _probe(probe: str, token: str) -> tuple[bool, str | None]:
    path = Path(probe)
    try:
        seen = path.read_text() == token
        reply = path.with_name(f"{path.name}-{os.getpid()}-{uuid.uuid4().hex[:6]}")
        reply.write_text("ok")
        return seen, str(reply)
    except OSError:
        return False, None


# -- the local engine's worker process -------------------------------------------------------------


def _worker_main(argv: Iterable[str]) -> int:
    """`python -m prefmorl_cli.experiment.sweeps RUNS_DIR OUTCOME_FILE`, configs (a JSON list) on stdin."""
    runs_dir, outcome_file = list(argv)
    configs = json.loads(sys.stdin.read())
    one = isinstance(configs, dict)  # a single config, as a test or a user may pass it
    outcomes = run_group([configs] if one else configs, runs_dir)
    payload = json.dumps(outcomes[0] if one else outcomes).encode()
    from prefmorl_cli.experiment.store import atomic_write

    atomic_write(Path(outcome_file), lambda handle: handle.write(payload))
    return 0 if all(o["status"] in ("trained", "skipped", "elsewhere") for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
