"""A training run end to end: create its folder, train, store metrics and the agent; and load it back."""

from __future__ import annotations

import traceback
from pathlib import Path

import pandas as pd

from prefmorl_cli.config import TrainConfig, validate
from prefmorl_cli.dqn import DQN
from prefmorl_cli.envs.delivery import OBS_DIM
from prefmorl_cli.store import (
    MANIFEST,
    Run,
    StoreError,
    atomic_write,
    create_run,
    open_run,
    run_id_for,
    tables_from_frames,
    to_wide,
)
from prefmorl_cli.train import N_ACTIONS, ProgressFn, TrainResult, train
from prefmorl_cli.weights import WeightLearner


class RunFailed(Exception):
    """Training raised; the run is marked failed and its traceback kept in error.log."""


def train_and_store(
    config: TrainConfig,
    runs_dir: Path,
    run_id: str | None = None,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
) -> tuple[Run, TrainResult]:
    """Train one run into `runs_dir/<run-id>/`; a failure marks the run failed with its error."""
    validate(config)  # bad settings never create a folder
    run = create_run(runs_dir, config, run_id=run_id, overwrite=overwrite)
    run.mark_started()
    try:
        result = train(config, progress=progress)
        store_result(run, result)
    except KeyboardInterrupt:
        run.mark_failed("interrupted")  # the run must not stay "running"
        raise
    except Exception as error:
        message = f"{type(error).__name__}: {error}"
        run.mark_failed(message)
        log = run.path / "error.log"
        atomic_write(log, lambda handle: handle.write(traceback.format_exc().encode()))
        raise RunFailed(f"run {run.run_id} failed: {message} (traceback in {log})") from error
    run.mark_finished(result.final_eval)
    return run, result


def finished_run(config: TrainConfig, runs_dir: Path, run_id: str | None = None) -> Run | None:
    """The stored run of this config if it finished with exactly this config, else None."""
    path = Path(runs_dir) / (run_id or run_id_for(config))
    if not (path / MANIFEST).exists():
        return None
    try:
        run = open_run(path)
        if run.status == "finished" and run.config == config:
            return run
    except StoreError:
        pass  # a corrupt run is redone
    return None


def store_result(run: Run, result: TrainResult) -> None:
    """Checkpoint first, then the metrics, so that a stored metric always has its agent."""
    run.save_checkpoint(
        {
            "dqn": result.agent.state_dict(),
            "weights": result.learner.state_dict() if result.learner is not None else None,
        }
    )
    for name, table in tables_from_frames(result.frames()).items():
        run.write_table(name, table)


def load_agent(run: Run) -> tuple[DQN, WeightLearner | None]:
    """The trained Q-network and, for pmorl, W, rebuilt from the run's manifest and checkpoint."""
    config = run.config
    state = run.load_checkpoint()
    agent = DQN(OBS_DIM, N_ACTIONS, config.dqn)
    agent.load_state_dict(state["dqn"])
    learner = None
    if state.get("weights") is not None:
        learner = WeightLearner(OBS_DIM, N_ACTIONS, len(config.objective_indices), config.learner)
        learner.load_state_dict(state["weights"])
    return agent, learner


def read_evals(run: Run) -> pd.DataFrame:
    """The run's evaluation curve, one column per metric."""
    return to_wide(run.read_table("evals"), ["env_step"])
