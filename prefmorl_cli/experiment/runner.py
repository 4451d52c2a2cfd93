"""A training run end to end, and only once: lock it, resume or start it, checkpoint it, store it.

`train_and_store` is what `prefmorl train` and every sweep worker call. Whatever stops a process
(an exception, Ctrl-C, SIGTERM, SIGKILL, a power cut), running the same config again continues from
the newest valid checkpoint and ends with exactly the metrics and parameters of an uninterrupted run.
"""

from __future__ import annotations

import json
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from prefmorl_cli.agents.dqn import DQN
from prefmorl_cli.config import TrainConfig
from prefmorl_cli.experiment.store import (
    HEARTBEAT_EVERY_S,
    MANIFEST,
    Run,
    RunLock,
    RunLocked,
    StoreError,
    atomic_write,
    create_run,
    episodes_schema,
    finished_problem,
    open_run,
    run_id_for,
    tables_from_frames,
    to_wide,
)
from prefmorl_cli.preference.weight_learner import WeightLearner
from prefmorl_cli.tasks import check_config, check_task, identity, resolve, run_shape
from prefmorl_cli.training.loop import (
    Hooks,
    LogFn,
    ProgressFn,
    Session,
    TrainResult,
    schedule,
    train,
    train_together,
)

Say = Callable[[str], None]


class RunFailed(Exception):
    """Training raised; the run is marked failed and its traceback kept in error.log."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the process was so that cleanup runs as for Ctrl-C."""


@dataclass(frozen=True)
class Outcome:
    """What happened to a run: "trained" (from `resumed_from` env steps, 0 if fresh), "skipped"
    (finished before), and from `train_and_store_many` also "elsewhere" (another process holds
    it) or "failed" (`message` says why)."""

    action: str
    run: Run | None
    result: TrainResult | None = None
    resumed_from: int = 0
    message: str = ""
    run_id: str = ""

    def __post_init__(self) -> None:
        if not self.run_id and self.run is not None:
            object.__setattr__(self, "run_id", self.run.run_id)

    @property
    def summary(self) -> dict[str, Any]:
        """The final evaluation, from this process's training or, when skipped, from the manifest."""
        if self.result is not None:
            return self.result.final_eval
        if self.run is None or self.action == "failed":
            return {}
        return dict(self.run.manifest["summary"] or {})


def train_and_store(
    config: TrainConfig,
    runs_dir: Path,
    run_id: str | None = None,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
    say: Say | None = None,
) -> Outcome:
    """Train `config` into `runs_dir/<run id>/` unless it already finished there; resume if it was cut short.

    The run's lock is held throughout, so a second process on the same run gets `RunLocked`
    instead of training it twice. A finished run of the same config is skipped; an unfinished one
    (failed, killed or crashed) resumes from its newest checkpoint that loads. `overwrite` starts
    over. A failure marks the run failed (traceback in error.log) and raises RunFailed; Ctrl-C or
    SIGTERM marks it killed and re-raises KeyboardInterrupt.
    """
    config = resolve(config)  # what the config leaves open is the task's: stored as it runs
    check_config(config)  # bad settings never create a folder
    check_task(config)  # nor a task that cannot be made or an objective it does not have
    _check_extras(config)
    say = say or (lambda message: None)
    run_id = run_id or run_id_for(config)
    runs_dir = Path(runs_dir)
    if not overwrite:
        _stored(config, runs_dir, run_id)  # a damaged run is refused before its lock is touched
    with RunLock(runs_dir, run_id), sigterm_as_interrupt(), _killed_if_interrupted(runs_dir, [run_id]):
        run = _prepare(config, runs_dir, run_id, overwrite)
        if run.status == "finished":
            return Outcome("skipped", run)
        config = run.config  # the manifest's, so that what is stored is what ran
        resume = _resume_point(run, say)
        run.mark_started()
        try:
            with _metrics_log(run, resume[0] if resume else 0) as log:
                result = train(
                    config,
                    progress=_beating(run, progress),
                    checkpoint=_committer(run),
                    resume=resume[1] if resume else None,
                    log=log,
                )
            _finish(run, result)
        except Exception as error:  # Ctrl-C and SIGTERM are not Exceptions: killed, above
            raise RunFailed(_mark_failed(run, error)) from error
    return Outcome("trained", run, result, resume[0] if resume else 0)


