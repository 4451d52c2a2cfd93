"""What a discounted learner can reach: exact optimal play of Efficient Delivery without the accelerator.

With `boost_steps = 0` a pickup boosts nothing, and the game's state is small enough to solve
exactly: the UAV's cell, the delivery location and the battery (plus the clock for the undiscounted
episode). `solve` runs value iteration for a discount gamma on the reward a learner would be trained
on, delivery plus `charge_weight` for each arrival at the station made with at most `charge_below`
battery units, and returns the greedy policy of its optimal Q; with `gamma=None` it solves the
100-step episode undiscounted (deliveries only): the best any policy can do in this game. Playing
both on the project's env and evaluation episodes says how much of the game's optimum the exact
optimum of a gamma-discounted objective keeps, which bounds every learner trained with that gamma
and that weighting. The accelerator is left out because it multiplies the state by ~900.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.training.evaluation import EvalSummary, Policy, evaluate

#: Most value-iteration sweeps `solve` runs; a gamma whose contraction bound needs more is refused
#: up front (each sweep touches every state, so the cap is what bounds the command's time).
MAX_ITERATIONS = 10_000

#: Action deltas (row, col) in the env's order: up, right, down, left.
MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))


def reduced(env: EnvConfig) -> EnvConfig:
    """The env without the accelerator's effect: pickups still happen but boost nothing."""
    return dataclasses.replace(env, boost_steps=0)


class _Game:
    """Tables of the accelerator-free game: states (cell, delivery cell, battery), one step per action."""

    def __init__(self, env: EnvConfig) -> None:
        size, cells = env.size, env.size * env.size
        self.env = env
        self.station = env.station[0] * size + env.station[1]
        self.capacity = env.battery_capacity
        rows, cols = np.divmod(np.arange(cells), size)
        # Delivery locations are never the station; index d of a state is its position in `targets`.
        self.targets = np.delete(np.arange(cells), self.station)
        self.next_cell = np.stack(
            [np.clip(rows + dr, 0, size - 1) * size + np.clip(cols + dc, 0, size - 1) for dr, dc in MOVES]
        )
        self.cells = cells
        shape = (cells, len(self.targets), self.capacity + 1)
        cell, target, battery = np.meshgrid(
            np.arange(cells), np.arange(len(self.targets)), np.arange(self.capacity + 1), indexing="ij"
        )
        self.shape = shape
        self.battery = battery
        self.target = target
        # Per action: the next state's indices, the delivery flag, the arrival flag and the crash flag.
        self.steps = []
        for a in range(len(MOVES)):
            after = self.next_cell[a][cell]
            delivered = after == self.targets[target]
            home = after == self.station
            drained = battery - 1
            self.steps.append(
                {
                    "cell": after,
                    "battery": np.where(home, self.capacity, np.maximum(drained, 0)),
                    "delivered": delivered,
                    "arrived": home & (cell != self.station),
                    "crashed": ~home & (drained <= 0),
                }
            )

    def expected_on_delivery(self, values: np.ndarray) -> np.ndarray:
        """(cells, battery + 1): the mean value over the next delivery location, drawn uniformly among
        the cells that are neither the station nor the UAV's (a UAV on the station has 1 cell fewer)."""
        total = values.sum(axis=1)
        own = np.zeros_like(total)
        # Delivery index d is cell self.targets[d]: a UAV on that cell excludes exactly it.
        own[self.targets] = values[self.targets, np.arange(len(self.targets))]
        return (total - own) / (len(self.targets) - 1)

    def q_values(self, values: np.ndarray, rewards: list[np.ndarray], discount: float) -> np.ndarray:
        """(actions, *shape): reward plus discounted value of the next state; a crash ends the game."""
        on_delivery = self.expected_on_delivery(values)
        out = np.empty((len(MOVES), *self.shape))
        for a, step in enumerate(self.steps):
            stay = values[step["cell"], self.target, step["battery"]]
            fresh = on_delivery[step["cell"], step["battery"]]
            future = np.where(step["delivered"], fresh, stay)
            out[a] = rewards[a] + discount * np.where(step["crashed"], 0.0, future)
        out[:, :, :, 0] = 0.0  # an empty battery is never a state the UAV acts in
        return out


