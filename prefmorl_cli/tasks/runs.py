"""The task of a run's config: looked up, filled in with the task's defaults, and checked."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import asdict
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from prefmorl_cli.config import DELIVERY_TASK, GYM_TASK, ConfigError, TrainConfig, validate
from prefmorl_cli.tasks.base import EnvShape, Task, TaskError, get_task
from prefmorl_cli.tasks.gym_env import gym_task

#: Distributions whose versions the manifest records for a task's env module (beyond prefmorl's own).
_DISTRIBUTIONS = {"mo_gymnasium": "mo-gymnasium", "minigrid": "minigrid", "Box2D": "box2d"}


def task_of(config: TrainConfig) -> Task:
    """The `Task` a config names (a registered one, or the Gymnasium env of a "gym" task)."""
    if config.task.name == GYM_TASK:
        return gym_task(config.task.env_id, config.task.env_kwargs)
    return get_task(config.task.name)


def env_kwargs(config: TrainConfig) -> dict[str, Any]:
    """The keyword arguments the run's envs are made with (Efficient Delivery's are its `env` section)."""
    if config.task.name == DELIVERY_TASK:
        return asdict(config.env)
    return dict(config.task.env_kwargs)


def is_delivery(config: TrainConfig) -> bool:
    """Whether the run is on Efficient Delivery (its records, planner and weight maps)."""
    return config.task.name == DELIVERY_TASK


def resolve(config: TrainConfig) -> TrainConfig:
    """`config` with the task's defaults where it leaves them open ("not given", None): the primary,
    the helpers (the task's default helpers, or for the expert the objectives its weighting is over)
    and the expert weights (the task's own when the run keeps its primary and its helpers are the
    weighting's, else all ones). A task may do it its own way (`Task.resolve`)."""
    task = task_of(config)
    if task.resolve is not None:
        return task.resolve(config)
    section = config.task
    if section.primary is None:
        section = dataclasses.replace(section, primary=task.primary)
    own = section.primary == task.primary
    if section.helpers is None:
        if not own:
            helpers = _others(task, section.primary)
        elif config.method == "expert":
            helpers = task.expert_objectives()[1:]
        else:
            helpers = task.default_helpers()
        section = dataclasses.replace(section, helpers=helpers)
    config = dataclasses.replace(config, task=section)
    if config.expert_weights is None:
        count = 1 + len(section.helpers or ())
        # The task's weighting is over its expert objectives: an expert given other helpers weighs
        # them all 1. (The other methods only store the weights; they keep the ids they always had.)
        over_others = config.method == "expert" and section.helpers != task.expert_objectives()[1:]
        weights = task.expert_weights if own and not over_others else None
        if weights is None or len(weights) != count:
            weights = (1.0,) * count
        config = dataclasses.replace(config, expert_weights=tuple(float(w) for w in weights))
    return config


#: Settings that only Efficient Delivery has (the CLI's `--objectives` and `--env-*`), by dotted path.
DELIVERY_ONLY: tuple[str, ...] = ("objectives", "env")


def refuse_foreign(config: TrainConfig, given: Iterable[str]) -> None:
    """ConfigError when a setting only Efficient Delivery has is among the `given` dotted paths of a
    run on another task, whatever its value (a default given is given)."""
    if is_delivery(config):
        return
    for path in given:
        if path.split(".")[0] in DELIVERY_ONLY:
            label = task_label(config)
            takes = "helpers (--helpers)" if path == "objectives" else "env kwargs (--env-kwargs)"
            raise ConfigError(path, f"is Efficient Delivery's setting; {label} takes {takes}")


def check_config(config: TrainConfig, *, env: bool = True) -> None:
    """ConfigError for the first setting outside its domain: the config's own (`config.validate`),
    then the task's: its env kwargs' declared domains and, with `env` (it may make the env), the
    n-step and window lengths against the task's episode bound (none: no bound)."""
    validate(config)
    try:
        task = task_of(config)
    except TaskError:
        if env:
            raise
        return  # a stored run of a task this process cannot make: `finished_problem` says so
    if is_delivery(config):
        task.check_kwargs(dataclasses.asdict(config.env))  # the env section's rules are its kwargs'
    else:
        task.check_kwargs(config.task.env_kwargs)
    if not env:
        return
    limit = task.max_episode_steps(env_kwargs(config))
    if limit is None:
        return
    bound = "env.episode_length" if is_delivery(config) else ""
    lengths = {"dqn.n_step": config.dqn.n_step, "learner.segment_length": config.learner.segment_length}
    for path, value in lengths.items():
        if value <= limit:
            continue
        if bound:
            raise ConfigError(path, f"must be <= {{n1}} ({limit}), got {value}", {"n1": bound})
        label = task_label(config)
        raise ConfigError(path, f"must be <= the episode length of {label} ({limit}), got {value}")


def _others(task: Task, primary: int) -> tuple[int, ...]:
    return tuple(i for i in range(len(task.objective_names)) if i != primary)


def check_task(config: TrainConfig) -> EnvShape:
    """TaskError (one line) unless the task exists, its packages are installed, its env is one
    prefmorl can learn on and every objective index is in its reward vector; the env's shape."""
    task = task_of(config)
    shape = task.shape(env_kwargs(config))
    dim = shape.reward_dim
    indices = [("primary", config.task.primary), *(("helper", h) for h in config.task.helpers or ())]
    for name, index in indices:
        if index is not None and not 0 <= index < dim:
            raise TaskError(f"{name} objective {index} is out of range: {task.name} has {dim} objectives")
    return shape


def task_label(config: TrainConfig) -> str:
    """The task as `runs` and `compare` show it: its name, or the env id of a "gym" task."""
    return config.task.env_id if config.task.name == GYM_TASK else config.task.name


def task_versions(config: TrainConfig) -> dict[str, str | None]:
    """Versions of the packages the run's task declares it needs (`Task.packages`)."""
    versions: dict[str, str | None] = {}
    for module in dict.fromkeys(task_of(config).packages):
        distribution = _DISTRIBUTIONS.get(module, module)
        try:
            versions[distribution] = version(distribution)
        except PackageNotFoundError:
            versions[distribution] = None
    return versions