def train_and_store_many(
    configs: Sequence[TrainConfig], runs_dir: Path, say: Say | None = None
) -> list[Outcome]:
    """`train_and_store` for several runs at once, the way a sweep worker trains them.

    Runs another process holds are left to it ("elsewhere"), finished ones skipped, and the rest
    trained; with the NumPy backend, the seeds of one setting that resume from the same step train
    together as one ensemble (`train.train_together`), which gives each exactly its numbers alone.
    A failure marks every run trained with it failed; Ctrl-C or SIGTERM marks them killed and
    re-raises KeyboardInterrupt. One outcome per config, in order.
    """
    say = say or (lambda message: None)
    runs_dir = Path(runs_dir)
    outcomes: dict[int, Outcome] = {}
    locked: list[str] = []  # the runs this process holds, whose status is its to keep right
    with ExitStack() as locks, sigterm_as_interrupt(), _killed_if_interrupted(runs_dir, locked):
        waiting: dict[tuple[str, int], list[tuple[int, Run, tuple[int, dict[str, Any]] | None]]] = {}
        for i, config in enumerate(configs):
            config = resolve(config)
            check_config(config)
            check_task(config)
            _check_extras(config)
            run_id = run_id_for(config)
            try:
                locks.enter_context(RunLock(runs_dir, run_id))
                locked.append(run_id)
                run = _prepare(config, runs_dir, run_id, overwrite=False)
            except RunLocked as exc:
                outcomes[i] = Outcome("elsewhere", None, message=str(exc), run_id=run_id)
                continue
            except StoreError as exc:
                outcomes[i] = Outcome("failed", None, message=str(exc), run_id=run_id)
                continue
            if run.status == "finished":
                outcomes[i] = Outcome("skipped", run)
                continue
            resume = _resume_point(run, say)
            together = run.config.dqn.backend == "numpy"
            key = (
                json.dumps(schedule(run.config), sort_keys=True) if together else run_id,
                resume[0] if resume else 0,
            )
            waiting.setdefault(key, []).append((i, run, resume))
        for members in waiting.values():
            outcomes.update(_train_members(members))
    return [outcomes[i] for i in range(len(configs))]


def _train_members(members: list[tuple[int, Run, tuple[int, dict[str, Any]] | None]]) -> dict[int, Outcome]:
    runs = [run for _, run, _ in members]
    resumes = [resume[1] if resume else None for _, _, resume in members]
    for run in runs:
        run.mark_started()
    try:
        with ExitStack() as stack:
            logs = [
                stack.enter_context(_metrics_log(run, resume[0] if resume else 0))
                for _, run, resume in members
            ]
            hooks = [
                Hooks(_beating(run, None), _committer(run), log) for run, log in zip(runs, logs, strict=True)
            ]
            results = train_together([run.config for run in runs], hooks, resumes)
        for run, result in zip(runs, results, strict=True):
            _finish(run, result)
    except Exception as error:  # Ctrl-C and SIGTERM: `train_and_store_many` marks the runs killed
        # A run whose results were all stored before the error stays finished.
        return {
            i: Outcome("trained", run)
            if run.status == "finished"
            else Outcome("failed", run, message=_mark_failed(run, error))
            for (i, run, _) in members
        }
    return {
        i: Outcome("trained", run, result, resume[0] if resume else 0)
        for (i, run, resume), result in zip(members, results, strict=True)
    }


def _check_extras(config: TrainConfig) -> None:
    """A setting that needs an optional package is refused, in one line, before any folder is made."""
    if config.tensorboard:
        from prefmorl_cli.experiment.tensorboard import require_tensorboard

        require_tensorboard()


