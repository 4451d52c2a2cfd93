"""Efficient Delivery as a task: the benchmark env, its NumPy-batched env and the scripted planner."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from prefmorl_cli.config import OBJECTIVE_NAMES, OBJECTIVE_SETS, ConfigError, EnvConfig, TrainConfig, show
from prefmorl_cli.envs.delivery import DeliveryVectorEnv, EfficientDelivery
from prefmorl_cli.tasks.base import Task, register_task

NAME = "efficient-delivery"


def make_vector_env(
    num_envs: int, *, autoreset_mode: Any = "SameStep", **env_kwargs: Any
) -> DeliveryVectorEnv:
    """`DeliveryVectorEnv` with the run's constants (the fields of `EnvConfig`)."""
    return DeliveryVectorEnv(num_envs, autoreset_mode=autoreset_mode, **env_kwargs)


def episode_metrics(returns: np.ndarray, terminated: bool) -> dict[str, Any]:
    """The benchmark's own episode columns: deliveries, charges, pickups, crashed."""
    return {
        "deliveries": float(returns[0]),
        "charges": float(returns[1]),
        "pickups": float(returns[2]),
        "crashed": bool(terminated),
    }


def episode_limit(**env_kwargs: Any) -> int:
    """Episodes are truncated after `episode_length` steps."""
    return EnvConfig(**env_kwargs).episode_length


#: The helper selections of the 1-, 2- and 3-objective settings (`--objectives N`).
HELPER_SETS: dict[tuple[int, ...], int] = {indices[1:]: n for n, indices in OBJECTIVE_SETS.items()}
EXPERT_WEIGHTS = (1.0, 0.5, 0.5)


def resolve(config: TrainConfig) -> TrainConfig:
    """The benchmark's spelling of the task settings: helpers as `objectives`, env kwargs as the env
    section (so a run given either way has one config and one id), the primary 0 and, when not given,
    the expert weights (1, 0.5, 0.5) over the objectives the expert is given."""
    task = config.task
    changes: dict[str, Any] = {}
    if task.helpers is not None:
        if task.helpers not in HELPER_SETS:
            raise ConfigError(
                "task.helpers",
                "must be one of Efficient Delivery's selections: 1,2 (3 objectives), 1 (2) or none (1), "
                f"got {show(task.helpers) or 'none'}",
            )
        changes["objectives"] = HELPER_SETS[task.helpers]
    if task.env_kwargs:
        fields = {f.name for f in dataclasses.fields(EnvConfig)}
        unknown = sorted(set(task.env_kwargs) - fields)
        if unknown:
            raise ConfigError(
                "task.env_kwargs",
                f"has no setting {unknown[0]!r} on {NAME}; it takes {', '.join(sorted(fields))}",
            )
        env = dataclasses.asdict(config.env) | dict(task.env_kwargs)
        changes["env"] = EnvConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in env.items()})
    primary = 0 if task.primary is None else task.primary
    section = dataclasses.replace(task, primary=primary, helpers=None, env_kwargs={})
    config = dataclasses.replace(config, **changes, task=section)
    weights = config.expert_weights
    if weights is None:
        # Every method's config holds the weights (ids hash them); only the expert's are its objectives.
        count = len(OBJECTIVE_SETS[config.objectives]) if config.method == "expert" else len(EXPERT_WEIGHTS)
        config = dataclasses.replace(config, expert_weights=EXPERT_WEIGHTS[:count])
    elif config.method == "expert" and task.helpers is not None and len(weights) != 1 + len(task.helpers):
        raise ConfigError(
            "expert_weights",
            f"must hold {1 + len(task.helpers)} values, one for the primary and each helper, "
            f"got {show(weights)}",
        )
    return config


TASK = register_task(
    Task(
        name=NAME,
        make_env=lambda **kwargs: EfficientDelivery(**kwargs),
        objective_names=OBJECTIVE_NAMES,
        primary=0,
        helpers=(1, 2),
        make_vector_env=make_vector_env,
        kwargs=EnvConfig,
        episode_limit=episode_limit,
        resolve=resolve,
        score="deliveries",
        score_label="deliveries per episode",
        expert_weights=(1.0, 0.5, 0.5),
        reference="prefmorl_cli.reference.planner:reference_score",
        reference_label="planner",
        weight_map="prefmorl_cli.analysis.figures:weight_maps",
        episode_metrics=episode_metrics,
        objective_columns=("deliveries", "charges", "pickups"),
        description="the benchmark: a UAV delivers packages, recharges, picks up accelerators",
    )
)
