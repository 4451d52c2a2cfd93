"""Efficient Delivery: a UAV delivers packages on a grid, recharging at a station, boosted by accelerators.

The rules are those of the project's benchmark card (`efficient-delivery.md`); every constant is a
constructor argument whose default is the benchmark. `EfficientDelivery` is the single Gymnasium env,
`DeliveryVectorEnv` steps many of them at once with NumPy and is step for step identical to them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from prefmorl_cli.config import Rule, domain

#: (row, col) displacement of actions 0 up, 1 right, 2 down, 3 left.
MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int64)
OBS_DIM = 10
#: The action count (the four moves).
N_ACTIONS = len(MOVES)
NUM_OBJECTIVES = 3
DELIVERY, CHARGING, ACCELERATION = 0, 1, 2
#: The objectives of the reward vector, in order.
OBJECTIVE_NAMES: tuple[str, ...] = ("delivery", "charging", "acceleration")


@dataclass(frozen=True)
class EnvConfig:
    """The Efficient Delivery world; the defaults are the benchmark."""

    size: int = field(default=10, metadata=domain(ge=3, le=1000))
    """Side of the square grid."""
    station: tuple[int, int] = field(default=(0, 0), metadata=domain(ge=0))
    """(row, col) of the charging station."""
    episode_length: int = field(default=100, metadata=domain(ge=1, le=1_000_000))
    """Steps after which an episode is truncated."""
    battery_capacity: int = field(default=30, metadata=domain(ge=1, le=1_000_000))
    """Battery units when full; every step costs one."""
    boost_steps: int = field(default=8, metadata=domain(ge=0, le=1_000_000))
    """Boosted steps granted by an accelerator pickup."""
    boost_speed: int = field(default=2, metadata=domain(ge=1))
    """Cells moved per boosted step."""

    RULES: ClassVar[tuple[Rule, ...]] = (
        Rule(("station", "size"), lambda station, size: max(station) < size,
             "must be a cell of the grid: row and col below {n1} ({v1}), got {v0}"),
        Rule(("boost_speed", "size"), lambda speed, size: speed <= size, "must be <= {n1} ({v1}), got {v0}"),
    )  # fmt: skip


#: Uniforms drawn from an env's generator at once, at each reset and whenever they run out: two per
#: spawn. Drawing in blocks lets the batched env spawn for many envs in one NumPy call.
SPAWN_BLOCK = 32
#: The state row (cell, target, accel, battery, boost_left, t) that each observation feature reads.
_OBS_ROWS = np.array([0, 0, 1, 1, 2, 2, 2, 3, 4, 5])
_SCALAR_SPAWNS = 3  # up to this many envs at once, spawn one by one


def neighbour_cells(size: int) -> np.ndarray:
    """(size * size, 4) flat cell entered by each action from each cell; -1 where the border blocks it."""
    cells = size * size
    rows, cols = np.divmod(np.arange(cells), size)
    table = np.empty((cells, 4), dtype=np.int64)
    for action, (d_row, d_col) in enumerate(MOVES):
        r, c = rows + d_row, cols + d_col
        inside = (r >= 0) & (r < size) & (c >= 0) & (c < size)
        table[:, action] = np.where(inside, r * size + c, -1)
    return table


def draw_spawn(u_target: float, u_accel: float, size: int, station: int, uav: int) -> tuple[int, int]:
    """Flat cells of a new delivery location and accelerator from two uniforms in [0, 1).

    The delivery location is uniform over the cells that are neither the station nor the UAV's;
    the accelerator over those that are also not the delivery location.
    """
    banned = [station] if station == uav else sorted((station, uav))
    target = _kth_free_cell(int(u_target * (size * size - len(banned))), banned)
    banned = sorted((*banned, target))
    accel = _kth_free_cell(int(u_accel * (size * size - len(banned))), banned)
    return target, accel


def _kth_free_cell(k: int, banned: list[int]) -> int:
    """The k-th cell (from 0) that is not in `banned` (sorted, distinct)."""
    for cell in banned:
        if k >= cell:
            k += 1
    return k


class EfficientDelivery(gym.Env):
    """A UAV on a grid delivers packages; it must recharge at the station and may pick up accelerators.

    Only deliveries matter in the end, but a UAV that never recharges crashes after one battery
    cycle, so the helper objectives (charging, acceleration) serve the primary one only in some states.

    ## Action space
    `Discrete(4)`:

    | action | move  |
    |--------|-------|
    | 0      | up    |
    | 1      | right |
    | 2      | down  |
    | 3      | left  |

    ## Observation space
    `Box(0, 1, (10,), float32)`, coordinates divided by `size - 1`:

    | index | value |
    |-------|-------|
    | 0, 1  | UAV row, col |
    | 2, 3  | delivery location row, col |
    | 4     | 1 if an accelerator is on the grid, else 0 |
    | 5, 6  | accelerator row, col (0 when absent) |
    | 7     | battery / battery_capacity |
    | 8     | boosted steps left / boost_steps |
    | 9     | steps left / episode_length |

    ## Rewards
    A vector of 3 objectives (`reward_space`, in this order), each 1 in a step when:

    | index | objective    | 1 when |
    |-------|--------------|--------|
    | 0     | delivery     | a package is delivered (primary) |
    | 1     | charging     | the step ends on the station after starting elsewhere |
    | 2     | acceleration | an accelerator is picked up |

    ## Step
    The battery loses one unit; the UAV moves `boost_speed` cells if boosted, else one, cell by cell,
    stopping at the border. Entering the accelerator's cell picks it up (the next `boost_steps` steps
    are boosted); entering the delivery location delivers, draws a new delivery location and
    accelerator, and ends the move. Ending on the station refills the battery; otherwise an empty
    battery crashes the UAV.

    ## Starting state
    The UAV at the station with a full battery and no boost; a delivery location (not the station)
    and an accelerator (not the station, nor the delivery location) drawn uniformly.

    ## Episode end
    Terminated when the UAV crashes; truncated after `episode_length` steps otherwise.

    ## Information
    `info` holds the raw state: `uav`, `target`, `accel` (row, col, or None when absent), `battery`,
    `boost_left`, `t`, the step's `objectives` vector (zeros after reset) and `crashed`.
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        render_mode: str | None = None,
        size: int = 10,
        station: tuple[int, int] = (0, 0),
        episode_length: int = 100,
        battery_capacity: int = 30,
        boost_steps: int = 8,
        boost_speed: int = 2,
    ) -> None:
        _check_constants(size, station, episode_length, battery_capacity, boost_steps, boost_speed)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.size = size
        self.station = (int(station[0]), int(station[1]))
        self.episode_length = episode_length
        self.battery_capacity = battery_capacity
        self.boost_steps = boost_steps
        self.boost_speed = boost_speed
        self.action_space = spaces.Discrete(4)
        self.observation_space = spaces.Box(0.0, 1.0, (OBS_DIM,), dtype=np.float32)
        self.reward_space = spaces.Box(0.0, 1.0, (NUM_OBJECTIVES,), dtype=np.float32)
        self.reward_dim = NUM_OBJECTIVES
        self.uav = self.station
        self.target = self.station
        self.accel: tuple[int, int] | None = None
        self.battery = battery_capacity
        self.boost_left = 0
        self.t = 0
        self.crashed = False
        self.deliveries = 0
        self._objectives = np.zeros(NUM_OBJECTIVES, dtype=np.float32)
        self._uniforms = np.zeros(SPAWN_BLOCK)
        self._next_uniform = SPAWN_BLOCK

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._next_uniform = SPAWN_BLOCK  # the next spawn draws from the new generator
        self.uav = self.station
        self.battery = self.battery_capacity
        self.boost_left = 0
        self.t = 0
        self.crashed = False
        self.deliveries = 0
        self._spawn()
        self._objectives = np.zeros(NUM_OBJECTIVES, dtype=np.float32)
        return self._observation(), self._info()

    def step(self, action: int) -> tuple[np.ndarray, np.ndarray, bool, bool, dict[str, Any]]:
        action = int(action)
        if not 0 <= action < 4:
            raise ValueError(f"action must be 0, 1, 2 or 3, got {action}")
        reward = np.zeros(NUM_OBJECTIVES, dtype=np.float32)
        start = self.uav
        self.t += 1
        self.battery -= 1
        speed = 1
        if self.boost_left > 0:
            speed = self.boost_speed
            self.boost_left -= 1
        d_row, d_col = MOVES[action]
        for _ in range(speed):
            row, col = self.uav[0] + int(d_row), self.uav[1] + int(d_col)
            if not (0 <= row < self.size and 0 <= col < self.size):
                break  # the border: the blocked cell is not entered
            self.uav = (row, col)
            if self.uav == self.accel:
                reward[ACCELERATION] = 1.0
                self.accel = None
                self.boost_left = self.boost_steps
            if self.uav == self.target:
                reward[DELIVERY] = 1.0
                self.deliveries += 1
                self._spawn()
                break  # the UAV lands to drop the package
        terminated = False
        if self.uav == self.station:
            self.battery = self.battery_capacity
            if start != self.station:
                reward[CHARGING] = 1.0
        elif self.battery <= 0:
            self.crashed = True
            terminated = True
        truncated = (not terminated) and self.t >= self.episode_length
        self._objectives = reward
        return self._observation(), reward.copy(), terminated, truncated, self._info()

    def render(self) -> str | np.ndarray | None:
        if self.render_mode == "ansi":
            return render_ansi(self)
        if self.render_mode == "rgb_array":
            return render_rgb(self)
        return None

    def _spawn(self) -> None:
        """Draw a delivery location, then an accelerator, as the card orders it."""
        if self._next_uniform + 2 > SPAWN_BLOCK:
            self._refill_uniforms()
        u_target, u_accel = self._uniforms[self._next_uniform : self._next_uniform + 2].tolist()
        self._next_uniform += 2
        target, accel = draw_spawn(
            u_target, u_accel, self.size, self._flat(self.station), self._flat(self.uav)
        )
        self.target = divmod(target, self.size)
        self.accel = divmod(accel, self.size)

    def _refill_uniforms(self) -> None:
        self._uniforms = self.np_random.random(SPAWN_BLOCK)
        self._next_uniform = 0

    def _flat(self, cell: tuple[int, int]) -> int:
        return cell[0] * self.size + cell[1]

    def _observation(self) -> np.ndarray:
        scale = float(max(self.size - 1, 1))
        accel = self.accel if self.accel is not None else (0, 0)
        return np.array(
            [
                self.uav[0] / scale,
                self.uav[1] / scale,
                self.target[0] / scale,
                self.target[1] / scale,
                float(self.accel is not None),
                accel[0] / scale,
                accel[1] / scale,
                self.battery / self.battery_capacity,
                self.boost_left / max(self.boost_steps, 1),
                (self.episode_length - self.t) / self.episode_length,
            ],
            dtype=np.float32,
        )

    def _info(self) -> dict[str, Any]:
        return {
            "uav": self.uav,
            "target": self.target,
            "accel": self.accel,
            "battery": self.battery,
            "boost_left": self.boost_left,
            "t": self.t,
            "objectives": self._objectives.copy(),
            "crashed": self.crashed,
        }


