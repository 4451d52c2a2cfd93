"""MiniGrid's DoorKey with a vector reward: reached the goal (primary), picked up the key, opened the door.

MiniGrid (the optional `minigrid` extra) is imported when an env is built, not when this module is
imported, so that the package and its Gymnasium ids load without it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: Names of the reward vector's components, in order; the first is the primary objective.
OBJECTIVE_NAMES: tuple[str, ...] = ("goal", "key", "door")
GOAL, KEY, DOOR = 0, 1, 2
NUM_OBJECTIVES = len(OBJECTIVE_NAMES)
#: Name of the optional fourth component (`minigrid_component=True`): MiniGrid's own reward.
MINIGRID_REWARD = "minigrid_reward"
#: MiniGrid's action names behind this env's actions 0..4 (drop and done are left out; see the docstring).
ACTION_NAMES: tuple[str, ...] = ("left", "right", "forward", "pickup", "toggle")
VIEW_SIZE = 7
#: 7x7 cells of (object, colour, state), then the direction one-hot.
OBS_DIM = VIEW_SIZE * VIEW_SIZE * 3 + 4
SIZES = (5, 6, 8, 16)  # MiniGrid's registered DoorKey sizes
#: What the door objective pays for: every opening (the farmable door) or the first of an episode.
DOOR_REWARDS = ("every", "first")


def _require_minigrid() -> Any:
    """The `minigrid` package, or a one-line ImportError that names the extra to install."""
    try:
        import minigrid  # noqa: F401
        from minigrid.envs.doorkey import DoorKeyEnv
    except ImportError as exc:  # pragma: no cover - exercised only where the extra is missing
        raise ImportError(
            "the minigrid-doorkey env needs the minigrid package: pip install 'prefmorl[minigrid]'"
        ) from exc
    return DoorKeyEnv


_VIEW_CLASS: Any = None


def view_doorkey_class() -> type:
    """MiniGrid's `DoorKeyEnv` with the same partial view computed from a cached encoding of the grid.

    MiniGrid builds each observation by slicing the grid into a new one, rotating it cell by cell
    and walking it for occlusion, which is most of a step's cost. Here the whole grid is encoded
    once (again only when it changes: the key picked up or dropped, the door toggled), padded with
    walls, and the view is a NumPy slice and rotation of it, then MiniGrid's occlusion walk on a
    7x7 list of booleans; views are kept per (cell, direction) until the grid changes. The
    observation is MiniGrid's, value for value (tests compare it with `DoorKeyEnv.gen_obs` on
    random episodes).
    """
    global _VIEW_CLASS
    if _VIEW_CLASS is not None:
        return _VIEW_CLASS
    door_key_env = _require_minigrid()
    from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX

    wall = np.array([OBJECT_TO_IDX["wall"], COLOR_TO_IDX["grey"], 0], dtype=np.uint8)
    empty = (OBJECT_TO_IDX["empty"], 0, 0)

    class ViewDoorKeyEnv(door_key_env):
        def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
            self._encoded_for: Any = None  # the grid is new: encode it again
            self._views: dict[tuple[int, int, int], np.ndarray] = {}
            self.door: Any = None
            return super().reset(seed=seed, options=options)

        def gen_obs(self) -> dict[str, Any]:
            if self.see_through_walls or self.agent_view_size != VIEW_SIZE:
                return super().gen_obs()
            return {"image": self.view_image(), "direction": self.agent_dir, "mission": self.mission}

        def _encode_grid(self) -> None:
            if self.door is None:
                self.door = next(obj for obj in self.grid.grid if obj is not None and obj.type == "door")
            state = (self.door.is_open, self.door.is_locked, self.carrying is None)
            if state == self._encoded_for:
                return
            self._views = {}
            pad = VIEW_SIZE - 1
            width, height = self.grid.width, self.grid.height
            encoded = np.empty((width + 2 * pad, height + 2 * pad, 3), dtype=np.uint8)
            encoded[:] = wall
            encoded[pad : pad + width, pad : pad + height] = self.grid.encode()
            see = np.zeros((width + 2 * pad, height + 2 * pad), dtype=bool)
            see_behind = [obj is None or obj.see_behind() for obj in self.grid.grid]
            see[pad : pad + width, pad : pad + height] = np.array(see_behind).reshape(height, width).T
            self._encoded, self._see, self._encoded_for = encoded, see, state

        def view_image(self) -> np.ndarray:
            """The agent's 7x7x3 partial view, as `MiniGridEnv.gen_obs()["image"]` gives it."""
            self._encode_grid()
            # Within one grid state the view depends only on where the agent stands and looks.
            where = (int(self.agent_pos[0]), int(self.agent_pos[1]), int(self.agent_dir))
            image = self._views.get(where)
            if image is None:
                image = self._views[where] = self._compute_view()
            return image.copy()

        def _compute_view(self) -> np.ndarray:
            top_x, top_y, _, _ = self.get_view_exts()
            pad, n = VIEW_SIZE - 1, VIEW_SIZE
            x, y = top_x + pad, top_y + pad
            # MiniGrid turns its slice left (agent_dir + 1) times: the agent ends up looking "up".
            turns = -(self.agent_dir + 1)
            image = np.rot90(self._encoded[x : x + n, y : y + n], turns, axes=(0, 1))
            see = np.rot90(self._see[x : x + n, y : y + n], turns, axes=(0, 1)).tolist()
            mask = [[False] * n for _ in range(n)]
            mask[n // 2][n - 1] = True
            for j in range(n - 1, -1, -1):  # MiniGrid's process_vis, on booleans
                for i in range(n - 1):
                    if mask[i][j] and see[i][j]:
                        mask[i + 1][j] = True
                        if j > 0:
                            mask[i + 1][j - 1] = mask[i][j - 1] = True
                for i in range(n - 1, 0, -1):
                    if mask[i][j] and see[i][j]:
                        mask[i - 1][j] = True
                        if j > 0:
                            mask[i - 1][j - 1] = mask[i][j - 1] = True
            image = image * np.array(mask, dtype=np.uint8)[:, :, None]
            image[n // 2, n - 1] = self.carrying.encode() if self.carrying is not None else empty
            return image

    _VIEW_CLASS = ViewDoorKeyEnv
    return _VIEW_CLASS


class DoorKeyVector(gym.Env):
    """MiniGrid's DoorKey (`MiniGrid-DoorKey-<size>x<size>-v0`) with a vector reward of its three events.

    The agent must pick up the key, unlock the door with it and walk to the goal square in the
    bottom-right corner. MiniGrid rewards only the last step; the two sub-goals it needs on the way
    are exposed here as helper objectives, read from the env's state (`carrying`, the door's
    `is_open`). The world, its layouts and its dynamics are MiniGrid's, unchanged.

    ## Action space
    `Discrete(5)`, a subset of MiniGrid's 7 actions:

    | action | MiniGrid action | effect |
    |--------|-----------------|--------|
    | 0      | 0 left          | turn left |
    | 1      | 1 right         | turn right |
    | 2      | 2 forward       | move one cell forward (walls and closed doors block) |
    | 3      | 3 pickup        | pick up the object in front (the key) |
    | 4      | 5 toggle        | open/close the door in front (unlocks it when carrying the key) |

    MiniGrid's `drop` (4) and `done` (6) are left out: DoorKey never needs them (MiniGrid's own
    docstring marks them unused), `done` is a no-op, and without `drop` the key can be picked up
    at most once per episode, so that only the door is a repeatable event.

    ## Observation space
    `Box(0, 1, (151,), float32)`:

    | index      | value |
    |------------|-------|
    | 0 .. 146   | MiniGrid's 7x7x3 partial view (`image`), flattened in C order, scaled (below) |
    | 147 .. 150 | one-hot of the agent's direction (0 right, 1 down, 2 left, 3 up) |

    Each cell of the view is (object, colour, state), divided by (10, 5, 2), MiniGrid's largest index
    of each; the agent sits at the bottom centre of its view, looking up.

    The mission text is dropped: it is the same in every DoorKey episode.

    ## Rewards
    A vector (`reward_space`, MO-Gymnasium's convention), each component 0 or 1 in a step:

    | index | objective | 1 in the step where |
    |-------|-----------|---------------------|
    | 0     | goal      | the agent steps onto the goal (primary; ends the episode) |
    | 1     | key       | the agent picks up the key, the first time in the episode |
    | 2     | door      | the door goes from closed (or locked) to open: the unlock, and every reopening |
    |       |           | (`door_reward="every"`, the default), or only the first opening of the episode |
    |       |           | (`door_reward="first"`) |

    With `minigrid_component=True` a fourth component is MiniGrid's own reward,
    `1 - 0.9 * step_count / max_steps` in the step that reaches the goal and 0 otherwise (the
    task's "designer's weighting" is this component alone). `info["minigrid_reward"]` always holds it.

    How the events are counted, and why: the key counts once per episode; by default the door counts
    every time it opens. Once unlocked, a door can be closed and opened again without limit, so a fixed
    positive door weight can be farmed (one door reward per two toggles, far more over an episode
    than the one goal reward). That trap is real in this world, and whether a learned weighting
    avoids it while a fixed one falls into it is the question the benchmark asks; counting only the
    first opening would remove the trap and flatter fixed weightings. The key cannot be picked up
    twice (there is no drop action), and counting it once keeps the door the only repeatable event,
    so that a farming policy is visible in one component. `door_reward="first"` is the helper as the
    paper defines one ("r_i = 1 when the agent accomplishes the i-th objective"): the door pays once
    per episode, and there is nothing to farm.

    ## Starting state
    MiniGrid's DoorKey layout, drawn from the env's generator: a vertical wall with a locked
    yellow door splits the grid; the agent (random cell and direction) and the key are on the left,
    the goal in the bottom-right corner.

    ## Episode end
    Terminated when the agent reaches the goal; truncated after `max_steps` steps (MiniGrid's
    default, `10 * size**2`), as in MiniGrid.

    ## Information
    `info` holds `minigrid_reward` (MiniGrid's scalar reward of the step, 0.0 after reset),
    `has_key` and `door_open` (the state after the step) and `door_opens`, the door's openings so far
    in the episode, counted from MiniGrid's state whatever `door_reward` pays.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        size: int = 5,
        max_steps: int | None = None,
        minigrid_component: bool = False,
        render_mode: str | None = None,
        door_reward: str = "every",
    ) -> None:
        if door_reward not in DOOR_REWARDS:
            raise ValueError(f"door_reward must be one of {', '.join(DOOR_REWARDS)}, got {door_reward!r}")
        if isinstance(size, bool) or not isinstance(size, int) or size < 5:
            raise ValueError(f"size must be an integer >= 5 (MiniGrid registers 5, 6, 8, 16), got {size!r}")
        if max_steps is not None and (
            isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1
        ):
            raise ValueError(f"max_steps must be a positive integer or None, got {max_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        door_key_env = view_doorkey_class()
        from minigrid.core.actions import Actions
        from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX, STATE_TO_IDX

        self.minigrid_env = door_key_env(size=size, max_steps=max_steps, render_mode=render_mode)
        self.size = size
        self.max_steps = self.minigrid_env.max_steps
        self.minigrid_component = bool(minigrid_component)
        self.door_reward = door_reward
        self.render_mode = render_mode
        self._actions = tuple(int(getattr(Actions, name)) for name in ACTION_NAMES)
        self._scale = np.array(
            [max(OBJECT_TO_IDX.values()), max(COLOR_TO_IDX.values()), max(STATE_TO_IDX.values())],
            dtype=np.float32,
        )
        self.action_space = spaces.Discrete(len(ACTION_NAMES))
        self.observation_space = spaces.Box(0.0, 1.0, (OBS_DIM,), dtype=np.float32)
        self.reward_dim = NUM_OBJECTIVES + int(self.minigrid_component)
        self.reward_space = spaces.Box(0.0, 1.0, (self.reward_dim,), dtype=np.float32)
        self.objective_names = OBJECTIVE_NAMES + ((MINIGRID_REWARD,) if self.minigrid_component else ())
        self.key_counted = False
        self.door_opens = 0
        self._door: Any = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        raw, _ = self.minigrid_env.reset(seed=seed)
        self._door = self._find_door()
        self.key_counted = False
        self.door_opens = 0
        return self._observation(raw), self._info(0.0)

    def step(self, action: int) -> tuple[np.ndarray, np.ndarray, bool, bool, dict[str, Any]]:
        if self._door is None:
            raise RuntimeError("call reset() before step()")
        action = int(action)
        if not 0 <= action < len(self._actions):
            raise ValueError(f"action must be in 0..{len(self._actions) - 1}, got {action}")
        door_was_open = bool(self._door.is_open)
        raw, minigrid_reward, terminated, truncated, _ = self.minigrid_env.step(self._actions[action])
        reward = np.zeros(self.reward_dim, dtype=np.float32)
        if terminated:  # DoorKey has no lava: the goal is the only way to terminate
            reward[GOAL] = 1.0
        if not self.key_counted and self._has_key():
            self.key_counted = True
            reward[KEY] = 1.0
        if self._door.is_open and not door_was_open:
            self.door_opens += 1
            if self.door_reward == "every" or self.door_opens == 1:
                reward[DOOR] = 1.0
        if self.minigrid_component:
            reward[NUM_OBJECTIVES] = float(minigrid_reward)
        return self._observation(raw), reward, bool(terminated), bool(truncated), self._info(minigrid_reward)

    def render(self) -> np.ndarray | None:
        return self.minigrid_env.render() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self.minigrid_env.close()

    def _find_door(self) -> Any:
        for obj in self.minigrid_env.grid.grid:
            if obj is not None and obj.type == "door":
                return obj
        raise RuntimeError("MiniGrid's DoorKey layout has no door")  # pragma: no cover

    def _has_key(self) -> bool:
        carrying = self.minigrid_env.carrying
        return carrying is not None and carrying.type == "key"

    def _observation(self, raw: dict[str, Any]) -> np.ndarray:
        obs = np.zeros(OBS_DIM, dtype=np.float32)
        obs[: OBS_DIM - 4] = (raw["image"].astype(np.float32) / self._scale).reshape(-1)
        obs[OBS_DIM - 4 + int(raw["direction"])] = 1.0
        return obs

    def _info(self, minigrid_reward: float) -> dict[str, Any]:
        return {
            "minigrid_reward": float(minigrid_reward),
            "has_key": self._has_key(),
            "door_open": bool(self._door.is_open),
            "door_opens": self.door_opens,
        }


class ScalarDoorKey(DoorKeyVector):
    """DoorKey with a scalar reward: MiniGrid's own (`weights=None`) or `weights @ [goal, key, door]`.

    The form single-objective libraries and Gymnasium's `check_env` expect; `info["vector_reward"]`
    keeps the vector. With the default it is MiniGrid's DoorKey reward, under this env's
    observations and actions.
    """

    def __init__(
        self,
        weights: Sequence[float] | None = None,
        size: int = 5,
        max_steps: int | None = None,
        render_mode: str | None = None,
        door_reward: str = "every",
    ) -> None:
        super().__init__(size=size, max_steps=max_steps, render_mode=render_mode, door_reward=door_reward)
        if weights is None:
            self.weights = None
        else:
            self.weights = np.asarray(weights, dtype=np.float64)
            if self.weights.shape != (NUM_OBJECTIVES,) or not np.all(np.isfinite(self.weights)):
                raise ValueError(f"weights must be {NUM_OBJECTIVES} finite numbers (goal, key, door)")

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:  # type: ignore[override]
        obs, reward, terminated, truncated, info = super().step(action)
        info["vector_reward"] = reward
        scalar = info["minigrid_reward"] if self.weights is None else float(self.weights @ reward)
        return obs, scalar, terminated, truncated, info


def doorkey_env_id(size: int, scalar: bool = False) -> str:
    """The Gymnasium id of a size's vector-reward (or scalar) DoorKey, e.g. `prefmorl/DoorKeyVector-5x5-v0`"""
    return f"prefmorl/DoorKey{'Scalar' if scalar else 'Vector'}-{size}x{size}-v0"


def register_doorkey_envs() -> None:
    """Register the DoorKey ids of MiniGrid's sizes with Gymnasium (entry points are strings: no import)."""
    for size in SIZES:
        if doorkey_env_id(size) not in gym.registry:
            # A vector reward makes the passive checker warn on every make; the scalar form is checked.
            gym.register(
                id=doorkey_env_id(size),
                entry_point="prefmorl_cli.envs.minigrid_doorkey:DoorKeyVector",
                kwargs={"size": size},
                disable_env_checker=True,
            )
        if doorkey_env_id(size, scalar=True) not in gym.registry:
            gym.register(
                id=doorkey_env_id(size, scalar=True),
                entry_point="prefmorl_cli.envs.minigrid_doorkey:ScalarDoorKey",
                kwargs={"size": size},
            )


class DoorKeyBatch:
    """`num_envs` DoorKey envs stepped together, with Gymnasium's SAME_STEP autoreset.

    The same steps as Gymnasium's `SyncVectorEnv` over `DoorKeyVector` (and as prefmorl's
    `tasks.vector.GymVectorEnv`): float32 observations (N, 151), float32 rewards (N, k), the step
    that ends an episode returns the next episode's first observation, and `info["final_obs"]` is
    one (N, 151) array holding the last observation of the envs that finished (the current one
    elsewhere). It skips Gymnasium's merging of every env's `info` into arrays, which the learner
    never reads; `info["door_opens"]` is the (N,) door openings of each env's episode so far (of the
    episode that ended, in the step that ends one).
    """

    def __init__(
        self,
        num_envs: int,
        *,
        autoreset_mode: Any = "SameStep",
        size: int = 5,
        max_steps: int | None = None,
        minigrid_component: bool = False,
        door_reward: str = "every",
    ) -> None:
        mode = getattr(autoreset_mode, "value", autoreset_mode)
        if mode != "SameStep":
            raise ValueError(f"DoorKeyBatch steps with SAME_STEP autoreset only, got {autoreset_mode!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.envs = [
            DoorKeyVector(
                size=size, max_steps=max_steps, minigrid_component=minigrid_component, door_reward=door_reward
            )
            for _ in range(num_envs)
        ]
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.reward_dim = self.envs[0].reward_dim

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None or isinstance(seed, int):
            # Gymnasium's vector convention: one int seeds env i with seed + i.
            seeds: list[int | None] = [None if seed is None else seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"need {self.num_envs} seeds, one per env, got {len(seeds)}")
        obs = np.stack([env.reset(seed=s)[0] for env, s in zip(self.envs, seeds, strict=True)])
        return obs, {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions).reshape(self.num_envs).tolist()
        obs = np.empty((self.num_envs, OBS_DIM), dtype=np.float32)
        reward = np.empty((self.num_envs, self.reward_dim), dtype=np.float32)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        door_opens = np.empty(self.num_envs, dtype=np.int64)
        final_obs = None
        for i, (env, action) in enumerate(zip(self.envs, actions, strict=True)):
            obs[i], reward[i], terminated[i], truncated[i], _ = env.step(action)
            door_opens[i] = env.door_opens
            if terminated[i] or truncated[i]:
                if final_obs is None:
                    final_obs = obs.copy()  # rows filled later are overwritten below
                final_obs[i] = obs[i]
                obs[i] = env.reset()[0]
        info: dict[str, Any] = {"door_opens": door_opens}
        if final_obs is not None:
            done = terminated | truncated
            final_obs[~done] = obs[~done]
            info["final_obs"] = final_obs
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        for env in self.envs:
            env.close()
