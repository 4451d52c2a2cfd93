"""The scripted planner: the reference line of achievable performance."""

from __future__ import annotations

import copy
from collections import deque
from dataclasses import asdict

import numpy as np
import pytest

from prefmorl_cli.envs import EfficientDelivery
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.reference.planner import Planner, evaluate_planner
from prefmorl_cli.training.evaluation import evaluate_episodes

SMALL = EnvConfig(size=5, battery_capacity=12)


def toward_target(obs: np.ndarray) -> np.ndarray:
    """A player that never charges: straight to the delivery location, rows first."""
    row, col, t_row, t_col = np.rint(obs[:, :4] * 9).astype(int).T
    return np.where(t_row < row, 0, np.where(t_row > row, 2, np.where(t_col > col, 1, 3)))


@pytest.fixture(scope="module")
def default_episodes():
    return evaluate_planner(EnvConfig(), episodes=50, seed=1_000_000)


def test_planner_never_crashes_and_delivers_far_more_than_a_never_charging_player(default_episodes):
    never_charging = evaluate_episodes(toward_target, EnvConfig(), episodes=50, seed=1_000_000)
    assert never_charging["crashed"].all()
    assert not default_episodes["crashed"].any()
    assert (default_episodes["length"] == 100).all()
    assert (default_episodes["charges"] >= 1).all()
    # Measured: 13.22 mean deliveries over these 50 episodes (the never-charging player: 4.1).
    assert default_episodes["deliveries"].mean() >= 12.0
    assert default_episodes["deliveries"].mean() >= 2.5 * never_charging["deliveries"].mean()


def test_evaluate_planner_plays_the_episodes_of_evaluate_episodes(default_episodes):
    reference = evaluate_episodes(toward_target, EnvConfig(), episodes=50, seed=1_000_000)
    assert list(default_episodes.columns) == list(reference.columns)
    assert (default_episodes["seed"] == reference["seed"]).all()
    assert (default_episodes["episode"] == reference["episode"]).all()
    # Replayed alone in a single env reset with the row's seed, the planner makes the same episode.
    planner = Planner(EnvConfig())
    for row in default_episodes.head(6).itertuples():
        env = EfficientDelivery()
        _, info = env.reset(seed=int(row.seed))
        totals, steps, done = np.zeros(3), 0, False
        while not done:
            _, reward, terminated, truncated, info = env.step(planner.act(info))
            totals += reward
            steps += 1
            done = terminated or truncated
        assert (row.deliveries, row.charges, row.pickups, row.length) == (*totals, steps)


def test_evaluate_planner_sees_the_first_spawns_of_single_envs_reset_on_the_same_seeds(monkeypatch):
    seen: dict[int, list[tuple[int, int]]] = {}
    original = Planner.act_flat

    def recording(self, cell, target, accel, battery, boost, t):
        if t == 0:
            seen.setdefault(len(seen), [divmod(target, 10), divmod(accel, 10)])
        return original(self, cell, target, accel, battery, boost, t)

    monkeypatch.setattr(Planner, "act_flat", recording)
    evaluate_planner(EnvConfig(), episodes=8, seed=1_000_000)
    assert len(seen) == 8
    for i in range(8):
        _, info = EfficientDelivery().reset(seed=1_000_000 + i)
        assert seen[i] == [info["target"], info["accel"]]


def test_planner_heads_home_when_the_battery_only_just_covers_the_way_back():
    planner = Planner(EnvConfig())
    # At (5, 5) the station is 10 steps away and the battery holds 11. The delivery location (6, 8)
    # is 4 steps away, but 14 from the station: delivering first would strand the UAV.
    state = {"uav": (5, 5), "target": (6, 8), "accel": None, "battery": 11, "boost_left": 0, "t": 10}
    assert planner.act(state) in (0, 3)  # up or left: toward the station at (0, 0)
    # Played out from that state, the UAV flies straight home and recharges, then delivers.
    env = EfficientDelivery()
    env.reset(seed=0)
    env.uav, env.target, env.accel, env.battery, env.boost_left, env.t = (5, 5), (6, 8), None, 11, 0, 10
    info = dict(state)
    for _ in range(10):
        _, reward, terminated, _, info = env.step(planner.act(info))
        assert not terminated
        assert reward[0] == 0.0
    assert info["uav"] == (0, 0) and info["battery"] == 30
    for _ in range(14):
        _, reward, terminated, _, info = env.step(planner.act(info))
        assert not terminated
        if reward[0]:
            break
    assert reward[0] == 1.0 and info["t"] == 34  # then straight to (6, 8): 14 steps


