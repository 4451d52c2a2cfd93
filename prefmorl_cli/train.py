"""`train(config)`: collect trajectories, fit W on TPD pairs, update the DQN — the one loop of a run."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import torch

from prefmorl_cli.buffer import ReplayBuffer
from prefmorl_cli.config import OBJECTIVE_NAMES, TrainConfig, validate
from prefmorl_cli.dqn import DQN, linear_epsilon
from prefmorl_cli.envs.delivery import OBS_DIM
from prefmorl_cli.evaluate import evaluate, make_env
from prefmorl_cli.trajectories import Trajectory, TrajectoryBuffer
from prefmorl_cli.weights import WeightLearner

N_ACTIONS = 4
RewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class TrainResult:
    """What a run leaves behind: the agent, W (pmorl only) and its metrics as long-lived records."""

    config: TrainConfig
    agent: DQN
    learner: WeightLearner | None
    episodes: list[dict[str, Any]] = field(default_factory=list)
    weight_updates: list[dict[str, Any]] = field(default_factory=list)
    evals: list[dict[str, Any]] = field(default_factory=list)

    def frames(self) -> dict[str, pd.DataFrame]:
        return {
            "episodes": pd.DataFrame(self.episodes),
            "weight_updates": pd.DataFrame(self.weight_updates),
            "evals": pd.DataFrame(self.evals),
        }

    @property
    def final_eval(self) -> dict[str, Any]:
        return self.evals[-1]


ProgressFn = Callable[[int, dict[str, Any]], None]
"""Called with the env steps done and the latest metrics, so a caller can draw a progress bar."""


def train(config: TrainConfig, progress: ProgressFn | None = None) -> TrainResult:
    """Train one agent as `config.method` says and return it with its metrics."""
    validate(config)
    env_rng, explore_rng, replay_rng, learner_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(config.seed).spawn(4)
    )
    torch.manual_seed(config.seed)
    objectives = list(config.objective_indices)
    n = config.num_envs

    envs = make_env(config.env, n, autoreset_mode="SameStep")
    agent = DQN(OBS_DIM, N_ACTIONS, config.dqn)
    replay = ReplayBuffer(config.dqn.buffer_size, OBS_DIM, len(objectives))
    learner, trajectories = None, None
    if config.method == "pmorl":
        learner = WeightLearner(OBS_DIM, N_ACTIONS, len(objectives), config.learner)
        trajectories = TrajectoryBuffer(config.learner.buffer_capacity, config.learner.top_k)
    reward_fn = learner.reward if learner is not None else fixed_reward(_fixed_weights(config))
    result = TrainResult(config, agent, learner)
    episodes = EpisodeRecorder(n, config.env.episode_length, len(objectives))

    obs, _ = envs.reset(seed=env_rng.integers(2**31, size=n).tolist())
    env_steps, due_updates, episodes_since_fit, next_eval = 0, 0.0, 0, config.eval_every
    while env_steps < config.total_steps:
        epsilon = linear_epsilon(env_steps, config.total_steps, config.dqn)
        actions = agent.act(obs, epsilon, explore_rng)
        next_obs, reward, terminated, truncated, info = envs.step(actions)
        env_steps += n
        done = terminated | truncated
        # SAME_STEP autoreset: a finished env already shows its next episode; store the true last state.
        final_obs = np.where(done[:, None], info["final_obs"], next_obs) if done.any() else next_obs
        replay.add(obs, actions, reward[:, objectives], final_obs, terminated, truncated)

        for episode in episodes.record(obs, actions, reward, objectives, done, terminated):
            result.episodes.append({"env_step": env_steps, "epsilon": epsilon, **episode.metrics})
            if trajectories is not None:
                trajectories.add(episode.trajectory)
                episodes_since_fit += 1
        if learner is not None and episodes_since_fit >= config.learner.episodes_per_round:
            episodes_since_fit = 0
            result.weight_updates.extend(fit_weights(learner, trajectories, learner_rng, env_steps))

        if env_steps >= config.dqn.learning_starts:
            due_updates += n / config.dqn.train_freq
            while due_updates >= 1.0:
                batch = replay.sample(config.dqn.batch_size, replay_rng)
                agent.update(batch, reward_fn(batch.obs, batch.actions, batch.objectives))
                due_updates -= 1.0

        if env_steps >= next_eval or env_steps >= config.total_steps:
            next_eval += config.eval_every
            summary = evaluate(agent.greedy, config.env, config.eval_episodes, config.eval_seed)
            result.evals.append({"env_step": env_steps, **summary.to_dict()})
        obs = next_obs
        if progress is not None:
            progress(env_steps, result.evals[-1] if result.evals else {})
    return result


def fixed_reward(weights: np.ndarray) -> RewardFn:
    """The baselines' reward: a constant weighting of the objective vector."""

    def reward(obs: np.ndarray, actions: np.ndarray, objectives: np.ndarray) -> np.ndarray:
        return (objectives @ weights).astype(np.float32)

    return reward


