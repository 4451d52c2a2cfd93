"""Batched collection for tasks without a NumPy-batched env: Gymnasium's vector API, vector rewards.

`GymVectorEnv` steps N copies of a task's env through `gymnasium.vector.SyncVectorEnv` (one
process) or `AsyncVectorEnv` (a process per env, for slow envs) with SAME_STEP autoreset, the
semantics the training loop relies on (and that `DeliveryVectorEnv` gives with
`autoreset_mode="SameStep"`): the step that ends an episode returns the next episode's first
observation, and the last one is in `info["final_obs"]`, here one dense (N, obs) float32 array.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

VECTOR_MODES: tuple[str, ...] = ("sync", "async")


class _VectorRewardSyncVectorEnv(SyncVectorEnv):
    """`SyncVectorEnv` whose reward buffer holds a vector per env instead of a scalar."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], reward_dim: int, **kwargs: Any) -> None:
        super().__init__(env_fns, **kwargs)
        self._rewards = np.zeros((self.num_envs, reward_dim), dtype=np.float64)


class GymVectorEnv:
    """N envs of a task stepped together with Gymnasium's vector API and SAME_STEP autoreset.

    `step` returns float32 observations (N, obs), float32 rewards (N, k), the termination and
    truncation flags, and Gymnasium's info dict with `final_obs` made one (N, obs) array (rows of
    envs that did not finish hold their current observation). It has no `state_dict`: a run on
    such an env is not resumed mid-way (it starts over).
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        reward_dim: int,
        mode: str = "sync",
    ) -> None:
        if mode not in VECTOR_MODES:
            raise ValueError(f"vector mode must be one of {', '.join(VECTOR_MODES)}, got {mode!r}")
        self.reward_dim = int(reward_dim)
        if mode == "async":
            self.venv: gym.vector.VectorEnv = AsyncVectorEnv(
                list(env_fns), autoreset_mode=AutoresetMode.SAME_STEP
            )
        else:
            self.venv = _VectorRewardSyncVectorEnv(
                list(env_fns), self.reward_dim, autoreset_mode=AutoresetMode.SAME_STEP
            )
        self.num_envs = self.venv.num_envs
        self.single_observation_space = self.venv.single_observation_space
        self.single_action_space = self.venv.single_action_space

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.venv.reset(seed=seed if seed is None or isinstance(seed, int) else list(seed))
        return np.asarray(obs, dtype=np.float32), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        obs, reward, terminated, truncated, info = self.venv.step(np.asarray(actions))
        obs = np.asarray(obs, dtype=np.float32)
        reward = np.asarray(reward, dtype=np.float32).reshape(self.num_envs, self.reward_dim)
        if "final_obs" in info:
            dense = obs.copy()
            for i in np.flatnonzero(info["_final_obs"]):
                dense[i] = info["final_obs"][i]
            info = dict(info, final_obs=dense)
        return obs, reward, np.asarray(terminated, bool), np.asarray(truncated, bool), info

    def close(self) -> None:
        self.venv.close()

    def __enter__(self) -> GymVectorEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
