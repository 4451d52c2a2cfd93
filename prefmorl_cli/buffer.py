"""Uniform experience replay for the Q-learner.

Transitions are stored with the raw objective vector, not a scalar reward: the reward a
gradient step trains on is computed from the sampled objectives at sampling time, so it
follows the weight network W(s, a) as that network learns. `terminated` and `truncated`
are kept apart so that the learner decides which of them ends the bootstrap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

_ARRAY_FIELDS: tuple[str, ...] = ("obs", "actions", "objectives", "next_obs", "terminated", "truncated")


@dataclass(frozen=True)
class ReplayBatch:
    """A sampled batch of B transitions."""

    obs: np.ndarray
    """(B, obs_dim) float32."""
    actions: np.ndarray
    """(B,) int64."""
    objectives: np.ndarray
    """(B, n_objectives) float32, the raw reward vector."""
    next_obs: np.ndarray
    """(B, obs_dim) float32."""
    terminated: np.ndarray
    """(B,) bool: the MDP reached a terminal state."""
    truncated: np.ndarray
    """(B,) bool: the episode was cut by the time limit."""

    def __len__(self) -> int:
        return len(self.actions)


@dataclass(frozen=True)
class NStepBatch:
    """B sampled transitions, each with the steps that followed it in the same env (n in all).

    `batch` holds the sampled transitions' obs and actions, and the `next_obs`, `terminated` and
    `truncated` of the last step of each window: what an n-step target bootstraps from.
    """

    batch: ReplayBatch
    obs: np.ndarray
    """(B, n, obs_dim) float32: the window's observations; rows past `valid` are filler."""
    actions: np.ndarray
    """(B, n) int64."""
    objectives: np.ndarray
    """(B, n, n_objectives) float32."""
    valid: np.ndarray
    """(B, n) bool: the step was taken, in the same episode, after the sampled one."""

    @property
    def steps(self) -> np.ndarray:
        """(B,) int64: the number of transitions in each window, at least 1."""
        return self.valid.sum(axis=1)


class ReplayBuffer:
    """A preallocated ring buffer that keeps the newest `capacity` transitions."""

    def __init__(self, capacity: int, obs_dim: int, n_objectives: int) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.n_objectives = n_objectives
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.objectives = np.zeros((capacity, n_objectives), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=bool)
        self.truncated = np.zeros(capacity, dtype=bool)
        self._pos = 0  # slot the next transition is written to
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def _shapes(self, n: int) -> dict[str, tuple[int, ...]]:
        return {
            "obs": (n, self.obs_dim),
            "actions": (n,),
            "objectives": (n, self.n_objectives),
            "next_obs": (n, self.obs_dim),
            "terminated": (n,),
            "truncated": (n,),
        }

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        objectives: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> None:
        """Store N transitions given as arrays with leading dimension N."""
        values = {
            "obs": np.asarray(obs),
            "actions": np.asarray(actions),
            "objectives": np.asarray(objectives),
            "next_obs": np.asarray(next_obs),
            "terminated": np.asarray(terminated),
            "truncated": np.asarray(truncated),
        }
        n = len(values["actions"])
        # Assignment would broadcast e.g. an (N, 1) objective array over every objective;
        # an exact shape check turns that silent corruption into an error.
        for name, shape in self._shapes(n).items():
            got = values[name].shape
            if got != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {got}")
        if n > self.capacity:
            # Only the newest `capacity` transitions would survive anyway.
            values = {name: v[n - self.capacity :] for name, v in values.items()}
            self._pos = (self._pos + n - self.capacity) % self.capacity
            self._size = min(self._size + n - self.capacity, self.capacity)
            n = self.capacity
        first = min(n, self.capacity - self._pos)
        for name, value in values.items():
            store: np.ndarray = getattr(self, name)
            store[self._pos : self._pos + first] = value[:first]
            store[: n - first] = value[first:]
        self._pos = (self._pos + n) % self.capacity
        self._size = min(self._size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplayBatch:
        """Draw `batch_size` stored transitions uniformly with replacement."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self._size, size=batch_size)
        return ReplayBatch(**{name: getattr(self, name)[idx] for name in _ARRAY_FIELDS})

    def sample_n_step(self, batch_size: int, rng: np.random.Generator, n: int, stride: int) -> NStepBatch:
        """Draw `batch_size` transitions as `sample` does (the same draws) with their next n - 1 steps.

        `stride` is the number of transitions every `add` stores (one per env), so an env's next
        transition is `stride` rows on. A window stops at its episode's end (terminated or truncated)
        and at the newest stored transition, so a window near either is shorter than n.
        """
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self._size, size=batch_size)
        offsets = stride * np.arange(n)
        # Rows written after each sampled one: only those can hold its successors.
        newer = (self._pos - 1 - idx) % self.capacity if self._size == self.capacity else self._size - 1 - idx
        rows = (idx[:, None] + offsets) % self.capacity
        ended = self.terminated[rows] | self.truncated[rows]
        ended_before = np.cumsum(ended, axis=1) - ended
        valid = (offsets <= newer[:, None]) & (ended_before == 0)
        last = rows[np.arange(batch_size), valid.sum(axis=1) - 1]
        batch = ReplayBatch(
            obs=self.obs[idx],
            actions=self.actions[idx],
            objectives=self.objectives[idx],
            next_obs=self.next_obs[last],
            terminated=self.terminated[last],
            truncated=self.truncated[last],
        )
        return NStepBatch(batch, self.obs[rows], self.actions[rows], self.objectives[rows], valid)

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions as CPU tensors plus ints.

        Tensors rather than numpy arrays because `torch.load(weights_only=True)` refuses
        numpy arrays unless their reconstructors are allow-listed. The arrays are copied so
        that the snapshot does not change as the buffer keeps filling; only the filled part
        is saved.
        """
        state: dict[str, Any] = {
            "capacity": self.capacity,
            "obs_dim": self.obs_dim,
            "n_objectives": self.n_objectives,
            "pos": self._pos,
            "size": self._size,
        }
        for name in _ARRAY_FIELDS:
            state[name] = torch.from_numpy(getattr(self, name)[: self._size].copy())
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict()` output (tensors or numpy arrays); the shapes must match."""
        for key in ("capacity", "obs_dim", "n_objectives"):
            if int(state[key]) != getattr(self, key):
                raise ValueError(f"{key}: buffer has {getattr(self, key)}, state has {state[key]}")
        size = int(state["size"])
        for name in _ARRAY_FIELDS:
            value = state[name]
            array = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
            expected = self._shapes(size)[name]
            if array.shape != expected:
                raise ValueError(f"{name}: expected shape {expected}, got {array.shape}")
            getattr(self, name)[:size] = array
        self._pos = int(state["pos"])
        self._size = size