def _fixed_weights(config: TrainConfig) -> np.ndarray:
    if config.method == "expert":
        return np.asarray(config.expert_weights, dtype=np.float32)
    return np.ones(1, dtype=np.float32)  # dqn: delivery only


def fit_weights(
    learner: WeightLearner, trajectories: TrajectoryBuffer, rng: np.random.Generator, env_step: int
) -> list[dict[str, Any]]:
    """One round of W updates, each record with the mean weight of every objective where it fired."""
    records = learner.fit(trajectories.trajectories, rng)
    if not records:
        return []
    means = mean_event_weights(learner, trajectories.trajectories)
    return [{"env_step": env_step, **record, **means} for record in records]


def mean_event_weights(learner: WeightLearner, trajectories: list[Trajectory]) -> dict[str, float]:
    """Mean w_i(s, a) over the stored steps where objective i fired (the only steps where w_i matters).

    Averaging over steps where the objective fired, with the action actually taken, avoids mixing
    in heads for (objective, action) pairs that never fire and so never train.
    """
    events = [t for t in trajectories if t.num_events]
    if not events:
        return {}
    obs = np.concatenate([t.obs for t in events])
    actions = np.concatenate([t.actions for t in events])
    objectives = np.concatenate([t.objectives for t in events])
    w = learner.weights(obs, actions)
    means = {}
    for i in range(objectives.shape[1]):
        fired = objectives[:, i] != 0
        means[f"w_{OBJECTIVE_NAMES[i]}"] = float(w[fired, i].mean()) if fired.any() else float("nan")
    return means


class FinishedEpisode:
    __slots__ = ("metrics", "trajectory")

    def __init__(self, metrics: dict[str, Any], trajectory: Trajectory) -> None:
        self.metrics = metrics
        self.trajectory = trajectory


class EpisodeRecorder:
    """Per-env arrays of the running episodes, turned into metrics and trajectories when they end."""

    def __init__(self, num_envs: int, episode_length: int, num_objectives: int) -> None:
        self.obs = np.zeros((num_envs, episode_length, OBS_DIM), dtype=np.float32)
        self.actions = np.zeros((num_envs, episode_length), dtype=np.int64)
        self.objectives = np.zeros((num_envs, episode_length, num_objectives), dtype=np.float32)
        self.totals = np.zeros((num_envs, 3))
        self.length = np.zeros(num_envs, dtype=np.int64)
        self.count = 0
        self._rows = np.arange(num_envs)

    def record(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        reward: np.ndarray,
        objectives: list[int],
        done: np.ndarray,
        terminated: np.ndarray,
    ) -> list[FinishedEpisode]:
        t = self.length
        self.obs[self._rows, t] = obs
        self.actions[self._rows, t] = actions
        self.objectives[self._rows, t] = reward[:, objectives]
        self.totals += reward
        self.length += 1
        finished = []
        for i in np.flatnonzero(done):
            steps = int(self.length[i])
            trajectory = Trajectory.from_episode(
                self.obs[i, :steps], self.actions[i, :steps], self.objectives[i, :steps]
            )
            metrics = {
                "episode": self.count,
                "env": int(i),
                "deliveries": float(self.totals[i, 0]),
                "charges": float(self.totals[i, 1]),
                "pickups": float(self.totals[i, 2]),
                "crashed": bool(terminated[i]),
                "length": steps,
            }
            finished.append(FinishedEpisode(metrics, trajectory))
            self.count += 1
            self.totals[i] = 0.0
            self.length[i] = 0
        return finished