def _check_constants(
    size: int,
    station: Sequence[int],
    episode_length: int,
    battery_capacity: int,
    boost_steps: int,
    boost_speed: int,
) -> None:
    if size < 3:
        raise ValueError(
            f"size must be at least 3 (station, UAV, delivery and accelerator cells), got {size}"
        )
    if len(station) != 2 or not all(0 <= int(c) < size for c in station):
        raise ValueError(f"station must be a (row, col) inside the {size}x{size} grid, got {tuple(station)}")
    for name, value, low in (
        ("episode_length", episode_length, 1),
        ("battery_capacity", battery_capacity, 1),
        ("boost_steps", boost_steps, 0),
        ("boost_speed", boost_speed, 1),
    ):
        if int(value) < low:
            raise ValueError(f"{name} must be at least {low}, got {value}")


class DeliveryVectorEnv(VectorEnv):
    """N Efficient Delivery envs stepped together with NumPy, with auto-reset.

    Step for step identical to N `EfficientDelivery` envs seeded alike: each sub-env owns its own
    generator, seeded exactly as `EfficientDelivery.reset(seed=...)` seeds its `np_random`, and draws
    its spawns in the same order. `reset(seed=s)` seeds sub-env i with `s + i`, as Gymnasium's
    `SyncVectorEnv` does.

    `autoreset_mode` is Gymnasium's: `NEXT_STEP` (default; the step after an episode's end resets
    that env and ignores its action) or `SAME_STEP` (the ending step returns the new episode's first
    observation and info, and puts the last ones in `info["final_obs"]` and `info["final_info"]`,
    masked by `info["_final_obs"]`).

    `info` holds arrays over the envs: `uav`, `target`, `accel` ((N, 2) cells; `_accel` masks where
    an accelerator is present), `battery`, `boost_left`, `t`, `objectives` (N, 3), `crashed`.
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        *,
        size: int = 10,
        station: tuple[int, int] = (0, 0),
        episode_length: int = 100,
        battery_capacity: int = 30,
        boost_steps: int = 8,
        boost_speed: int = 2,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        _check_constants(size, station, episode_length, battery_capacity, boost_steps, boost_speed)
        mode = AutoresetMode(autoreset_mode) if isinstance(autoreset_mode, str) else autoreset_mode
        if mode == AutoresetMode.DISABLED:
            raise ValueError("DeliveryVectorEnv supports the NEXT_STEP and SAME_STEP autoreset modes")
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.render_mode = render_mode
        self.num_envs = num_envs
        self.size = size
        self.station = (int(station[0]), int(station[1]))
        self.station_cell = self.station[0] * size + self.station[1]
        self.episode_length = episode_length
        self.battery_capacity = battery_capacity
        self.boost_steps = boost_steps
        self.boost_speed = boost_speed
        self.single_observation_space = spaces.Box(0.0, 1.0, (OBS_DIM,), dtype=np.float32)
        self.single_action_space = spaces.Discrete(4)
        self.observation_space = spaces.Box(0.0, 1.0, (num_envs, OBS_DIM), dtype=np.float32)
        self.action_space = spaces.MultiDiscrete(np.full(num_envs, 4))
        self.reward_space = spaces.Box(0.0, 1.0, (num_envs, NUM_OBJECTIVES), dtype=np.float32)
        self.reward_dim = NUM_OBJECTIVES
        n = num_envs
        self.rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n)]
        # Cells are flat indices row * size + col; the accelerator's is -1 while it is absent.
        # One (6, N) array holds the integer state, so that a reset, a copy for `info` or the
        # observation is one array call instead of six; the named rows are views into it.
        self._state = np.zeros((6, n), dtype=np.int64)
        self.cell, self.target, self.accel, self.battery, self.boost_left, self.t = self._state
        self._initial = np.array(
            [[self.station_cell], [0], [-1], [battery_capacity], [0], [0]], dtype=np.int64
        )
        self._state[:] = self._initial
        # A NEXT_STEP restart as the step sees it (see `step`): no delivery location or accelerator
        # to hit, and a clock and battery that the step's own tick brings to the start values.
        self._parked = np.array([[size * size], [-1], [-1], [battery_capacity], [0], [-1]], dtype=np.int64)
        self.crashed = np.zeros(n, dtype=bool)
        self.objectives = np.zeros((n, NUM_OBJECTIVES), dtype=np.float32)
        self._needs_reset = np.zeros(n, dtype=bool)
        self._uniforms = np.zeros((n, SPAWN_BLOCK))
        self._next_uniform = np.full(n, SPAWN_BLOCK, dtype=np.int64)
        self._build_tables()

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"got {len(seeds)} seeds for {self.num_envs} envs")
        for i, s in enumerate(seeds):
            if s is not None:
                self.rngs[i] = seeding.np_random(int(s))[0]
                self._next_uniform[i] = SPAWN_BLOCK
        self._reset_envs(np.arange(self.num_envs))
        self._needs_reset[:] = False
        return self._observations(), self._info()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        # Whole-array operations only (no boolean-mask assignments, which cost several array
        # calls each): at N = 1024 the per-call overhead of NumPy, not the arithmetic, sets the pace.
        # For the same reason the constants are 0-d arrays (`_const`): NumPy converts a Python
        # scalar operand anew on every call, which costs about as much as the operation.
        c = self._const
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if actions.view(np.uint64).max() > 3:  # negatives wrap to huge values: one pass catches both
            raise ValueError("actions must be 0, 1, 2 or 3")
        resetting = self._needs_reset  # NEXT_STEP: these start their new episode instead of moving
        restarting = resetting.nonzero()[0]  # a few envs: indexing beats two masked copies
        if restarting.size:
            # Parked on the virtual cell, whose every move lands on the station and which counts
            # as starting there, they end the step full on the station at t = 0 without a reward;
            # their spawns are drawn with the deliveries'.
            self._state[:, restarting] = self._parked
            self.crashed[restarting] = False

        cell, target, accel, boost_left = self.cell, self.target, self.accel, self.boost_left
        key = np.multiply(cell, c.eight)  # the tables' index: cell * 8 + boosted * 4 + action
        key += actions
        key += self._boost_key.take(boost_left)
        boost_left -= self._boosting.take(boost_left)
        started_on_station = self._starts_on_station.take(key)
        # The cells a move enters, from the first to the last; a border repeats the cell before it.
        # A move ends on its last cell unless it delivers on an earlier one: the earliest wins.
        entered = [path.take(key) for path in self._paths[:-1]]
        self._paths[-1].take(key, out=cell)
        hits = [np.equal(entry, target) for entry in entered]
        for entry, hit in zip(reversed(entered), reversed(hits), strict=True):
            np.copyto(cell, entry, where=hit)
        # The step's events go straight into the columns of one (N, 3) buffer: the reward is then
        # a single cast of it.
        delivered, arrived, picked = self._event_columns
        np.equal(cell, target, out=delivered)
        np.equal(cell, accel, out=picked)
        reached = None  # where the cells entered so far have not delivered (None: everywhere)
        for j, entry in enumerate(entered):
            here = np.equal(entry, accel)
            if reached is not None:
                here &= reached
            picked |= here
            if j + 1 < len(entered):
                reached = ~hits[j] if reached is None else np.greater(reached, hits[j])
        np.copyto(accel, c.absent, where=picked)
        np.copyto(boost_left, c.boost_steps, where=picked)

        self.t += c.one
        self.battery -= c.one
        on_station = np.equal(cell, c.station)
        np.copyto(self.battery, c.capacity, where=on_station)
        # For booleans, a > b is a & ~b in one call.
        np.greater(on_station, started_on_station, out=arrived)
        terminated = np.less_equal(self.battery, c.zero)  # never on the station, just refilled
        self.crashed |= terminated
        truncated = np.greater(np.greater_equal(self.t, c.length), terminated)
        reward = self._events.astype(np.float32)
        self.objectives = reward.copy()

        spawning = np.logical_or(delivered, resetting).nonzero()[0]  # nonzero: faster than flatnonzero
        if spawning.size:
            self._spawn(spawning)  # one call for every env that needs new spawns
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and np.count_nonzero(done):
            final_obs, final_info = self._observations(), self._info()
            self._reset_envs(done.nonzero()[0])
            info = self._info()
            info.update(final_obs=final_obs, _final_obs=done, final_info=final_info, _final_info=done)
        else:
            if self.autoreset_mode == AutoresetMode.NEXT_STEP:
                self._needs_reset = done
            info = self._info()
        return self._observations(), reward, terminated, truncated, info

    def state_dict(self) -> dict[str, Any]:
        """Everything that decides the next steps: copies of the arrays, and the generators' states.

        The generators' states are plain dicts of ints; restoring the snapshot into an env of the
        same settings makes the following steps identical to those of the env it was taken from.
        """
        return {
            "num_envs": self.num_envs,
            "state": self._state.copy(),
            "crashed": self.crashed.copy(),
            "objectives": self.objectives.copy(),
            "needs_reset": self._needs_reset.copy(),
            "uniforms": self._uniforms.copy(),
            "next_uniform": self._next_uniform.copy(),
            "rngs": [rng.bit_generator.state for rng in self.rngs],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict()` output; the number of envs must match."""
        if int(state["num_envs"]) != self.num_envs:
            raise ValueError(f"state is of {state['num_envs']} envs, this env has {self.num_envs}")
        self._state[:] = np.asarray(state["state"])  # in place: the named rows are views into it
        self.crashed[:] = np.asarray(state["crashed"])
        self.objectives[:] = np.asarray(state["objectives"])
        self._needs_reset[:] = np.asarray(state["needs_reset"])
        self._uniforms[:] = np.asarray(state["uniforms"])
        self._next_uniform[:] = np.asarray(state["next_uniform"])
        for rng, rng_state in zip(self.rngs, state["rngs"], strict=True):
            rng.bit_generator.state = rng_state

    def render(self) -> str | list[np.ndarray] | None:
        """The first env's frame (`ansi`), or every env's frame (`rgb_array`)."""
        if self.render_mode == "ansi":
            return render_ansi(_EnvView(self, 0))
        if self.render_mode == "rgb_array":
            return [render_rgb(_EnvView(self, i)) for i in range(self.num_envs)]
        return None

    def _reset_envs(self, idx: np.ndarray) -> None:
        self._restart(idx)
        self._spawn(idx)

    def _restart(self, idx: np.ndarray) -> None:
        """The start state of an episode, but for the delivery location and accelerator (`_spawn`)."""
        self._state[:, idx] = self._initial
        self.crashed[idx] = False
        self.objectives[idx] = 0.0

    def _refill_uniforms(self, idx: np.ndarray) -> None:
        for i in idx.tolist():
            self._uniforms[i] = self.rngs[i].random(SPAWN_BLOCK)
        self._next_uniform[idx] = 0

    def _spawn(self, idx: np.ndarray) -> None:
        pos = self._next_uniform[idx]
        exhausted = np.greater(pos, self._const.last_pair)
        if np.count_nonzero(exhausted):
            self._refill_uniforms(idx[exhausted])
            pos = self._next_uniform[idx]
        self._next_uniform[idx] = pos + self._const.two
        if idx.size <= _SCALAR_SPAWNS:  # a few deliveries: plain Python beats a dozen array calls
            for i, p in zip(idx.tolist(), pos.tolist(), strict=True):
                u_target, u_accel = self._uniforms[i, p : p + 2].tolist()
                self.target[i], self.accel[i] = draw_spawn(
                    u_target, u_accel, self.size, self.station_cell, int(self.cell[i])
                )
            return
        # draw_spawn for many envs at once, through the table of k-th free cells (see _build_tables):
        # flat 1-D gathers and 0-d constants, which beat (m, 2) arrays of both draws at these sizes.
        c = self._const
        uav = self.cell[idx]
        first = np.multiply(idx, c.block)  # flat index of each env's next uniform
        first += pos
        k_target = (self._uniforms_flat.take(first) * self._target_choices.take(uav)).astype(np.int64)
        k_accel = (self._uniforms_next.take(first) * self._accel_choices.take(uav)).astype(np.int64)
        # Skipping the delivery cell too: as a row is sorted, the accelerator's k-th free cell is the
        # (k + 1)-th when it is at or past the delivery's.
        k_accel += np.greater_equal(k_accel, k_target)
        row = self._row_start.take(uav)
        k_target += row
        k_accel += row
        self.target[idx] = self._free_cells.take(k_target)
        self.accel[idx] = self._free_cells.take(k_accel)

    def _build_tables(self) -> None:
        """Lookup tables that turn each step into a few whole-array gathers.

        Every table entry is computed in float64 and rounded once to float32, exactly as the
        single env computes its observation, so that both classes give bit-equal observations.
        """
        size, cells = self.size, self.size * self.size
        rows, cols = np.divmod(np.arange(cells), size)
        next_cell = neighbour_cells(size)
        blocked = next_cell < 0
        next_cell[blocked] = np.broadcast_to(np.arange(cells)[:, None], next_cell.shape)[blocked]  # stay
        # Move tables indexed by cell * 8 + boosted * 4 + action: path j holds the cell entered j-th
        # (an unboosted move enters one, so all its paths hold it). The extra virtual cell `cells`,
        # where NEXT_STEP parks a restarting env, moves to the station whatever the action.
        paths = np.empty((self.boost_speed, cells + 1, 2, 4), dtype=np.int64)
        at = np.arange(cells)[:, None]
        for j in range(self.boost_speed):
            paths[j, :cells, 0] = next_cell
            at = next_cell[at, np.arange(4)]
            paths[j, :cells, 1] = at
        paths[:, cells] = self.station_cell
        self._paths = list(paths.reshape(self.boost_speed, -1))
        starts = np.append(np.arange(cells) == self.station_cell, True)  # the virtual cell: as if there
        self._starts_on_station = np.repeat(starts, 8)
        boost_values = np.arange(self.boost_steps + 1)
        self._boosting = (boost_values > 0).astype(np.int64)  # by boost_left: 1 if this step is boosted
        self._boost_key = 4 * self._boosting
        self._events = np.zeros((self.num_envs, NUM_OBJECTIVES), dtype=bool)
        self._event_columns = tuple(self._events[:, k] for k in (DELIVERY, CHARGING, ACCELERATION))
        constants = {
            "zero": 0,
            "one": 1,
            "two": 2,
            "eight": 8,
            "absent": -1,
            "block": SPAWN_BLOCK,
            "last_pair": SPAWN_BLOCK - 2,
            "boost_steps": self.boost_steps,
            "station": self.station_cell,
            "capacity": self.battery_capacity,
            "length": self.episode_length,
        }
        self._const = SimpleNamespace(**{name: np.array(value) for name, value in constants.items()})
        # Row u lists, in order, the cells that are neither the station nor u (padded at the end).
        free = np.full((cells, cells), -1, dtype=np.int64)
        num_free = np.empty(cells, dtype=np.int64)
        for uav in range(cells):
            allowed = [c for c in range(cells) if c != self.station_cell and c != uav]
            free[uav, : len(allowed)] = allowed
            num_free[uav] = len(allowed)
        self._free_cells, self._row_start = free.reshape(-1), np.arange(cells) * cells
        # By UAV cell, how many cells the delivery location, then the accelerator, can take.
        self._target_choices, self._accel_choices = num_free.astype(float), (num_free - 1).astype(float)
        # The uniform at a flat index, and the one after it, without an array call to add one.
        self._uniforms_flat = self._uniforms.reshape(-1)
        self._uniforms_next = self._uniforms_flat[1:]
        scale = float(max(size - 1, 1))
        # Observation features as lookups: one float64 column per feature, each indexed by its
        # state row plus an offset (+1 for the accelerator, whose -1 means absent and reads 0),
        # rounded once to float32 exactly as the single env rounds its observation.
        columns = [
            rows / scale,
            cols / scale,
            rows / scale,
            cols / scale,
            np.concatenate([[0.0], np.ones(cells)]),
            np.concatenate([[0.0], rows / scale]),
            np.concatenate([[0.0], cols / scale]),
            np.arange(self.battery_capacity + 1) / self.battery_capacity,
            np.arange(self.boost_steps + 1) / max(self.boost_steps, 1),
            (self.episode_length - np.arange(self.episode_length + 1)) / self.episode_length,
        ]
        starts = np.cumsum([0] + [len(c) for c in columns[:-1]])
        shift = np.array([0, 0, 0, 0, 1, 1, 1, 0, 0, 0])
        self._obs_table = np.concatenate(columns).astype(np.float32)
        # Gathered straight into the (N, 10) layout of the observations, which saves transposing
        # them: flat index into the (6, N) state, and the offset, of feature j of env i.
        n = self.num_envs
        self._obs_gather = _OBS_ROWS[None, :] * n + np.arange(n)[:, None]
        self._obs_offsets = np.tile((starts + shift).astype(np.int64), (n, 1))
        # Integer (row, col) of each cell, with the same extra (0, 0) row for "absent".
        self._row_col = np.stack([np.append(rows, 0), np.append(cols, 0)], axis=1)

    def _observations(self) -> np.ndarray:
        # Feature j of env i is _obs_table[state[_OBS_ROWS[j], i] + offset of j]. The offsets are a
        # full (N, 10) array: broadcasting a row of 10 runs NumPy's inner loop N times. Indices are in
        # range by construction, and mode="wrap" skips the bounds checks that cost a third of a gather.
        index = self._state.take(self._obs_gather, mode="wrap")
        index += self._obs_offsets
        return self._obs_table.take(index, mode="wrap")

    def _info(self) -> dict[str, Any]:
        state = self._state.copy()  # one fresh copy; the entries below are views into it
        # (3, N, 2): uav, target, accelerator; index -1 (absent) reads the tables' last entry, (0, 0).
        cells = self._row_col.take(state[:3], axis=0)
        return {
            "uav": cells[0],
            "target": cells[1],
            "accel": cells[2],
            "_accel": np.greater_equal(state[2], self._const.zero),
            "battery": state[3],
            "boost_left": state[4],
            "t": state[5],
            "objectives": self.objectives.copy(),
            "crashed": self.crashed.copy(),
        }


