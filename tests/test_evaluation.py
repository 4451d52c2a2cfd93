"""Greedy evaluation over fixed seeded episodes."""

from __future__ import annotations

import numpy as np

from prefmorl_cli.config import EnvConfig
from prefmorl_cli.envs import EfficientDelivery
from prefmorl_cli.training.evaluation import early_crash_rate, evaluate, evaluate_episodes


def stay_home(obs: np.ndarray) -> np.ndarray:
    return np.zeros(len(obs), dtype=np.int64)  # "up" from the corner station: never leaves


def always_right(obs: np.ndarray) -> np.ndarray:
    return np.ones(len(obs), dtype=np.int64)


def test_staying_home_never_delivers_never_crashes_and_lasts_the_full_episode():
    summary = evaluate(stay_home, EnvConfig(), episodes=12, seed=5)
    assert summary.episodes == 12
    assert summary.deliveries == 0.0 and summary.charges == 0.0
    assert summary.crash_rate == 0.0 and summary.length == 100.0


def test_flying_away_crashes_when_the_battery_runs_out():
    frame = evaluate_episodes(always_right, EnvConfig(), episodes=8, seed=0)
    assert frame["crashed"].all()
    assert (frame["length"] == 30).all()  # 30 units, one per step, never back on the station


def test_early_crash_rate_counts_crashes_before_the_step_only():
    frame = evaluate_episodes(always_right, EnvConfig(), episodes=8, seed=0)  # every crash at step 30
    assert early_crash_rate(frame, 31) == 1.0
    assert early_crash_rate(frame, 30) == 0.0
    assert early_crash_rate(evaluate_episodes(stay_home, EnvConfig(), episodes=4, seed=0), 90) == 0.0


def test_evaluation_matches_single_env_episodes_on_the_same_seeds():
    frame = evaluate_episodes(always_right, EnvConfig(), episodes=6, seed=40)
    for row in frame.itertuples():
        env = EfficientDelivery()
        env.reset(seed=int(row.seed))
        deliveries, steps, done = 0.0, 0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(1)
            deliveries += reward[0]
            steps += 1
            done = terminated or truncated
        assert (row.deliveries, row.length) == (deliveries, steps)


def test_evaluation_is_the_same_every_time_for_the_same_seed():
    a = evaluate_episodes(always_right, EnvConfig(), episodes=20, seed=3)
    b = evaluate_episodes(always_right, EnvConfig(), episodes=20, seed=3)
    assert a.equals(b)
