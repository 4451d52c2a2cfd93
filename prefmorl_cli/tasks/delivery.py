"""Efficient Delivery as a task: the benchmark env, its NumPy-batched env and the scripted planner."""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from typing import Any

import numpy as np

from prefmorl_cli.config import ConfigError, TrainConfig, show
from prefmorl_cli.envs.delivery import OBJECTIVE_NAMES, DeliveryVectorEnv, EfficientDelivery, EnvConfig
from prefmorl_cli.tasks.base import Task, register_task

NAME = "efficient-delivery"
#: The objectives the learner is given for `--objectives 1|2|3` (indices into the reward vector).
OBJECTIVE_SETS: dict[int, tuple[int, ...]] = {1: (0,), 2: (0, 1), 3: (0, 1, 2)}
#: Those settings as helper selections, the task's only ones.
HELPER_SETS: dict[tuple[int, ...], int] = {indices[1:]: n for n, indices in OBJECTIVE_SETS.items()}
EXPERT_WEIGHTS = (1.0, 0.5, 0.5)


def make_vector_env(
    num_envs: int, *, autoreset_mode: Any = "SameStep", **env_kwargs: Any
) -> DeliveryVectorEnv:
    """`DeliveryVectorEnv` with the run's constants (the fields of `EnvConfig`)."""
    return DeliveryVectorEnv(num_envs, autoreset_mode=autoreset_mode, **env_config(env_kwargs).__dict__)


def episode_metrics(returns: np.ndarray, terminated: bool) -> dict[str, Any]:
    """The benchmark's own episode columns: deliveries, charges, pickups, crashed."""
    return {
        "deliveries": float(returns[0]),
        "charges": float(returns[1]),
        "pickups": float(returns[2]),
        "crashed": bool(terminated),
    }


def env_config(env_kwargs: Mapping[str, Any]) -> EnvConfig:
    """The world of a run's env kwargs (those not given at the benchmark's)."""
    return EnvConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in env_kwargs.items()})


def episode_limit(**env_kwargs: Any) -> int:
    """Episodes are truncated after `episode_length` steps."""
    return env_config(env_kwargs).episode_length


def resolve(config: TrainConfig) -> TrainConfig:
    """What a config leaves open, the benchmark's way: the primary 0; the helpers (1, 2), or for an
    expert given weights the objectives they weigh; the expert weights (1, 0.5, 0.5) over the
    objectives the expert is given (every other method stores the three, as its id always hashed)."""
    task, weights = config.task, config.expert_weights
    if task.primary not in (None, 0):
        raise ConfigError("task.primary", f"must be 0 on Efficient Delivery (deliveries), got {task.primary}")
    helpers = task.helpers
    if helpers is None:
        given = config.method == "expert" and weights is not None and len(weights) in OBJECTIVE_SETS
        helpers = OBJECTIVE_SETS[len(weights) if given else 3][1:]  # type: ignore[arg-type]
    if helpers not in HELPER_SETS:
        raise ConfigError(
            "task.helpers",
            "must be one of Efficient Delivery's selections: 1,2 (3 objectives), 1 (2) or none (1), "
            f"got {show(helpers) or 'none'}",
        )
    if weights is None:
        count = 1 + len(helpers) if config.method == "expert" else len(EXPERT_WEIGHTS)
        weights = EXPERT_WEIGHTS[:count]
    section = dataclasses.replace(task, primary=0, helpers=tuple(helpers))
    return dataclasses.replace(config, task=section, expert_weights=tuple(weights))


def former_identity(data: dict[str, Any]) -> dict[str, Any]:
    """A config's dict in the layout the benchmark's run ids hash: its helpers as `objectives` (what a
    dqn run always hashed: 3), its env kwargs as the whole `env` section, and the task section at the
    values it had before other tasks (so left out)."""
    task = data["task"]
    helpers = tuple(task["helpers"] if task["helpers"] is not None else OBJECTIVE_SETS[3][1:])
    objectives = HELPER_SETS.get(helpers, 3) if data["method"] != "dqn" else 3
    env = dataclasses.asdict(env_config(task["env_kwargs"]))
    former_task = {**task, "env_kwargs": {}, "primary": 0, "helpers": None}
    return {**data, "objectives": objectives, "env": env, "task": former_task}


