"""Helper budgets: what the best trajectory collected of a helper is all an episode is paid for it."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from prefmorl_cli.preference.helper_budget import (
    BudgetedReward,
    budgeted_trajectory,
    collected_so_far,
    helper_budget,
    paid,
)
from prefmorl_cli.preference.trajectory_buffer import Trajectory
from prefmorl_cli.tasks import squash_returns


def episode(primary: float, door_openings: int, key: float = 1.0) -> Trajectory:
    """A DoorKey-like episode: the key, then `door_openings` openings, then the goal's reward."""
    rows = [[0.0, key, 0.0]] + [[0.0, 0.0, 1.0]] * door_openings + [[primary, 0.0, 0.0]]
    objectives = np.array(rows, dtype=np.float32)
    obs = np.zeros((len(rows), 3), dtype=np.float32)
    return Trajectory.from_episode(obs, np.zeros(len(rows), dtype=np.int64), objectives)


def test_the_budget_is_what_the_best_trajectory_collected_the_least_among_ties():
    stored = [episode(0.0, 30), episode(0.8, 3), episode(0.9, 2, key=1.0), episode(0.9, 1, key=1.0)]
    np.testing.assert_array_equal(helper_budget(stored), [1.0, 1.0])  # key 1, door once
    stored.append(episode(0.95, 4, key=1.0))
    np.testing.assert_array_equal(helper_budget(stored), [1.0, 4.0])  # a faster episode needed 4


def test_the_budget_is_unlimited_while_no_trajectory_beats_the_worst():
    assert np.all(np.isinf(helper_budget([episode(0.0, 40), episode(0.0, 3)])))
    assert np.all(np.isinf(helper_budget([episode(0.9, 1)])))


def test_a_farmed_helper_beyond_the_budget_pays_nothing_and_costs_are_paid_whole():
    farmed = budgeted_trajectory(episode(0.0, 30), np.array([1.0, 1.0]))
    np.testing.assert_array_equal(farmed.evaluation, [0.0, 1.0, 1.0])
    assert farmed.objectives[:, 2].tolist() == [0.0, 1.0] + [0.0] * 29  # key, then the openings
    before = np.array([[0.0, 5.0], [2.0, 0.5]])
    rewards = np.array([[-3.0, 1.0], [2.0, 1.0]])
    np.testing.assert_array_equal(paid(before, rewards, np.array([1.0, 1.0])), [[-3.0, 0.0], [0.0, 0.5]])


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-5, 5, allow_nan=False, width=32), min_size=1, max_size=30),
    st.floats(0, 10, allow_nan=False),
)
def test_paid_helper_reward_never_exceeds_the_budget_and_an_unlimited_one_pays_everything(rewards, budget):
    r = np.asarray(rewards, dtype=np.float32)[:, None]
    positive = np.maximum(r.astype(np.float64), 0.0)
    before = np.cumsum(positive, axis=0) - positive
    out = paid(before, r, np.array([budget]))
    assert np.maximum(out, 0.0).astype(np.float64).sum() <= budget + 1e-5
    np.testing.assert_array_equal(np.minimum(out, 0), np.minimum(r, 0))  # costs whole
    np.testing.assert_array_equal(paid(before, r, np.array([np.inf])), r)


def test_the_budgeted_reward_reads_what_the_episode_collected_from_its_observation():
    seen: list[np.ndarray] = []

    def inner(obs, actions, objectives):
        seen.append(objectives.copy())
        return objectives.sum(axis=1)

    trajectory = episode(0.9, 6)
    collected = np.cumsum(trajectory.objectives[:, 1:], axis=0) - trajectory.objectives[:, 1:]
    obs = np.concatenate([np.zeros((len(collected), 3), np.float32), squash_returns(collected)], axis=1)
    np.testing.assert_allclose(collected_so_far(obs, 2), collected, rtol=1e-6)
    reward = BudgetedReward(inner, lambda: np.array([1.0, 2.0]))
    got = reward(obs, trajectory.actions, trajectory.objectives)
    expected = budgeted_trajectory(trajectory, np.array([1.0, 2.0])).objectives
    np.testing.assert_array_equal(seen[-1], expected)
    np.testing.assert_array_equal(got, expected.sum(axis=1))
    assert expected[:, 2].sum() == 2.0  # two openings of six paid
