"""`bench_sb3`: SB3's DQN and prefmorl's on one budget, scored on the same seeds (needs prefmorl[sb3])."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import pytest
import torch

from prefmorl_cli.bench import LibraryBenchResult, bench_sb3, sb3_dqn_kwargs
from prefmorl_cli.config import DQNConfig
from prefmorl_cli.envs import SCALAR_ENV_ID

sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is the optional extra prefmorl[sb3]")


def test_sb3_is_configured_with_prefmorls_dqn_hyper_parameters() -> None:
    config = DQNConfig()
    model = sb3.DQN("MlpPolicy", gym.make(SCALAR_ENV_ID), seed=0, device="cpu", **sb3_dqn_kwargs(config))
    assert (model.gamma, model.batch_size, model.buffer_size) == (0.9, 128, 100_000)
    assert (model.learning_starts, model.train_freq.frequency, model.gradient_steps) == (5_000, 4, 1)
    # prefmorl updates its target every 1000 gradient steps, one per 4 env steps.
    assert model.target_update_interval == 4_000
    assert model.exploration_schedule(1.0) == 1.0 and model.exploration_schedule(0.0) == 0.05
    assert model.exploration_schedule(0.8) == pytest.approx(1.0 - 0.5 * 0.95)  # halfway through the decay
    assert model.replay_buffer.handle_timeout_termination is False
    linears = [m for m in model.q_net.q_net if hasattr(m, "out_features")]
    assert [m.out_features for m in linears] == [*config.hidden, 4]
    optimizer = model.policy.optimizer
    assert optimizer.param_groups[0]["lr"] == 5e-4 and optimizer.param_groups[0]["eps"] == 1e-8
    assert (
        sb3_dqn_kwargs(dataclasses.replace(config, target_update_interval=10))["target_update_interval"] == 40
    )


def test_bench_sb3_reports_both_trainers_on_the_same_budget_and_evaluation_episodes() -> None:
    threads = torch.get_num_threads()
    results = bench_sb3(steps=800, seed=0, eval_episodes=5, eval_seed=7, threads=1)
    assert torch.get_num_threads() == threads
    assert [r.name for r in results] == ["stable-baselines3 DQN", "prefmorl dqn"]
    for result in results:
        assert isinstance(result, LibraryBenchResult)
        assert result.steps == 800 and result.seconds > 0.0
        assert result.steps_per_second == pytest.approx(800 / result.seconds)
        assert result.evaluation.episodes == 5
        assert 0.0 <= result.deliveries == result.evaluation.deliveries
        row = result.to_dict()
        assert row["name"] == result.name and row["deliveries"] == result.deliveries