@contextmanager
def _metrics_log(run: Run, start_step: int) -> Iterator[LogFn | None]:
    """The run's TensorBoard log while it trains, if its config asks for one (else None)."""
    if not run.config.tensorboard:
        yield None
        return
    from prefmorl_cli.experiment.tensorboard import FOLDER, TensorBoardLog

    log = TensorBoardLog(run.path / FOLDER, start_step)
    try:
        yield log
    finally:
        log.close()


def _committer(run: Run) -> Callable[[int, Session], None]:
    return lambda step, session: commit_checkpoint(run, step, session)


def _finish(run: Run, result: TrainResult) -> None:
    store_result(run, result)
    run.mark_finished(result.final_eval)
    run.clear_resume_points()


@contextmanager
def _killed_if_interrupted(runs_dir: Path, run_ids: Sequence[str]) -> Iterator[None]:
    """On Ctrl-C or SIGTERM, mark killed every run in `run_ids` (held by this process) still "running".

    A run is "running" from the moment its manifest is written, before it starts training, so this
    covers a run in training as well as one prepared but not yet started (or waiting for another
    group of a sweep worker to finish), which would otherwise be left "running" with its process
    gone and be listed as crashed.
    """
    try:
        yield
    except KeyboardInterrupt as stop:
        reason = "terminated (SIGTERM)" if isinstance(stop, Terminated) else "interrupted"
        with signals_ignored():  # a second Ctrl-C or SIGTERM must not cut the marking short
            for run_id in run_ids:
                try:
                    run = open_run(runs_dir / run_id)
                except StoreError:
                    continue  # no manifest yet, a damaged one or another config's: not this process's
                if run.status == "running":
                    run.mark_killed(reason)
        raise


def _mark_failed(run: Run, error: Exception) -> str:
    """Mark the run failed with the error, keep the traceback in error.log; the one-line message."""
    message = f"{type(error).__name__}: {error}"
    run.mark_failed(message)
    log = run.path / "error.log"
    atomic_write(log, lambda handle: handle.write(traceback.format_exc().encode()))
    return f"run {run.run_id} failed: {message} (traceback in {log})"


def _prepare(config: TrainConfig, runs_dir: Path, run_id: str, overwrite: bool) -> Run:
    """The run folder to work in (created if new): the caller holds the run's lock."""
    run = None if overwrite else _stored(config, runs_dir, run_id)
    if run is None:
        return create_run(runs_dir, config, run_id=run_id, overwrite=overwrite)
    return run


def _stored(config: TrainConfig, runs_dir: Path, run_id: str) -> Run | None:
    """The stored run under `run_id` if it holds this config and, if finished, reads back; None if
    there is none. StoreError for a damaged run or another config (only reads)."""
    path = runs_dir / run_id
    if not (path / MANIFEST).exists():
        return None
    try:
        run = open_run(path)
        stored = run.config
    except StoreError as exc:
        raise StoreError(f"{exc}; pass --overwrite to replace the run") from None
    if identity(stored) != identity(config):
        raise StoreError(f"run {run_id} in {runs_dir} has another config; pass --overwrite to replace it")
    if run.status == "finished":
        problem = finished_problem(run)
        if problem:
            raise StoreError(f"{problem}; pass --overwrite to train it again")
    return run


def _resume_point(run: Run, say: Say) -> tuple[int, dict[str, Any]] | None:
    loaded = run.load_resume_point()
    if loaded is None:
        if run.manifest.get("attempts"):
            say(f"no usable checkpoint in {run.path}: starting from step 0")
        return None
    step, state, problems = loaded
    for problem in problems:
        say(f"skipped a checkpoint: {problem}")
    say(f"resuming {run.run_id} from env step {step:,}")
    return step, state


