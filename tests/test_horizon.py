"""Exact optimal play of the accelerator-free game (`horizon.py`), on a small board."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from prefmorl_cli.cli.app import app
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.reference.horizon import play, reduced, solve

SMALL = EnvConfig(size=4, battery_capacity=8, episode_length=24)


def observation(env: EnvConfig, cell: tuple[int, int], target: tuple[int, int], battery: int) -> np.ndarray:
    obs = np.zeros((1, 10), dtype=np.float32)
    obs[0, :4] = np.array([*cell, *target]) / (env.size - 1)
    obs[0, 7] = battery / env.battery_capacity
    obs[0, 9] = 1.0
    return obs


def test_the_reduced_env_boosts_nothing_and_keeps_every_other_constant() -> None:
    env = reduced(EnvConfig())
    assert env.boost_steps == 0 and env.size == 10 and env.battery_capacity == 30


def test_the_undiscounted_optimum_delivers_more_than_every_discounted_optimum_on_the_same_episodes() -> None:
    best = play(solve(SMALL, None), SMALL, 2_000, 0)
    for gamma in (0.5, 0.9):
        discounted = play(solve(SMALL, gamma), SMALL, 2_000, 0)
        assert best.deliveries > discounted.deliveries


def test_a_myopic_objective_heads_for_the_delivery_whatever_the_battery() -> None:
    policy = solve(SMALL, 0.05)
    # From (2, 2) the delivery at (2, 3) is one step right; the station is four steps away.
    for battery in (1, 2, 8):
        assert policy(observation(SMALL, (2, 2), (2, 3), battery)).tolist() == [1]


def first_event(policy, env: EnvConfig, cell: tuple[int, int], target: tuple[int, int], battery: int) -> str:
    """Follow the policy from a state until it reaches the station, delivers or runs out of battery."""
    moves = ((-1, 0), (0, 1), (1, 0), (0, -1))
    for _ in range(battery):
        row, col = moves[policy(observation(env, cell, target, battery)).item()]
        cell = (min(max(cell[0] + row, 0), env.size - 1), min(max(cell[1] + col, 0), env.size - 1))
        battery -= 1
        if cell == target:
            return "delivered"
        if cell == env.station:
            return "home"
    return "crashed"


def test_a_long_horizon_objective_goes_home_first_when_the_delivery_would_strand_it() -> None:
    # Four steps from the station with four units: delivering at (3, 1) first leaves 2 units for a
    # 4-step way home, while home first leaves a full battery for the 8-unit round trip.
    assert first_event(solve(SMALL, 0.99), SMALL, (2, 2), (3, 1), 4) == "home"
    assert first_event(solve(SMALL, 0.05), SMALL, (2, 2), (3, 1), 4) == "delivered"


def test_rewarding_every_arrival_reproduces_the_shuttle_trap() -> None:
    shuttle = play(solve(SMALL, 0.9, charge_weight=5.0, charge_below=SMALL.battery_capacity), SMALL, 200, 0)
    assert shuttle.charges >= SMALL.episode_length / 2 - 1
    assert shuttle.deliveries < 0.5 and shuttle.crash_rate == 0.0


def test_an_arrival_weight_at_low_battery_only_keeps_the_learner_alive_without_the_trap() -> None:
    plain = play(solve(SMALL, 0.6), SMALL, 1_000, 0)
    weighted = play(solve(SMALL, 0.6, charge_weight=3.0, charge_below=3), SMALL, 1_000, 0)
    assert weighted.crash_rate < plain.crash_rate
    assert weighted.charges < SMALL.episode_length / 4  # no shuttling


def test_bad_arguments_are_one_line_errors() -> None:
    with pytest.raises(ValueError, match="gamma"):
        solve(SMALL, 1.0)
    with pytest.raises(ValueError, match="deliveries only"):
        solve(SMALL, None, charge_weight=1.0, charge_below=3)
    runner = CliRunner()
    result = runner.invoke(
        app, ["horizon", "--charge-weight", "1", "--charge-weight", "2", "--charge-below", "3"]
    )
    assert result.exit_code == 1 and "same number of times" in result.output
    assert "Traceback" not in result.output
