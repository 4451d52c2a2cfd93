"""Evaluation over fixed seeded episodes, greedy or by the task's epsilon protocol."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from prefmorl_cli.config import TaskConfig, TrainConfig
from prefmorl_cli.envs import EfficientDelivery
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.training.evaluation import (
    early_crash_rate,
    evaluate,
    evaluate_episodes,
    evaluation_policy,
    task_episodes,
)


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


class _Agent:
    """Greedy: always "up"; exploring: a uniform action from the generator it is given."""

    n_actions = 4  # Efficient Delivery's

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(len(obs), dtype=np.int64)

    def act(self, obs: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
        explore = rng.random(len(obs)) < epsilon
        return np.where(explore, rng.integers(self.n_actions, size=len(obs)), self.greedy(obs))


def test_the_default_protocol_is_the_greedy_policy_itself():
    agent = _Agent()
    assert evaluation_policy(agent, TrainConfig(), seed=0) == agent.greedy


def test_an_epsilon_protocol_explores_at_its_rate_and_repeats_for_the_same_seed():
    agent = _Agent()
    config = TrainConfig(task=TaskConfig(eval_epsilon=0.5))
    obs = np.zeros((4000, 10), dtype=np.float32)
    first = evaluation_policy(agent, config, seed=3)(obs)
    # Half the steps explore, and 3 of 4 random actions are not the greedy one.
    assert abs((first != 0).mean() - 0.5 * 3 / 4) < 0.03
    assert np.array_equal(evaluation_policy(agent, config, seed=3)(obs), first)
    assert not np.array_equal(evaluation_policy(agent, config, seed=4)(obs), first)


def test_an_epsilon_protocol_leaves_a_policy_that_cannot_leave_home():
    # Staying home greedily never crashes; with every step random the agent wanders off and delivers.
    config = TrainConfig(task=TaskConfig(eval_epsilon=1.0))
    policy = evaluation_policy(_Agent(), config, seed=0)
    assert evaluate(stay_home, EnvConfig(), episodes=10, seed=0).length == 100.0
    assert evaluate(policy, EnvConfig(), episodes=10, seed=0) != evaluate(stay_home, EnvConfig(), 10, 0)


def test_a_delivery_run_that_sees_its_helper_returns_is_scored_on_the_same_episodes_as_its_own_player():
    plain = TrainConfig()
    seeing = dataclasses.replace(plain, learner=dataclasses.replace(plain.learner, helper_returns_input=True))
    mix = np.random.default_rng(0).normal(size=(10, 4))
    seen: list[np.ndarray] = []

    def policy(obs: np.ndarray) -> np.ndarray:
        return np.argmax(obs[:, :10] @ mix, axis=1)

    def seeing_policy(obs: np.ndarray) -> np.ndarray:
        seen.append(obs[:, 10:].copy())
        return policy(obs)

    own = task_episodes(policy, plain, 30, 1_000_000)
    through_returns = task_episodes(seeing_policy, seeing, 30, 1_000_000)
    pd.testing.assert_frame_equal(own, through_returns, check_dtype=False)
    assert own["charges"].sum() > 0 and np.any(np.concatenate(seen) > 0)  # the returns were shown