def test_planner_delivers_first_when_the_battery_covers_the_trip_and_the_way_back():
    planner = Planner(EnvConfig())
    state = {"uav": (2, 2), "target": (2, 5), "accel": None, "battery": 20, "boost_left": 0, "t": 10}
    assert planner.act(state) == 1  # right, toward the delivery location, not home


def test_planner_skips_the_trip_home_when_the_episode_ends_first():
    planner = Planner(EnvConfig())
    # (9, 9) is 8 steps away and 18 from the station: with 12 units, deliver only if the episode
    # ends before the battery does; otherwise recharge first.
    state = {"uav": (5, 5), "target": (9, 9), "accel": None, "battery": 12, "boost_left": 0}
    assert planner.act({**state, "t": 89}) in (1, 2)  # 11 steps left: deliver, 4 units outlast 3 steps
    assert planner.act({**state, "t": 20}) in (0, 3)  # 80 steps left: home first


def test_step_distances_count_boosted_moves():
    planner = Planner(EnvConfig())
    assert planner.steps_to((0, 0), 0, (8, 8)) == 16
    assert planner.steps_to((0, 0), 8, (8, 8)) == 8  # two cells per step: half the steps
    assert planner.steps_to((0, 0), 3, (8, 8)) == 13  # 3 boosted steps cover 6 cells, then 10 single ones
    assert planner.steps_home((8, 8), 0) == 16 and planner.steps_home((8, 8), 8) == 8
    assert planner.steps_to((0, 0), 8, (0, 1)) == 1  # entering the delivery location ends the move
    # A boosted move covers two cells: from the corner the UAV keeps to even rows and columns, so it
    # spends its 8 boosted steps against the border before two single steps reach (1, 1).
    assert planner.steps_to((0, 0), 8, (1, 1)) == 10
    assert planner.steps_to((0, 0), 0, (1, 1)) == 2


def _true_steps(config: EnvConfig, start: tuple[int, int], boost: int, goal: tuple[int, int]) -> int:
    """Fewest steps to deliver at `goal`, by breadth-first search over copies of the real env."""
    env = EfficientDelivery(**asdict(config))
    env.reset(seed=0)
    env.uav, env.target, env.accel, env.boost_left = start, goal, None, boost
    env.battery = 10**6
    queue, seen = deque([(env, 0)]), {(start, boost)}
    while queue:
        node, depth = queue.popleft()
        for action in range(4):
            child = copy.deepcopy(node)
            _, reward, _, _, _ = child.step(action)
            if reward[0]:
                return depth + 1
            key = (child.uav, child.boost_left)
            if key not in seen:
                seen.add(key)
                queue.append((child, depth + 1))
    raise AssertionError("unreachable")


def test_step_distance_table_matches_a_search_over_the_real_dynamics():
    planner = Planner(SMALL)
    goal = (3, 2)
    for start in [(0, 0), (0, 4), (2, 2), (4, 4), (3, 0), (1, 3)]:
        for boost in (0, 1, 2, 5, 8):
            assert planner.steps_to(start, boost, goal) == _true_steps(SMALL, start, boost, goal), (
                start,
                boost,
            )


def test_planner_works_on_a_small_grid_without_crashing():
    frame = evaluate_planner(SMALL, episodes=30, seed=1_000_000)
    never_charging = evaluate_episodes(lambda obs: np.ones(len(obs), dtype=np.int64), SMALL, 5, 0)
    assert never_charging["crashed"].all()  # 12 units last 12 steps away from the station
    assert not frame["crashed"].any()
    assert (frame["length"] == 100).all()
    # Measured: 24.87 mean deliveries and 11.1 charges over these 30 episodes.
    assert frame["deliveries"].mean() >= 20.0
    assert frame["charges"].mean() >= 8.0


def test_planner_is_deterministic():
    a = evaluate_planner(SMALL, episodes=10, seed=5)
    b = evaluate_planner(SMALL, episodes=10, seed=5)
    assert a.equals(b)
    state = {"uav": (1, 1), "target": (3, 4), "accel": (2, 2), "battery": 9, "boost_left": 0, "t": 3}
    assert len({Planner(SMALL).act(state) for _ in range(5)}) == 1
