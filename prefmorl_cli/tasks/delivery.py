"""Efficient Delivery as a task: the benchmark env, its NumPy-batched env and the scripted planner."""

from __future__ import annotations

from typing import Any

import numpy as np

from prefmorl_cli.config import OBJECTIVE_NAMES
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


TASK = register_task(
    Task(
        name=NAME,
        make_env=lambda **kwargs: EfficientDelivery(**kwargs),
        objective_names=OBJECTIVE_NAMES,
        primary=0,
        helpers=(1, 2),
        make_vector_env=make_vector_env,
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