class _EnvView:
    """One sub-env of a `DeliveryVectorEnv`, seen through the attributes the renderers read."""

    def __init__(self, venv: DeliveryVectorEnv, i: int) -> None:
        self.size = venv.size
        self.station = venv.station
        self.uav = divmod(int(venv.cell[i]), venv.size)
        self.target = divmod(int(venv.target[i]), venv.size)
        self.accel = divmod(int(venv.accel[i]), venv.size) if venv.accel[i] >= 0 else None
        self.battery = int(venv.battery[i])
        self.battery_capacity = venv.battery_capacity
        self.boost_left = int(venv.boost_left[i])
        self.boost_steps = venv.boost_steps
        self.t = int(venv.t[i])
        self.episode_length = venv.episode_length
        self.crashed = bool(venv.crashed[i])


def render_ansi(env: Any) -> str:
    """A text grid: S station, U UAV, D delivery location, A accelerator, then the gauges."""
    grid = [["." for _ in range(env.size)] for _ in range(env.size)]
    grid[env.station[0]][env.station[1]] = "S"
    grid[env.target[0]][env.target[1]] = "D"
    if env.accel is not None:
        grid[env.accel[0]][env.accel[1]] = "A"
    grid[env.uav[0]][env.uav[1]] = "X" if env.crashed else "U"
    lines = [" ".join(row) for row in grid]
    lines.append(
        f"t={env.t}/{env.episode_length}  battery={env.battery}/{env.battery_capacity}  "
        f"boost={env.boost_left}" + ("  CRASHED" if env.crashed else "")
    )
    return "\n".join(lines) + "\n"