def commit_checkpoint(run: Run, env_step: int, session: Session) -> None:
    """Checkpoint, then the metrics up to that step, then the manifest: each a complete file."""
    run.save_resume_point(env_step, session.state_dict())
    for name, table in tables_from_frames(session.result.frames(), episodes_schema(run.config)).items():
        run.write_table(name, table)
    run.beat(env_step)


def _beating(run: Run, progress: ProgressFn | None) -> ProgressFn:
    """The caller's progress hook, plus a heartbeat in the manifest every few seconds."""
    last = time.monotonic()

    def hook(env_step: int, metrics: dict[str, Any]) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last >= HEARTBEAT_EVERY_S:
            last = now
            run.beat(env_step)
        if progress is not None:
            progress(env_step, metrics)

    return hook


def one_thread() -> None:
    """One compute thread for torch and for NumPy's BLAS in this process.

    The networks are tiny, so extra threads only contend: with two busy cores a BLAS call that
    spins up a second thread waits for a core. A sweep runs one process per core instead.
    """
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(1)


#: The `torch.optim.Optimizer` methods that import torch's compiler (`torch._dynamo`) on first call.
_COMPILER_GUARDED = ("add_param_group", "state_dict", "load_state_dict", "zero_grad")


def training_process() -> None:
    """Set a process up to train: one compute thread (`one_thread`), and no import of torch's compiler.

    Every `torch.optim.Optimizer` method in `_COMPILER_GUARDED` is wrapped so that, on its first call,
    it imports `torch._dynamo` (2.3 s, see docs/performance.md) only to mark itself as not to be
    compiled. Nothing here runs `torch.compile`, so the mark is the method itself, set before that
    first call; where torch's compiler is already imported, or the wrapper is not the one this torch
    build is known to use, nothing is changed and torch imports it as usual.
    """
    import sys

    import torch

    one_thread()
    if "torch._dynamo" in sys.modules:
        return
    for name in _COMPILER_GUARDED:
        method = getattr(torch.optim.Optimizer, name).__dict__.get("__wrapped__")
        if method is not None and method.__code__.co_name == name:
            method.__dynamo_disable = method


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into `Terminated` (Python's default would skip every `finally`)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return

    def handler(signum: int, frame: Any) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # one is enough: let the cleanup finish
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def signals_ignored() -> Iterator[None]:
    """SIGINT and SIGTERM ignored for the duration (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def finished_run(config: TrainConfig, runs_dir: Path, run_id: str | None = None) -> Run | None:
    """The stored run of this config if it finished with the same identity and reads back, else None."""
    path = Path(runs_dir) / (run_id or run_id_for(config))
    if not (path / MANIFEST).exists():
        return None
    try:
        run = open_run(path)
        if (
            run.status == "finished"
            and identity(run.config) == identity(config)
            and not finished_problem(run)
        ):
            return run
    except StoreError:
        pass  # a corrupt run is redone
    return None


def store_result(run: Run, result: TrainResult) -> None:
    """Agent first, then the metrics, so that a stored metric always has its agent."""
    run.save_checkpoint(
        {
            "dqn": result.agent.state_dict(),
            "weights": result.learner.state_dict() if result.learner is not None else None,
        }
    )
    for name, table in tables_from_frames(result.frames(), episodes_schema(run.config)).items():
        run.write_table(name, table)


def load_agent(run: Run) -> tuple[DQN, WeightLearner | None]:
    """The trained Q-network and, for pmorl, W, rebuilt from the run's manifest and checkpoint."""
    config = run.config
    state = run.load_checkpoint()
    shape = run_shape(config)
    agent = DQN(shape.obs_dim, shape.n_actions, config.dqn)
    agent.load_state_dict(state["dqn"])
    learner = None
    if state.get("weights") is not None:
        learner = WeightLearner(shape.obs_dim, shape.n_actions, len(config.objective_indices), config.learner)
        learner.load_state_dict(state["weights"])
    return agent, learner


def read_evals(run: Run) -> pd.DataFrame:
    """The run's evaluation curve, one column per metric."""
    return to_wide(run.read_table("evals"), ["env_step"])
