"""A Python API in the style of Stable-Baselines3: train, evaluate and store a run from a script.

    from prefmorl_cli.api import PrefMORL

    model = PrefMORL("mo-lunar-lander-v3", helpers=(1,), gamma=0.99, seed=0)
    model.learn(total_timesteps=50_000)
    print(model.evaluate(episodes=20))
    path = model.save("runs")                # a run folder that `prefmorl runs/compare/plot` read
    model = PrefMORL.load(path)              # ... and back: predict and evaluate as before

The task is a registered task's name (`efficient-delivery`, `minigrid-doorkey`), a Gymnasium id
with a vector reward, a `Task`, or a factory `make_env()` of one's own env (Discrete actions, a
vector reward declared as `reward_space`); a factory is registered as a task named `name`, so
that the run's manifest names it (a later process that registers the same task reads the run).
Any other setting is a keyword: a field name that is unique across the config (`learning_starts`,
`episodes_per_round`) or a dotted path (`dqn.hidden`, `learner.hidden`).
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from prefmorl_cli import config as cfg
from prefmorl_cli.tasks import (
    Task,
    check_config,
    check_task,
    flat_float_observations,
    get_task,
    register_task,
    registered_tasks,
    resolve,
    task_of,
    unalias,
)
from prefmorl_cli.tasks.base import env_shape
from prefmorl_cli.training.evaluation import evaluation_policy, task_episodes
from prefmorl_cli.training.loop import TrainResult, train

__all__ = ["PrefMORL", "setting_path"]

#: Config sections a bare setting name is looked up in, in order.
_SECTIONS: tuple[tuple[str | None, type], ...] = (
    (None, cfg.TrainConfig),
    ("task", cfg.TaskConfig),
    ("dqn", cfg.DQNConfig),
    ("learner", cfg.LearnerConfig),
)


def setting_path(name: str) -> str:
    """The dotted config path of a setting: `name` itself if dotted, else the one field of that name.

    ValueError for a name no section has, or that several have (`hidden`: say `dqn.hidden`).
    """
    if "." in name:
        return name
    if any(task.alias_hints and name in task.alias_hints for task in registered_tasks()):
        return name  # a task's own spelling (Efficient Delivery's `objectives`), refused on others
    found = []
    for section, cls in _SECTIONS:
        hints = typing.get_type_hints(cls)
        if name in hints and not dataclasses.is_dataclass(hints[name]):
            found.append(name if section is None else f"{section}.{name}")
    if not found:
        raise ValueError(f"unknown setting {name!r}")
    if len(found) > 1:
        raise ValueError(f"setting {name!r} is ambiguous: say {' or '.join(found)}")
    return found[0]


class PrefMORL:
    """One training run: `learn`, then `evaluate`, `predict` and `save` its agent.

    `method` is "pmorl" (weights learned from trajectory preferences), "dqn" (the primary reward
    alone) or "expert" (fixed `expert_weights`). `primary` is the index of the task's primary
    objective and `helpers` the indices of the objectives given to pmorl beside it (None: the
    task's default helpers). `objective_names` names a factory's reward entries (default r0, r1, ...).
    With `tensorboard_log`, `learn` also writes TensorBoard events to `tensorboard_log/<run id>/`
    as it trains (as Stable-Baselines3's `tensorboard_log` does; `pip install 'prefmorl[tensorboard]'`).
    """

    def __init__(
        self,
        task: str | Task | Callable[..., gym.Env],
        *,
        method: str = "pmorl",
        primary: int | None = None,
        helpers: tuple[int, ...] | None = None,
        gamma: float = cfg.DQNConfig.gamma,
        seed: int = 0,
        name: str | None = None,
        objective_names: tuple[str, ...] | None = None,
        env_kwargs: Mapping[str, Any] | None = None,
        tensorboard_log: str | Path | None = None,
        **settings: Any,
    ) -> None:
        self.tensorboard_log = None if tensorboard_log is None else Path(tensorboard_log)
        self.task = _as_task(task, name, objective_names)
        section: dict[str, Any] = {"name": self.task.name}
        if isinstance(task, str) and task not in _registered():
            section = {"name": cfg.GYM_TASK, "env_id": task}
        paths: dict[str, Any] = {
            "method": method,
            "seed": seed,
            "dqn.gamma": gamma,
            **{f"task.{k}": v for k, v in section.items()},
            "task.env_kwargs": dict(env_kwargs or {}),
            "task.primary": primary,  # None: the task's, as for every task
            "task.helpers": None if helpers is None else tuple(helpers),
        }
        paths.update({setting_path(k): v for k, v in settings.items()})
        self._settings = paths
        self.config = self._config(paths.get("total_steps", cfg.TrainConfig.total_steps))
        self.result: TrainResult | None = None

    @classmethod
    def load(cls, path: str | Path) -> PrefMORL:
        """The model of a finished run folder (one `save` or `prefmorl train` wrote): `predict`,
        `evaluate`, `score` and `frames` work as after `learn`, with the stored Q-network and W.

        The manifest is checked against its run id first, so a tampered run is refused. A run of an
        env of one's own needs its task registered in this process (a `PrefMORL` of the same factory
        and `name`, or `register_task`). `learn` on the model trains its settings again from scratch.
        """
        from prefmorl_cli.experiment.runner import load_agent, read_evals
        from prefmorl_cli.experiment.store import open_run, to_wide

        run = open_run(Path(path))
        if run.status != "finished":
            raise ValueError(f"{run.path}: the run is {run.status}, not finished; resume it to the end first")
        config = run.config
        model = cls.__new__(cls)
        model.tensorboard_log = None
        model.task = task_of(config)  # an unregistered task is a one-line TaskError naming it
        model._settings = _dotted(cfg.to_dict(config))
        model.config = config
        agent, learner = load_agent(run)
        weights = to_wide(run.read_table("weights"), ["env_step", "update"]).drop(columns="update")
        model.result = TrainResult(
            config,
            agent,
            learner,
            episodes=run.read_table("episodes").to_dict("records"),
            weight_updates=weights.to_dict("records"),
            evals=read_evals(run).to_dict("records"),
        )
        return model

    def _config(self, total_steps: int) -> cfg.TrainConfig:
        settings = {**self._settings, "total_steps": int(total_steps)}
        paths = unalias(settings)  # objectives and env.* are Efficient Delivery's alone
        kwargs = paths.pop("task.env_kwargs", None) or {}
        config = cfg.with_settings(cfg.TrainConfig(), {**paths, "task.env_kwargs": kwargs})
        config = resolve(config)
        check_config(config)
        check_task(config)
        return config

    def learn(self, total_timesteps: int, progress: Callable[[int, dict], None] | None = None) -> PrefMORL:
        """Train for `total_timesteps` env steps (summed over the batched envs); returns the model."""
        self.config = self._config(total_timesteps)
        if self.tensorboard_log is None:
            self.result = train(self.config, progress=progress)
            return self
        from prefmorl_cli.experiment.store import run_id_for
        from prefmorl_cli.experiment.tensorboard import TensorBoardLog

        log = TensorBoardLog(self.tensorboard_log / run_id_for(self.config))
        try:
            self.result = train(self.config, progress=progress, log=log)
        finally:
            log.close()
        return self

    def _trained(self) -> TrainResult:
        if self.result is None:
            raise RuntimeError("call learn() first")
        return self.result

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions for a batch of observations (N, obs_dim), or one action for one observation."""
        obs = np.asarray(obs, dtype=np.float32)
        actions = self._trained().agent.greedy(obs.reshape(-1, obs.shape[-1]))
        return actions if obs.ndim > 1 else actions[0]

    def evaluate(self, episodes: int | None = None, seed: int | None = None) -> dict[str, float]:
        """Evaluation summary on fixed seeded episodes (default: the run's evaluation episodes), by the
        task's protocol (`eval_epsilon`; greedy by default)."""
        result = self._trained()
        config = self.config
        episodes = config.eval_episodes if episodes is None else episodes
        seed = config.eval_seed if seed is None else seed
        policy = evaluation_policy(result.agent, config, seed)
        return task_of(config).summary(task_episodes(policy, config, episodes, seed))

    @property
    def score(self) -> float:
        """The final evaluation's score (the task's: e.g. success rate, primary return)."""
        return float(self._trained().final_eval[task_of(self.config).score_column])

    def frames(self) -> dict[str, Any]:
        """The run's records as DataFrames: episodes, weight_updates, evals."""
        return self._trained().frames()

    def save(self, runs_dir: str | Path, run_id: str | None = None, overwrite: bool = False) -> Path:
        """Store the trained run under `runs_dir/<run id>/` (manifest, tables, checkpoint); its path."""
        from prefmorl_cli.experiment.runner import store_result
        from prefmorl_cli.experiment.store import create_run

        result = self._trained()
        run = create_run(Path(runs_dir), self.config, run_id=run_id, overwrite=overwrite)
        run.mark_started()
        store_result(run, result)
        run.mark_finished(result.final_eval)
        return run.path


def _dotted(data: Mapping[str, Any]) -> dict[str, Any]:
    """A config's `to_dict` as the dotted settings `__init__` collects (`dqn.gamma`), sections opened."""
    sections = {section for section, _ in _SECTIONS if section is not None}
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in sections:
            out.update({f"{key}.{field}": item for field, item in value.items()})
        else:
            out[key] = value
    return out


def _registered() -> tuple[str, ...]:
    from prefmorl_cli.tasks import task_names

    return task_names()


def _as_task(task: Any, name: str | None, objective_names: tuple[str, ...] | None) -> Task:
    if isinstance(task, Task):
        if task.name not in _registered():
            register_task(task)
        return task
    if isinstance(task, str):
        if task in _registered():
            return get_task(task)
        from prefmorl_cli.tasks import gym_task

        return gym_task(task)
    if not callable(task):
        raise TypeError(f"task must be a task name, a Gymnasium id, a Task or an env factory, got {task!r}")
    factory = task
    task_name = name or f"custom-{getattr(factory, '__name__', 'env')}".replace("_", "-")

    def make_env(**kwargs: Any) -> gym.Env:
        return flat_float_observations(factory(**kwargs))

    probe = make_env()
    try:
        dim = env_shape(probe).reward_dim if hasattr(probe, "reward_space") else 0
    except AttributeError:
        dim = 0
    finally:
        probe.close()
    names = tuple(objective_names) if objective_names else tuple(f"r{i}" for i in range(dim or 1))
    return register_task(
        Task(name=task_name, make_env=make_env, objective_names=names, description="an env of one's own"),
        replace=True,
    )