def solve(
    env: EnvConfig,
    gamma: float | None,
    charge_weight: float = 0.0,
    charge_below: int = 0,
    tolerance: float = 1e-6,
) -> Policy:
    """The greedy policy (obs (N, 10) -> actions) of the exact optimum; see the module docstring.

    Non-finite inputs are refused, and value iteration that has not converged after
    `MAX_ITERATIONS` sweeps is a ValueError instead of a loop without end.
    """
    for name, value in (("charge_weight", charge_weight), ("gamma", gamma), ("tolerance", tolerance)):
        if value is not None and not (isinstance(value, int | float) and math.isfinite(value)):
            raise ValueError(f"{name} must be a finite number, got {value}")
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0, got {tolerance}")
    game = _Game(reduced(env))
    rewards = []
    for step in game.steps:
        weighted = step["arrived"] & (game.battery <= charge_below)
        rewards.append(step["delivered"] * 1.0 + charge_weight * weighted)
    values = np.zeros(game.shape)
    if gamma is None:
        if charge_weight:
            raise ValueError("the undiscounted optimum counts deliveries only")
        # Backward induction over the episode: policy[k] acts with k + 1 steps left.
        policies = []
        for _ in range(env.episode_length):
            q = game.q_values(values, rewards, 1.0)
            policies.append(q.argmax(axis=0).astype(np.int8))
            values = q.max(axis=0)
        table = np.stack(policies)
        return _policy(game, lambda cell, target, battery, left: table[left - 1, cell, target, battery])
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1) or None, got {gamma}")
    # Successive values differ by at most gamma^k times the largest reward of a step after k sweeps.
    largest = 1.0 + abs(charge_weight)
    needed = math.ceil(math.log(tolerance / largest) / math.log(gamma)) if tolerance < largest else 1
    if needed > MAX_ITERATIONS:
        raise ValueError(
            f"gamma {gamma} needs up to {needed:,} value-iteration sweeps to reach tolerance {tolerance:g}, "
            f"more than the {MAX_ITERATIONS:,} allowed; use a smaller gamma"
        )
    for _ in range(MAX_ITERATIONS):
        q = game.q_values(values, rewards, gamma)
        new = q.max(axis=0)
        done = np.abs(new - values).max() < tolerance
        values = new
        if done:
            break
    else:
        raise ValueError(
            f"value iteration did not converge in {MAX_ITERATIONS:,} sweeps (gamma {gamma}, charge weight "
            f"{charge_weight}, tolerance {tolerance})"
        )
    stationary = q.argmax(axis=0).astype(np.int8)
    return _policy(game, lambda cell, target, battery, left: stationary[cell, target, battery])


def _policy(game: _Game, lookup) -> Policy:
    env, size = game.env, game.env.size
    index_of = np.full(game.cells, -1)
    index_of[game.targets] = np.arange(len(game.targets))

    def act(obs: np.ndarray) -> np.ndarray:
        # The observation's features are exact multiples of 1 / (size - 1), 1 / capacity, 1 / length.
        grid = np.rint(obs[:, :4] * (size - 1)).astype(np.int64)
        cell = grid[:, 0] * size + grid[:, 1]
        target = index_of[grid[:, 2] * size + grid[:, 3]]
        battery = np.rint(obs[:, 7] * env.battery_capacity).astype(np.int64)
        left = np.rint(obs[:, 9] * env.episode_length).astype(np.int64)
        return np.asarray(lookup(cell, target, battery, np.maximum(left, 1)), dtype=np.int64)

    return act


def play(policy: Policy, env: EnvConfig, episodes: int, seed: int) -> EvalSummary:
    """The policy on the project's evaluation episodes of the accelerator-free env."""
    return evaluate(policy, reduced(env), episodes, seed)
