"""The trajectory buffer that supplies the TPD pairs the weight network is fitted on.

Each finished episode is stored compactly: its per-objective undiscounted return, plus the
observations, actions, objective vectors and step numbers of only the steps where some objective
fired, since the preference loss sums weighted rewards and a step with a zero reward vector
contributes nothing.
The buffer keeps at most `capacity` trajectories; the `top_k` best by `tpd.rank` are never evicted,
and the remaining slots are first in, first out.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from prefmorl_cli.preference import tpd

Retention = Literal["topk", "fifo"]
RETENTIONS: tuple[str, ...] = ("topk", "fifo")


# eq=False: a generated __eq__ would compare arrays element-wise and raise; identity is what's needed.
@dataclass(frozen=True, eq=False)
class Trajectory:
    """One finished episode, reduced to its return and its event steps (k of them, n objectives)."""

    evaluation: np.ndarray
    """(n,) float64 undiscounted return of each objective over the whole episode."""
    obs: np.ndarray
    """(k, obs_dim) float32 observations of the event steps."""
    actions: np.ndarray
    """(k,) int64 actions taken at the event steps."""
    objectives: np.ndarray
    """(k, n) float32 objective vectors of the event steps."""
    times: np.ndarray | None = None
    """(k,) int64 step of each event step in its episode (0 = the first step), or None when unknown
    (trajectories of checkpoints written before it was kept); only window pairs need it."""

    def __post_init__(self) -> None:
        # Private read-only copies: the buffer ranks by `evaluation`, so nobody may change it later.
        for name, dtype in (
            ("evaluation", np.float64),
            ("obs", np.float32),
            ("actions", np.int64),
            ("objectives", np.float32),
        ):
            array = np.array(getattr(self, name), dtype=dtype)
            array.flags.writeable = False
            object.__setattr__(self, name, array)
        if self.evaluation.ndim != 1:
            raise ValueError(f"evaluation must be 1-D, got shape {self.evaluation.shape}")
        events = self.actions.shape[0] if self.actions.ndim == 1 else -1
        if self.actions.ndim != 1 or self.obs.ndim < 2 or self.obs.shape[0] != events:
            raise ValueError(
                f"expected obs (k, obs_dim) and actions (k,), got {self.obs.shape} and {self.actions.shape}"
            )
        if self.objectives.shape != (events, self.evaluation.shape[0]):
            raise ValueError(
                f"expected objectives of shape {(events, self.evaluation.shape[0])}, "
                f"got {self.objectives.shape}"
            )
        if self.times is not None:
            times = np.array(self.times, dtype=np.int64)
            times.flags.writeable = False
            object.__setattr__(self, "times", times)
            if times.shape != (events,):
                raise ValueError(f"expected times of shape {(events,)}, got {times.shape}")

    @classmethod
    def from_episode(cls, obs: np.ndarray, actions: np.ndarray, objectives: np.ndarray) -> Trajectory:
        """Build from a full episode: obs (T, obs_dim), actions (T,), objectives (T, n)."""
        obs = np.asarray(obs)
        actions = np.asarray(actions)
        objectives = np.asarray(objectives)
        if objectives.ndim != 2 or not obs.shape[:1] == objectives.shape[:1] == actions.shape:
            raise ValueError(
                f"expected obs (T, obs_dim), actions (T,) and objectives (T, n), got "
                f"{obs.shape}, {actions.shape} and {objectives.shape}"
            )
        # Summed in float64 over every step, before any float32 rounding of the stored events.
        evaluation = objectives.astype(np.float64).sum(axis=0)
        events = np.any(objectives != 0, axis=1)
        return cls(
            evaluation=evaluation,
            obs=obs[events],
            actions=actions[events],
            objectives=objectives[events],
            times=np.flatnonzero(events),
        )

    @property
    def num_events(self) -> int:
        """Number of stored steps (those where some objective was nonzero)."""
        return int(self.actions.shape[0])

    @property
    def num_objectives(self) -> int:
        return int(self.evaluation.shape[0])


def event_times(trajectories: Sequence[Trajectory]) -> np.ndarray | None:
    """The event times of `trajectories` concatenated in order, or None unless every one knows them."""
    if not all(t.times is not None for t in trajectories):
        return None
    return np.concatenate([np.zeros(0, np.int64), *(t.times for t in trajectories)])  # type: ignore[misc]


class TrajectoryBuffer:
    """At most `capacity` trajectories; the `top_k` best by TPD rank are protected from eviction.

    When an addition overflows the buffer, the oldest trajectory that is not among the `top_k` best
    (ranked including the newcomer) is dropped. `retention="fifo"` drops the oldest one regardless.
    """

    def __init__(
        self, capacity: int = 300, top_k: int = 100, primary: int = 0, retention: Retention = "topk"
    ) -> None:
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        if not 0 <= top_k <= capacity:
            raise ValueError(f"top_k must be in [0, capacity={capacity}], got {top_k}")
        if retention not in RETENTIONS:
            raise ValueError(f"retention must be one of {', '.join(RETENTIONS)}, got {retention!r}")
        if primary < 0:
            raise ValueError(f"primary must be a non-negative objective index, got {primary}")
        self.capacity = capacity
        self.top_k = top_k
        self.primary = primary
        self.retention: Retention = retention
        # Kept in insertion order, so ages increase along the lists.
        self._trajectories: list[Trajectory] = []
        self._ages: list[int] = []
        self._counter = 0
        # The stacked returns of `_trajectories`, kept in step with it: an eviction ranks them all,
        # and stacking 300 return vectors anew took a quarter of that.
        self._evaluations: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self._trajectories)

    @property
    def trajectories(self) -> list[Trajectory]:
        """The stored trajectories, oldest first; `sample_pairs` indices refer to this order."""
        return list(self._trajectories)

    @property
    def num_added(self) -> int:
        """Trajectories added since the buffer was created (the next insertion age)."""
        return self._counter

    def ages(self) -> np.ndarray:
        """(len,) int64 insertion counter of each stored trajectory; larger is newer."""
        return np.asarray(self._ages, dtype=np.int64)

    def evaluations(self) -> np.ndarray:
        """(len, n) float64 returns of the stored trajectories, in `trajectories` order."""
        if not self._trajectories:
            return np.zeros((0, 0), dtype=np.float64)
        return self._stacked_evaluations().copy()

    def _stacked_evaluations(self) -> np.ndarray:
        if self._evaluations is None:
            self._evaluations = np.stack([t.evaluation for t in self._trajectories])
        return self._evaluations

    def ranking(self) -> np.ndarray:
        """Indices into `trajectories`, best first by `tpd.rank`."""
        return tpd.rank(self.evaluations(), self.ages(), self.primary)

    def top(self, k: int) -> list[Trajectory]:
        """The best `k` stored trajectories, best first (all of them when fewer are stored)."""
        return [self._trajectories[i] for i in self.ranking()[:k]]

    def add(self, trajectory: Trajectory) -> None:
        """Store `trajectory`, evicting one other (or itself) when the buffer overflows."""
        self._check_compatible(trajectory)
        if self._evaluations is not None:
            self._evaluations = np.concatenate([self._evaluations, trajectory.evaluation[None]])
        self._trajectories.append(trajectory)
        self._ages.append(self._counter)
        self._counter += 1
        if len(self._trajectories) > self.capacity:
            victim = self._victim()
            del self._trajectories[victim]
            del self._ages[victim]
            if self._evaluations is not None:
                self._evaluations = np.delete(self._evaluations, victim, axis=0)

    def extend(self, trajectories: Iterable[Trajectory]) -> None:
        """Add trajectories one at a time, in order."""
        for trajectory in trajectories:
            self.add(trajectory)

    def sample_pairs(self, num_pairs: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Index arrays (i, j), each (num_pairs,), uniform over ordered pairs with i != j."""
        count = len(self._trajectories)
        if count < 2:
            raise ValueError(f"need at least two trajectories to sample pairs, have {count}")
        first = rng.integers(0, count, size=num_pairs)
        # Drawing from count - 1 values and skipping over `first` keeps every j != i equally likely.
        second = rng.integers(0, count - 1, size=num_pairs)
        second += second >= first
        return first.astype(np.int64), second.astype(np.int64)

    def state_dict(self) -> dict[str, Any]:
        """Settings, counter and contents as ints, a string and CPU tensors.

        Tensors rather than numpy arrays because `torch.load(weights_only=True)` refuses numpy
        arrays unless their reconstruction globals are allow-listed. Event arrays of all
        trajectories are concatenated; `offsets[i]:offsets[i + 1]` are trajectory i's rows. "times"
        is there when every trajectory knows its event times (states from before them lack it).
        """
        items = self._trajectories
        lengths = [t.num_events for t in items]
        offsets = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]).astype(np.int64)
        if items:
            evaluations = self.evaluations()
            obs = np.concatenate([t.obs for t in items])
            actions = np.concatenate([t.actions for t in items])
            objectives = np.concatenate([t.objectives for t in items])
            times = event_times(items)
        else:
            evaluations = np.zeros((0, 0), dtype=np.float64)
            obs = np.zeros((0, 0), dtype=np.float32)
            actions = np.zeros(0, dtype=np.int64)
            objectives = np.zeros((0, 0), dtype=np.float32)
            times = np.zeros(0, dtype=np.int64)
        state = {
            "capacity": self.capacity,
            "top_k": self.top_k,
            "primary": self.primary,
            "retention": self.retention,
            "counter": self._counter,
            "ages": torch.from_numpy(self.ages()),
            "evaluations": torch.from_numpy(evaluations),
            "offsets": torch.from_numpy(offsets),
            "obs": torch.from_numpy(obs),
            "actions": torch.from_numpy(actions),
            "objectives": torch.from_numpy(objectives),
        }
        if times is not None:
            state["times"] = torch.from_numpy(times)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Replace the contents with those of `state` (tensors or numpy arrays).

        The settings must match this buffer's: a checkpoint from another configuration is an error.
        """
        settings = {
            "capacity": self.capacity,
            "top_k": self.top_k,
            "primary": self.primary,
            "retention": self.retention,
        }
        mismatched = [
            f"{key}={state.get(key)!r} (expected {value!r})"
            for key, value in settings.items()
            if state.get(key) != value
        ]
        if mismatched:
            raise ValueError(f"trajectory buffer state does not match its settings: {', '.join(mismatched)}")
        ages = _numpy(state["ages"]).astype(np.int64)
        evaluations = _numpy(state["evaluations"])
        offsets = _numpy(state["offsets"]).astype(np.int64)
        obs, actions, objectives = (_numpy(state[key]) for key in ("obs", "actions", "objectives"))
        times = _numpy(state["times"]).astype(np.int64) if "times" in state else None
        count = ages.shape[0]
        if evaluations.shape[0] != count or offsets.shape != (count + 1,) or count > self.capacity:
            raise ValueError("trajectory buffer state is inconsistent: ages, evaluations, offsets disagree")
        if count and int(state["counter"]) <= int(ages.max()):
            raise ValueError("trajectory buffer state is inconsistent: counter is not past the newest age")
        trajectories = [
            Trajectory(
                evaluation=evaluations[i],
                obs=obs[start:stop],
                actions=actions[start:stop],
                objectives=objectives[start:stop],
                times=None if times is None else times[start:stop],
            )
            for i, (start, stop) in enumerate(zip(offsets[:-1], offsets[1:], strict=True))
        ]
        order = np.argsort(ages, kind="stable")
        self._trajectories = [trajectories[i] for i in order]
        self._evaluations = None
        self._ages = [int(age) for age in ages[order]]
        self._counter = int(state["counter"])
        if self._trajectories:
            self._check_compatible(self._trajectories[0])

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> TrajectoryBuffer:
        """A buffer with the settings and contents of `state`."""
        buffer = cls(
            capacity=int(state["capacity"]),
            top_k=int(state["top_k"]),
            primary=int(state["primary"]),
            retention=state["retention"],
        )
        buffer.load_state_dict(state)
        return buffer

    def _victim(self) -> int:
        """Index of the trajectory to evict from an overflowing buffer."""
        if self.retention == "fifo":
            return 0
        protected = tpd.best(self._stacked_evaluations(), self.top_k, self.ages(), self.primary)
        # The lists are in insertion order, so the first unprotected entry is the oldest one.
        return int(np.flatnonzero(~protected)[0])

    def _check_compatible(self, trajectory: Trajectory) -> None:
        if self.primary >= trajectory.num_objectives:
            raise ValueError(
                f"primary objective {self.primary} out of range for a trajectory with "
                f"{trajectory.num_objectives} objectives"
            )
        if self._trajectories:
            reference = self._trajectories[0]
            if trajectory.num_objectives != reference.num_objectives:
                raise ValueError(
                    f"trajectory has {trajectory.num_objectives} objectives, the buffer holds "
                    f"{reference.num_objectives}"
                )
            if trajectory.obs.shape[1:] != reference.obs.shape[1:]:
                raise ValueError(
                    f"trajectory observations have shape {trajectory.obs.shape[1:]}, the buffer "
                    f"holds {reference.obs.shape[1:]}"
                )


def _numpy(value: Any) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    return np.asarray(value)