_COLOURS = {
    "empty": (245, 245, 240),
    "line": (200, 200, 200),
    "station": (60, 170, 80),
    "target": (220, 60, 50),
    "accel": (240, 190, 30),
    "uav": (40, 90, 210),
    "crashed": (30, 30, 30),
    "battery": (60, 170, 80),
    "boost": (240, 190, 30),
}


def render_rgb(env: Any, cell: int = 16) -> np.ndarray:
    """A small (H, W, 3) uint8 image: the grid, then a battery bar and a boost bar below it."""
    side = env.size * cell
    image = np.empty((side + 2 * (cell // 2), side, 3), dtype=np.uint8)
    image[:] = _COLOURS["empty"]

    def fill(rc: tuple[int, int], colour: tuple[int, int, int], margin: int) -> None:
        r, c = rc[0] * cell, rc[1] * cell
        image[r + margin : r + cell - margin, c + margin : c + cell - margin] = colour

    image[:side:cell, :] = _COLOURS["line"]
    image[:side, ::cell] = _COLOURS["line"]
    fill(env.station, _COLOURS["station"], 1)
    fill(env.target, _COLOURS["target"], 3)
    if env.accel is not None:
        fill(env.accel, _COLOURS["accel"], 4)
    fill(env.uav, _COLOURS["crashed"] if env.crashed else _COLOURS["uav"], 5)
    bar = cell // 2
    battery_width = int(round(side * env.battery / env.battery_capacity))
    image[side + 1 : side + bar - 1, :battery_width] = _COLOURS["battery"]
    boost_width = int(round(side * env.boost_left / max(env.boost_steps, 1)))
    image[side + bar + 1 : side + 2 * bar - 1, :boost_width] = _COLOURS["boost"]
    return image
