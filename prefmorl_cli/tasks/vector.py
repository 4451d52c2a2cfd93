"""Batched collection for tasks without a NumPy-batched env: Gymnasium's vector API, vector rewards.

`GymVectorEnv` steps N copies of a task's env through `gymnasium.vector.SyncVectorEnv` (one
process) or `AsyncVectorEnv` (a process per env, for slow envs) with SAME_STEP autoreset, the
semantics the training loop relies on (and that `DeliveryVectorEnv` gives with
`autoreset_mode="SameStep"`): the step that ends an episode returns the next episode's first
observation, and the last one is in `info["final_obs"]`, here one dense (N, obs) float32 array.

A Gymnasium env (a Box2D world, a MiniGrid grid) cannot be snapshotted, but it can be rebuilt: an
episode is a function of how it was reset (the seed, or the env's generator state when reset without
one, as autoreset does) and of the actions taken since. `GymVectorEnv` records both for each env,
and `load_state_dict` resets a fresh env the same way and replays the actions, then checks that it
reached the saved observation bit for bit (else ValueError: that env is not rebuilt exactly).
"""

from __future__ import annotations

import copy
import hashlib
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


class _ResetPoint(gym.Wrapper):
    """Records how its env was last reset: the seed, or the generator state it was reset from."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.point: dict[str, Any] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self.point = {
            "seed": seed,
            # Without a seed the env draws its next episode from its own generator's current state.
            "generator": None if seed is not None else self.unwrapped.np_random.bit_generator.state,
            "options": copy.deepcopy(options),
        }
        return self.env.reset(seed=seed, options=options)

    def reset_from(self, point: dict[str, Any]) -> Any:
        """Reset exactly as `point` (a `self.point`) says the env was reset."""
        if point["seed"] is None:
            self.unwrapped.np_random.bit_generator.state = copy.deepcopy(point["generator"])
        return self.reset(seed=point["seed"], options=copy.deepcopy(point["options"]))


def _recording(make: Callable[[], gym.Env]) -> Callable[[], gym.Env]:
    return lambda: _ResetPoint(make())


class GymVectorEnv:
    """N envs of a task stepped together with Gymnasium's vector API and SAME_STEP autoreset.

    `step` returns float32 observations (N, obs), float32 rewards (N, k), the termination and
    truncation flags, and Gymnasium's info dict with `final_obs` made one (N, obs) array (rows of
    envs that did not finish hold their current observation). In sync mode `state_dict` records
    each env's last reset and the actions since, from which `load_state_dict` rebuilds the envs
    (`resumable`); the async mode's envs live in other processes and are not recorded.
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
        self.resumable = mode == "sync"
        if mode == "async":
            self.venv: gym.vector.VectorEnv = AsyncVectorEnv(
                list(env_fns), autoreset_mode=AutoresetMode.SAME_STEP
            )
        else:
            self.venv = _VectorRewardSyncVectorEnv(
                [_recording(fn) for fn in env_fns], self.reward_dim, autoreset_mode=AutoresetMode.SAME_STEP
            )
        self.num_envs = self.venv.num_envs
        # The actions each env took since its last reset, and the last observations returned.
        self._actions: list[list[Any]] = [[] for _ in range(self.num_envs)]
        self._obs: np.ndarray | None = None
        self.single_observation_space = self.venv.single_observation_space
        self.single_action_space = self.venv.single_action_space

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.venv.reset(seed=seed if seed is None or isinstance(seed, int) else list(seed))
        self._actions = [[] for _ in range(self.num_envs)]
        self._obs = np.asarray(obs, dtype=np.float32)
        return self._obs.copy(), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions)
        obs, reward, terminated, truncated, info = self.venv.step(actions)
        obs = np.asarray(obs, dtype=np.float32)
        if self.resumable:
            ends = (np.asarray(terminated) | np.asarray(truncated)).tolist()
            for i, (action, done) in enumerate(zip(actions.tolist(), ends, strict=True)):
                if done:
                    self._actions[i].clear()  # autoreset: the env's next episode has begun
                else:
                    self._actions[i].append(action)
            self._obs = obs.copy()
        reward = np.asarray(reward, dtype=np.float32).reshape(self.num_envs, self.reward_dim)
        if "final_obs" in info:
            dense = obs.copy()
            for i in np.flatnonzero(info["_final_obs"]):
                dense[i] = info["final_obs"][i]
            info = dict(info, final_obs=dense)
        return obs, reward, np.asarray(terminated, bool), np.asarray(truncated, bool), info

    def state_dict(self) -> dict[str, Any]:
        """Each env's last reset and its actions since, and the last observations (copies)."""
        if not self.resumable:
            raise ValueError("envs stepped in other processes (async) are not recorded")
        if self._obs is None:
            raise ValueError("the envs have not been reset yet")
        return {
            "resets": [copy.deepcopy(env.point) for env in self.venv.envs],
            "actions": [np.asarray(a, dtype=np.int64) for a in self._actions],
            "obs": self._obs.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Rebuild every env from `state_dict()` output: reset as it was, replay its actions, and
        check that it shows the saved observation bit for bit (ValueError naming the env if not)."""
        if not self.resumable:
            raise ValueError("envs stepped in other processes (async) cannot be rebuilt")
        resets, actions = state["resets"], state["actions"]
        if len(resets) != self.num_envs or len(actions) != self.num_envs:
            raise ValueError(f"the state holds {len(resets)} envs, not {self.num_envs}")
        obs = np.empty_like(np.asarray(state["obs"], dtype=np.float32))
        for i, (env, point, taken) in enumerate(zip(self.venv.envs, resets, actions, strict=True)):
            first, _ = env.reset_from(point)
            last = first
            for action in np.asarray(taken).tolist():
                last, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    raise ValueError(f"env {i} ended its episode while its actions were replayed")
            obs[i] = np.asarray(last, dtype=np.float32)
            self._actions[i] = np.asarray(taken).tolist()
        if not np.array_equal(obs, np.asarray(state["obs"], dtype=np.float32)):
            bad = np.flatnonzero((obs != np.asarray(state["obs"])).any(axis=1)).tolist()
            raise ValueError(
                f"envs {bad} were not rebuilt exactly: their observation differs from the saved one"
            )
        self._obs = obs

    def close(self) -> None:
        self.venv.close()

    def __enter__(self) -> GymVectorEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def squash_returns(returns: np.ndarray) -> np.ndarray:
    """x / (1 + |x|) as float32: a return of any size as an input in (-1, 1) that still tells 0 from
    1 from 2 (0, 0.5, 0.67), as a count of a repeated helper event needs."""
    returns = np.asarray(returns, dtype=np.float64)
    return (returns / (1.0 + np.abs(returns))).astype(np.float32)


def observation_digest(obs: np.ndarray) -> int:
    """A stable 64-bit name of an observation's bytes (the same in every process, unlike `hash`)."""
    digest = hashlib.blake2b(np.ascontiguousarray(obs).tobytes(), digest_size=8).digest()
    return int.from_bytes(digest, "little")


class RepeatObservation:
    """A batched env (`GymVectorEnv`'s interface) whose observations end with one input more: 1.0 when
    the episode was already at this observation (the wrapped env's, byte for byte), 0.0 at its first
    visit. An episode's first observation is 0; SAME_STEP's `info["final_obs"]` is flagged against the
    finished episode. `state_dict` adds the observations each running episode has been at.
    """

    def __init__(self, venv: Any) -> None:
        self.venv = venv
        self.num_envs = venv.num_envs
        self.seen: list[set[int]] = [set() for _ in range(self.num_envs)]
        self.resumable = bool(getattr(venv, "resumable", hasattr(venv, "state_dict")))
        inner = venv.single_observation_space
        self.single_observation_space = gym.spaces.Box(
            np.append(np.broadcast_to(inner.low, inner.shape), 0.0).astype(np.float32),
            np.append(np.broadcast_to(inner.high, inner.shape), 1.0).astype(np.float32),
            dtype=np.float32,
        )
        self.single_action_space = venv.single_action_space

    def _visit(self, i: int, obs: np.ndarray) -> float:
        key = observation_digest(obs)
        repeat = key in self.seen[i]
        self.seen[i].add(key)
        return float(repeat)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.venv.reset(**kwargs)
        obs = np.asarray(obs, dtype=np.float32)
        self.seen = [set() for _ in range(self.num_envs)]
        flags = np.array([self._visit(i, obs[i]) for i in range(self.num_envs)], dtype=np.float32)
        return np.concatenate([obs, flags[:, None]], axis=1), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        obs, reward, terminated, truncated, info = self.venv.step(actions)
        obs = np.asarray(obs, dtype=np.float32)
        done = np.asarray(terminated, bool) | np.asarray(truncated, bool)
        flags = np.zeros(self.num_envs, dtype=np.float32)
        final = None
        if "final_obs" in info:
            final_obs = np.asarray(info["final_obs"], dtype=np.float32)
            final = np.zeros(self.num_envs, dtype=np.float32)
        for i in range(self.num_envs):
            if done[i]:
                if final is not None:
                    final[i] = float(observation_digest(final_obs[i]) in self.seen[i])
                self.seen[i] = set()
            flags[i] = self._visit(i, obs[i])
        if final is not None:
            info = dict(info, final_obs=np.concatenate([final_obs, final[:, None]], axis=1))
        return np.concatenate([obs, flags[:, None]], axis=1), reward, terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        return {"envs": self.venv.state_dict(), "seen": [sorted(s) for s in self.seen]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.venv.load_state_dict(state["envs"])
        self.seen = [set(int(k) for k in keys) for keys in state["seen"]]

    def close(self) -> None:
        self.venv.close()

    def __enter__(self) -> RepeatObservation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class HelperReturnsObservation:
    """A batched env (`GymVectorEnv`'s interface) whose observations end with how much reward of some
    columns (`columns`, the helpers) the episode has collected so far: the sum of each column's
    positive part (its return, for a helper that never costs), squashed (`squash_returns`).

    An observation carries the steps before it: 0 at an episode's first observation, and SAME_STEP's
    `info["final_obs"]` carries the finished episode's whole sum. `state_dict` adds the running sums
    to the wrapped env's state.
    """

    def __init__(self, venv: Any, columns: Sequence[int]) -> None:
        self.venv = venv
        self.columns = [int(c) for c in columns]
        self.num_envs = venv.num_envs
        self.returns = np.zeros((self.num_envs, len(self.columns)))
        self.resumable = bool(getattr(venv, "resumable", hasattr(venv, "state_dict")))
        inner = venv.single_observation_space
        extra = len(self.columns)
        self.single_observation_space = gym.spaces.Box(
            np.concatenate([np.broadcast_to(inner.low, inner.shape), -np.ones(extra)]).astype(np.float32),
            np.concatenate([np.broadcast_to(inner.high, inner.shape), np.ones(extra)]).astype(np.float32),
            dtype=np.float32,
        )
        self.single_action_space = venv.single_action_space

    def _with_returns(self, obs: np.ndarray, returns: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(obs, dtype=np.float32), squash_returns(returns)], axis=1)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.venv.reset(**kwargs)
        self.returns[:] = 0.0
        return self._with_returns(obs, self.returns), info

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        obs, reward, terminated, truncated, info = self.venv.step(actions)
        after = self.returns + np.maximum(np.asarray(reward, dtype=np.float64)[:, self.columns], 0.0)
        if "final_obs" in info:
            info = dict(info, final_obs=self._with_returns(info["final_obs"], after))
        done = np.asarray(terminated, bool) | np.asarray(truncated, bool)
        self.returns = np.where(done[:, None], 0.0, after)
        return self._with_returns(obs, self.returns), reward, terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        return {"envs": self.venv.state_dict(), "helper_returns": self.returns.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.venv.load_state_dict(state["envs"])
        self.returns = np.asarray(state["helper_returns"], dtype=np.float64).copy()

    def close(self) -> None:
        self.venv.close()

    def __enter__(self) -> HelperReturnsObservation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
