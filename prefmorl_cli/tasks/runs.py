"""The task of a run's config: looked up, filled in with the task's defaults, and checked."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from prefmorl_cli.config import (
    DEFAULT_TASK,
    FORMER_SECTIONS,
    GYM_TASK,
    LATER_SECTIONS,
    ConfigError,
    TrainConfig,
    from_dict,
    show,
    validate,
    with_former_values,
)
from prefmorl_cli.config import identity as cfg_identity
from prefmorl_cli.tasks.base import EnvShape, Task, TaskError, find_task, get_task, registered_tasks
from prefmorl_cli.tasks.gym_env import gym_task

#: Distributions whose versions the manifest records for a task's env module (beyond prefmorl's own).
_DISTRIBUTIONS = {"mo_gymnasium": "mo-gymnasium", "minigrid": "minigrid", "Box2D": "box2d"}


def task_of(config: TrainConfig) -> Task:
    """The `Task` a config names (a registered one, or the Gymnasium env of a "gym" task)."""
    if config.task.name == GYM_TASK:
        return gym_task(config.task.env_id, config.task.env_kwargs)
    return get_task(config.task.name)


def env_kwargs(config: TrainConfig) -> dict[str, Any]:
    """The keyword arguments the run's envs are made with (those not given are the task's defaults)."""
    return dict(config.task.env_kwargs)


def identity(config: TrainConfig) -> dict[str, Any]:
    """`config.identity` in the layout the run's task has always hashed its ids in (its `former_identity`)."""
    task = find_task(config.task.name)
    return cfg_identity(config, task.former_identity if task is not None else None)


def config_from_dict(data: Any) -> TrainConfig:
    """A manifest's config, of today's layout or of the one before the task model (`objectives` and
    the `env` section on every run), which its task converts (`Task.upgrade`); ValueError if neither."""
    if isinstance(data, dict) and any(key in data for key in FORMER_SECTIONS):
        former = {key: data[key] for key in FORMER_SECTIONS if key in data}
        data = {key: value for key, value in data.items() if key not in FORMER_SECTIONS}
        section = data.get("task") if isinstance(data.get("task"), dict) else {}
        # A manifest without a task section is of the one task there was (`config.LATER_SECTIONS`).
        task = find_task(section.get("name", LATER_SECTIONS["task"]["name"]))
        if task is not None and task.upgrade is not None:
            data = task.upgrade(data, former)
    if isinstance(data, dict):
        data = with_former_values(data)
    return from_dict(TrainConfig, data)


def unalias(settings: Mapping[str, Any]) -> dict[str, Any]:
    """Settings by dotted path with every task's own spellings (`Task.alias`: Efficient Delivery's
    `objectives` and `env.SETTING`) turned into config paths; ConfigError for one given on a run
    of another task, whatever its value. `task.env_kwargs.KEY` paths go into the env kwargs."""
    out = dict(settings)
    name = out.get("task.name", DEFAULT_TASK) if not out.get("task.env_id") else GYM_TASK  # the default's
    for path, value in settings.items():
        for task in registered_tasks():
            if task.alias is None:
                continue
            translated = task.alias(path, value) if task.name == name else task.alias(path, None)
            if translated is None:
                continue
            if task.name != name:
                label = out.get("task.env_id") or name
                raise ConfigError(path, f"is {task.title or task.name}'s setting; {label} does not take it")
            del out[path]
            out[translated[0]] = translated[1]
            break
    kwargs = {
        p.removeprefix("task.env_kwargs."): v for p, v in out.items() if p.startswith("task.env_kwargs.")
    }
    if kwargs:
        out = {p: v for p, v in out.items() if not p.startswith("task.env_kwargs.")}
        given = out.get("task.env_kwargs") or {}
        if not isinstance(given, Mapping):
            raise ConfigError("task.env_kwargs", f"must be a table of settings, got {show(given)}")
        out["task.env_kwargs"] = {**given, **kwargs}
    return out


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
    task.check_kwargs(config.task.env_kwargs)
    if not env:
        return
    limit = task.max_episode_steps(env_kwargs(config))
    if limit is None:
        return
    lengths = {"dqn.n_step": config.dqn.n_step, "learner.segment_length": config.learner.segment_length}
    for path, value in lengths.items():
        if value > limit:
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


def sees_helper_returns(config: TrainConfig) -> bool:
    """Whether the run's learners see the episode's helper returns beside the observation (pmorl with
    `learner.helper_returns_input`)."""
    return config.method == "pmorl" and config.learner.helper_returns_input


def sees_repeats(config: TrainConfig) -> bool:
    """Whether the run's learners see whether the episode was already at each observation (pmorl with
    `learner.repeat_input`)."""
    return config.method == "pmorl" and config.learner.repeat_input


def extra_inputs(config: TrainConfig) -> int:
    """How many inputs the run's learners see after the env's observation: one per helper with the
    episode's helper returns, then one with the repeat flag."""
    helpers = len(helper_columns(config)) if sees_helper_returns(config) else 0
    return helpers + int(sees_repeats(config))


def helper_columns(config: TrainConfig) -> tuple[int, ...]:
    """The reward-vector columns of the run's helpers, in the order the learner sees them."""
    return tuple(resolve(config).objective_indices[1:])


def run_shape(config: TrainConfig) -> EnvShape:
    """The shape the run's networks are built for: the env's, with the inputs after it the run's
    learners see (`extra_inputs`)."""
    shape = task_of(config).shape(env_kwargs(config))
    if not extra_inputs(config):
        return shape
    return dataclasses.replace(shape, obs_dim=shape.obs_dim + extra_inputs(config))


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
