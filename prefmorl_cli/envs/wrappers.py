"""Wrappers that choose which objectives a learner sees and scalarise them with fixed weights."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from prefmorl_cli.envs.delivery import NUM_OBJECTIVES, EfficientDelivery


class SelectObjectives(gym.Wrapper):
    """Keep only some objectives of the vector reward, e.g. (0, 1) for the paper's two-objective setting.

    The world is unchanged (the accelerator is still there); only the reward vector shrinks.
    `info["objectives"]` keeps the full vector.
    """

    def __init__(self, env: gym.Env, objectives: Sequence[int]) -> None:
        super().__init__(env)
        full = env.get_wrapper_attr("reward_space").shape[0]
        self.objectives = tuple(int(i) for i in objectives)
        if not self.objectives or len(set(self.objectives)) != len(self.objectives):
            raise ValueError(f"objectives must be distinct indices, got {objectives}")
        if not all(0 <= i < full for i in self.objectives):
            raise ValueError(f"objectives must be indices in [0, {full}), got {objectives}")
        self.reward_space = spaces.Box(0.0, 1.0, (len(self.objectives),), dtype=np.float32)
        self.reward_dim = len(self.objectives)

    def step(self, action: Any) -> tuple[Any, np.ndarray, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward[list(self.objectives)], terminated, truncated, info


class LinearScalarization(gym.Wrapper):
    """Turn the vector reward into `weights @ reward` so that single-objective libraries can train on it.

    The vector is kept in `info["vector_reward"]`, as MO-Gymnasium's `LinearReward` does.
    """

    def __init__(self, env: gym.Env, weights: Sequence[float]) -> None:
        super().__init__(env)
        dim = env.get_wrapper_attr("reward_space").shape[0]
        self.weights = np.asarray(weights, dtype=np.float64)
        if self.weights.shape != (dim,):
            raise ValueError(f"need {dim} weights, one per objective, got {len(self.weights)}")
        if not np.all(np.isfinite(self.weights)):
            raise ValueError("weights must be finite")

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info, vector_reward=np.asarray(reward).copy())
        return obs, float(self.weights @ reward), terminated, truncated, info


class ScalarDelivery(EfficientDelivery):
    """Efficient Delivery with a fixed-weight scalar reward, as a plain (unwrapped) env.

    The form that single-objective libraries and Gymnasium's `check_env` expect: `reward` is
    `weights @ reward_vector[objectives]`, and `info["vector_reward"]` keeps the selected vector.
    """

    def __init__(
        self,
        weights: Sequence[float] = (1.0, 0.5, 0.5),
        objectives: Sequence[int] | None = None,
        render_mode: str | None = None,
        **constants: Any,
    ) -> None:
        super().__init__(render_mode=render_mode, **constants)
        self.objectives = (
            tuple(range(len(weights))) if objectives is None else tuple(int(i) for i in objectives)
        )
        self.weights = np.asarray(weights, dtype=np.float64)
        if self.weights.shape != (len(self.objectives),) or not all(
            0 <= i < NUM_OBJECTIVES for i in self.objectives
        ):
            raise ValueError(f"need one weight per objective index in [0, {NUM_OBJECTIVES}), got {weights}")

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:  # type: ignore[override]
        obs, reward, terminated, truncated, info = super().step(action)
        selected = reward[list(self.objectives)]
        info["vector_reward"] = selected
        return obs, float(self.weights @ selected), terminated, truncated, info


def make_delivery(
    objectives: Sequence[int] = tuple(range(NUM_OBJECTIVES)),
    weights: Sequence[float] | None = None,
    render_mode: str | None = None,
    **constants: Any,
) -> gym.Env:
    """Efficient Delivery with the given objectives, scalarised when `weights` is given."""
    env: gym.Env = EfficientDelivery(render_mode=render_mode, **constants)
    if tuple(objectives) != tuple(range(NUM_OBJECTIVES)):
        env = SelectObjectives(env, objectives)
    if weights is not None:
        env = LinearScalarization(env, weights)
    return env