def upgrade(data: dict[str, Any], former: Mapping[str, Any]) -> dict[str, Any]:
    """A manifest's config of the layout before the task model (`objectives` and the `env` section
    beside the task): the objectives as helpers (an expert's are its weights'), the env section as
    the env kwargs that differ from the benchmark's."""
    data = {**data, "task": dict(data.get("task", {}))}
    objectives = former.get("objectives", 3)
    weights = data.get("expert_weights")
    if data.get("method") == "expert" and isinstance(weights, list) and len(weights) in OBJECTIVE_SETS:
        objectives = len(weights)
    if data.get("method") == "dqn" or objectives not in OBJECTIVE_SETS:
        objectives = 3
    data["task"]["helpers"] = list(OBJECTIVE_SETS[objectives][1:])
    default = dataclasses.asdict(EnvConfig())
    env = former.get("env") or {}
    kwargs = {
        k: v
        for k, v in env.items()
        if k not in default or list(np.atleast_1d(v)) != list(np.atleast_1d(default[k]))
    }
    data["task"]["env_kwargs"] = {**kwargs, **data["task"].get("env_kwargs", {})}
    return data


def summarise(frame: Any) -> dict[str, float]:
    """The benchmark's evaluation summary (`training.evaluation.summarise`)."""
    from prefmorl_cli.training.evaluation import summary_of_episodes  # the layer above: at call time

    return summary_of_episodes(frame)


def alias(path: str, value: Any) -> tuple[str, Any] | None:
    """The benchmark's own spellings: `objectives` N is the helper selection of N objectives, and
    `env.SETTING` (the CLI's `--env-SETTING`) is the env kwarg SETTING; None for any other path."""
    if path == "objectives":
        if value is None:
            return "task.helpers", None  # asked only whether the path is the task's
        if isinstance(value, bool) or value not in OBJECTIVE_SETS:
            raise ConfigError("objectives", f"must be one of 1, 2, 3, got {show(value)}")
        return "task.helpers", OBJECTIVE_SETS[value][1:]
    if path.startswith("env.") and path != "env.id" and path != "env.kwargs":
        return f"task.env_kwargs.{path.removeprefix('env.')}", value
    return None


TASK = register_task(
    Task(
        name=NAME,
        title="Efficient Delivery",
        make_env=lambda **kwargs: EfficientDelivery(**env_config(kwargs).__dict__),
        objective_names=OBJECTIVE_NAMES,
        primary=0,
        helpers=(1, 2),
        make_vector_env=make_vector_env,
        kwargs=EnvConfig,
        episode_limit=episode_limit,
        resolve=resolve,
        former_identity=former_identity,
        id_prefix=False,
        expert_weights_variant=True,
        planner="prefmorl_cli.reference.planner:planner_episodes",
        playback="prefmorl_cli.cli.playback:play_episode",
        upgrade=upgrade,
        alias=alias,
        alias_hints={
            "objectives": int,
            **{f"env.{k}": v for k, v in typing.get_type_hints(EnvConfig).items()},
        },
        episode_fields=(
            ("deliveries", "float"),
            ("charges", "float"),
            ("pickups", "float"),
            ("crashed", "bool"),
        ),
        score="deliveries",
        score_label="deliveries per episode",
        expert_weights=(1.0, 0.5, 0.5),
        reference="prefmorl_cli.reference.planner:reference_score",
        reference_label="planner",
        figure_gamma=0.9,
        weight_map="prefmorl_cli.analysis.figures:weight_maps",
        episode_metrics=episode_metrics,
        play_episodes="prefmorl_cli.training.evaluation:evaluate_episodes",
        summarise=summarise,
        objective_columns=("deliveries", "charges", "pickups"),
        description="the benchmark: a UAV delivers packages, recharges, picks up accelerators",
    )
)
