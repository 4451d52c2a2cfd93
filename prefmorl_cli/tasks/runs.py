"""The task of a run's config: looked up, filled in with the task's defaults, and checked."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from prefmorl_cli.config import DELIVERY_TASK, GYM_TASK, TrainConfig
from prefmorl_cli.tasks.base import EnvShape, Task, TaskError, get_task
from prefmorl_cli.tasks.gym_env import _provider, gym_task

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
    """`config` with the task's defaults where it leaves them open: the helpers (None: the task's
    default helpers, or for the expert the objectives its weighting is over) and, for a task other
    than Efficient Delivery, the expert weights while they are the benchmark's default (the task's
    own expert weights, else all ones)."""
    if is_delivery(config):
        return config
    task = task_of(config)
    section = config.task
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
    if config.expert_weights == TrainConfig.expert_weights:
        count = 1 + len(section.helpers or ())
        weights = task.expert_weights if own else None
        if weights is None or len(weights) != count:
            weights = (1.0,) * count
        config = dataclasses.replace(config, expert_weights=tuple(float(w) for w in weights))
    return config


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
        if not 0 <= index < dim:
            raise TaskError(f"{name} objective {index} is out of range: {task.name} has {dim} objectives")
    return shape


def task_label(config: TrainConfig) -> str:
    """The task as `runs` and `compare` show it: its name, or the env id of a "gym" task."""
    return config.task.env_id if config.task.name == GYM_TASK else config.task.name


def task_versions(config: TrainConfig) -> dict[str, str | None]:
    """Versions of the packages that provide the run's env (none beyond prefmorl's for the benchmark)."""
    if is_delivery(config):
        return {}
    modules = list(task_of(config).packages)
    if config.task.name == GYM_TASK:
        provider = _provider(config.task.env_id)
        if provider:
            modules.append(provider[0])
        if "lunar" in config.task.env_id.lower():
            modules.append("Box2D")
    versions: dict[str, str | None] = {}
    for module in dict.fromkeys(modules):
        distribution = _DISTRIBUTIONS.get(module, module)
        try:
            versions[distribution] = version(distribution)
        except PackageNotFoundError:
            versions[distribution] = None
    return versions
