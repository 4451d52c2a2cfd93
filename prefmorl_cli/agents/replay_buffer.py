"""Experience replay for the Q-learner: uniform, or prioritised by TD error (opt-in).

Transitions are stored with the raw objective vector, not a scalar reward: the reward a
gradient step trains on is computed from the sampled objectives at sampling time, so it
follows the weight network W(s, a) as that network learns. `terminated` and `truncated`
are kept apart so that the learner decides which of them ends the bootstrap.

Prioritised replay is the proportional variant of Schaul et al. (2016): slot i is drawn with
probability p_i^alpha / sum_j p_j^alpha, p_i = |TD error| + eps from the last time it was trained
on, and the bias of that skew is undone by importance weights (N P(i))^-beta.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

#: The stored arrays, named as the fields of `ReplayBatch`.
BATCH_FIELDS: tuple[str, ...] = ("obs", "actions", "objectives", "next_obs", "terminated", "truncated")
#: Added to every |TD error| so that a transition learned perfectly can still be drawn again.
PRIORITY_EPS = 1e-6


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
    """A preallocated ring buffer that keeps the newest `capacity` transitions.

    With `prioritized`, every slot also holds a priority for `sample_prioritized`; `sample` and
    `sample_n_step` stay uniform either way.
    """

    def __init__(self, capacity: int, obs_dim: int, n_objectives: int, prioritized: bool = False) -> None:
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
        self.prioritized = prioritized
        # float64: the cumulative sum over up to `capacity` priorities is searched with draws of
        # 53 bits, and in float32 the tail slots of a large buffer would lose their share.
        self.priorities: np.ndarray | None = np.zeros(capacity) if prioritized else None
        self._max_priority = 1.0  # what a new transition gets: it is drawn at least once soon
        # priorities ** alpha for the alpha of the last prioritised sample, kept up to date slot by
        # slot: raising every priority on each sample would cost most of the sample. Saved with
        # the priorities: a SIMD power may round a lane differently from a scalar one, so a cache
        # rebuilt whole after a load could differ in the last bit from one built slot by slot.
        self._scaled: np.ndarray | None = np.zeros(capacity) if prioritized else None
        self._scaled_alpha: float | None = None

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
        *,
        obs: np.ndarray,
        actions: np.ndarray,
        objectives: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> None:
        """Store N transitions given as arrays with leading dimension N (by name: six arrays of
        similar shapes given in the wrong order would otherwise store silently)."""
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
        if self.prioritized:
            self._set_priorities((self._pos + np.arange(n)) % self.capacity, np.full(n, self._max_priority))
        self._pos = (self._pos + n) % self.capacity
        self._size = min(self._size + n, self.capacity)

    def _gather(self, idx: np.ndarray, out: ReplayBatch | None) -> ReplayBatch:
        if out is None:
            return ReplayBatch(**{name: getattr(self, name)[idx] for name in BATCH_FIELDS})
        # Into the caller's arrays: a trainer of several members gathers straight into its stacked
        # (K, B, ...) batch instead of stacking K fresh batches afterwards.
        for name in BATCH_FIELDS:
            getattr(self, name).take(idx, axis=0, out=getattr(out, name))
        return out

    def sample(
        self, batch_size: int, rng: np.random.Generator, out: ReplayBatch | None = None
    ) -> ReplayBatch:
        """Draw `batch_size` stored transitions uniformly with replacement; into `out` if given
        (`batch_size` rows of each stored array's row shape and dtype)."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self._size, size=batch_size)
        return self._gather(idx, out)

    def sample_prioritized(
        self,
        batch_size: int,
        rng: np.random.Generator,
        alpha: float,
        beta: float,
        out: ReplayBatch | None = None,
    ) -> tuple[ReplayBatch, np.ndarray, np.ndarray]:
        """Draw `batch_size` transitions with replacement, slot i with probability p_i^alpha / sum p^alpha.

        Returns the batch (in `out` if given, as for `sample`), its slot indices (for
        `update_priorities`) and float32 importance weights
        w_i = (N P(i))^-beta / max_j w_j, the max over the batch, so that no weight scales a gradient
        up. One `rng.random(batch_size)` draw: the sampling stream does not depend on the priorities.
        """
        if self.priorities is None or self._scaled is None:
            raise ValueError("sample_prioritized needs a buffer built with prioritized=True")
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if self._scaled_alpha != alpha:
            np.power(self.priorities, alpha, out=self._scaled)
            self._scaled_alpha = alpha
        scaled = self._scaled[: self._size]
        cumulative = np.cumsum(scaled)
        total = cumulative[-1]
        # side="right": a draw on a boundary belongs to the next slot, so that [c_{i-1}, c_i) is slot i.
        idx = np.searchsorted(cumulative, rng.random(batch_size) * total, side="right")
        # A draw that rounded up to total would index past the filled slots (stale or zero rows).
        np.minimum(idx, self._size - 1, out=idx)
        weights = (self._size * (scaled[idx] / total)) ** -beta
        weights /= weights.max()
        return self._gather(idx, out), idx, weights.astype(np.float32)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set the priorities of slots `indices` to |td_errors| + 1e-6 (a repeated slot keeps one of them)."""
        if self.priorities is None:
            raise ValueError("update_priorities needs a buffer built with prioritized=True")
        priorities = np.abs(np.asarray(td_errors, dtype=np.float64)) + PRIORITY_EPS
        if priorities.shape != np.shape(indices):
            raise ValueError(f"td_errors: expected shape {np.shape(indices)}, got {priorities.shape}")
        self._set_priorities(np.asarray(indices), priorities)
        if priorities.size:
            self._max_priority = max(self._max_priority, float(priorities.max()))

    def _set_priorities(self, slots: np.ndarray, priorities: np.ndarray) -> None:
        assert self.priorities is not None and self._scaled is not None
        self.priorities[slots] = priorities
        if self._scaled_alpha is not None:
            # The same index array in the same order: a repeated slot keeps the same one of its values.
            self._scaled[slots] = np.power(priorities, self._scaled_alpha)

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
        is saved. The priorities are saved only by a prioritised buffer, so that a uniform buffer's
        state is what it was before priorities existed.
        """
        state: dict[str, Any] = {
            "capacity": self.capacity,
            "obs_dim": self.obs_dim,
            "n_objectives": self.n_objectives,
            "pos": self._pos,
            "size": self._size,
        }
        for name in BATCH_FIELDS:
            state[name] = torch.from_numpy(getattr(self, name)[: self._size].copy())
        if self.priorities is not None:
            state["priorities"] = torch.from_numpy(self.priorities[: self._size].copy())
            state["max_priority"] = self._max_priority
            if self._scaled is not None and self._scaled_alpha is not None:
                state["scaled"] = torch.from_numpy(self._scaled[: self._size].copy())
                state["scaled_alpha"] = self._scaled_alpha
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict()` output (tensors or numpy arrays); the shapes must match.

        A state must have priorities exactly when this buffer is prioritised: filling in made-up
        priorities would silently give a resumed run other draws than the run it continues.
        """
        for key in ("capacity", "obs_dim", "n_objectives"):
            if int(state[key]) != getattr(self, key):
                raise ValueError(f"{key}: buffer has {getattr(self, key)}, state has {state[key]}")
        if ("priorities" in state) != self.prioritized:
            has = "has" if "priorities" in state else "has no"
            kind = "prioritised" if self.prioritized else "uniform"
            raise ValueError(f"priorities: the state {has} priorities, the buffer is {kind}")
        size = int(state["size"])
        priorities = None
        if self.prioritized:
            value = state["priorities"]
            priorities = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
            if priorities.shape != (size,):
                raise ValueError(f"priorities: expected shape {(size,)}, got {priorities.shape}")
        for name in BATCH_FIELDS:
            value = state[name]
            array = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
            expected = self._shapes(size)[name]
            if array.shape != expected:
                raise ValueError(f"{name}: expected shape {expected}, got {array.shape}")
            getattr(self, name)[:size] = array
        if self.priorities is not None and priorities is not None:
            self.priorities[:size] = priorities
            self.priorities[size:] = 0.0
            self._max_priority = float(state["max_priority"])
            self._scaled_alpha = None  # rebuilt from the loaded priorities by the next sample ...
            if "scaled" in state and self._scaled is not None:  # ... unless the state has it
                value = state["scaled"]
                scaled = value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
                if scaled.shape != (size,):
                    raise ValueError(f"scaled: expected shape {(size,)}, got {scaled.shape}")
                self._scaled[:size] = scaled
                self._scaled[size:] = 0.0
                self._scaled_alpha = float(state["scaled_alpha"])
        self._pos = int(state["pos"])
        self._size = size
