"""MiniGrid DoorKey as a task: reach the goal (primary), helped by picking up the key and opening the door.

The env is `prefmorl_cli.envs.minigrid_doorkey.DoorKeyVector` with MiniGrid's own reward as a fourth
objective (`minigrid_reward`): the designer's ("expert") weighting of this task is that objective
alone, and it is never one of the learner's default helpers. Env kwargs: `size` (5, 6, 8 or 16;
default 5), `max_steps` (default MiniGrid's `10 * size**2`) and `door_reward` ("every": the door
objective pays every opening, the default and every run stored before the option; "first": only the
episode's first). The score is the success rate: the share of evaluation episodes that reach the
goal. Each evaluation episode also records `door_openings`, counted from MiniGrid's state whatever
the door objective pays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prefmorl_cli.config import domain
from prefmorl_cli.envs.minigrid_doorkey import (
    DOOR,
    GOAL,
    KEY,
    MINIGRID_REWARD,
    NUM_OBJECTIVES,
    OBJECTIVE_NAMES,
    DoorKeyBatch,
    DoorKeyVector,
)
from prefmorl_cli.tasks.base import Task, register_task

NAME = "minigrid-doorkey"
#: Index of MiniGrid's own reward in the task's reward vector.
MINIGRID_INDEX = NUM_OBJECTIVES


#: The sides MiniGrid registers DoorKey at (MiniGrid-DoorKey-5x5-v0 ... -16x16-v0).
SIZES: tuple[int, ...] = (5, 6, 8, 16)


@dataclass(frozen=True)
class DoorKeyKwargs:
    """The env kwargs of `minigrid-doorkey`, with their domains."""

    size: int = field(default=5, metadata=domain(choices=SIZES))
    """Side of the grid, walls included: one of MiniGrid's DoorKey sizes."""
    max_steps: int | None = field(default=None, metadata=domain(ge=1, le=1_000_000))
    """Steps after which an episode is truncated; none: MiniGrid's 10 * size**2."""
    door_reward: str = field(default="every", metadata=domain(choices=("every", "first")))
    """every: the door objective pays every opening (every run stored before the option); first: only
    the episode's first."""


def episode_limit(size: int = 5, max_steps: int | None = None, door_reward: str = "every") -> int:
    """The most steps a DoorKey episode lasts: `max_steps`, by default MiniGrid's 10 * size**2."""
    return 10 * size**2 if max_steps is None else max_steps


def make_env(size: int = 5, max_steps: int | None = None, door_reward: str = "every") -> DoorKeyVector:
    """One DoorKey of the given size, with MiniGrid's reward as the fourth objective."""
    return DoorKeyVector(size=size, max_steps=max_steps, minigrid_component=True, door_reward=door_reward)


def make_vector_env(
    num_envs: int,
    *,
    autoreset_mode: Any = "SameStep",
    size: int = 5,
    max_steps: int | None = None,
    door_reward: str = "every",
) -> DoorKeyBatch:
    """`num_envs` of `make_env`'s envs stepped together (the steps of Gymnasium's SyncVectorEnv)."""
    return DoorKeyBatch(
        num_envs,
        autoreset_mode=autoreset_mode,
        size=size,
        max_steps=max_steps,
        minigrid_component=True,
        door_reward=door_reward,
    )


def succeeded(returns: np.ndarray, terminated: bool) -> bool:
    """An episode succeeds when it reaches the goal (the only way a DoorKey episode terminates)."""
    return bool(returns[GOAL] > 0)


TASK = register_task(
    Task(
        name=NAME,
        make_env=make_env,
        make_vector_env=make_vector_env,
        kwargs=DoorKeyKwargs,
        episode_limit=episode_limit,
        objective_names=(*OBJECTIVE_NAMES, MINIGRID_REWARD),
        primary=GOAL,
        helpers=(KEY, DOOR),
        score="success_rate",
        score_label="success rate",
        success=succeeded,
        episode_counts={"door_openings": "door_opens"},
        expert_helpers=(MINIGRID_INDEX,),
        expert_weights=(0.0, 1.0),
        expert_label="MiniGrid's reward",
        packages=("minigrid",),
        extra="minigrid",
        description="MiniGrid DoorKey: reach the goal; helpers: pick up the key, open the door",
    )
)
