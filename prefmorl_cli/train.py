"""`train(config)`: collect trajectories, fit W on TPD pairs, update the DQN — the one loop of a run."""

from __future__ import annotations

import copy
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

CheckpointFn = Callable[[int, "Session"], None]
"""Called with the env steps done and the session every `checkpoint_every` steps, at a point from
which `train(config, resume=session.state_dict())` continues exactly as this run goes on."""


def train(
    config: TrainConfig,
    progress: ProgressFn | None = None,
    checkpoint: CheckpointFn | None = None,
    resume: dict[str, Any] | None = None,
) -> TrainResult:
    """Train one agent as `config.method` says and return it with its metrics.

    With `resume` (a `Session.state_dict()` taken by `checkpoint`), training continues from that
    point and ends exactly as the uninterrupted run would have: same metrics, same parameters.
    """
    s = Session(config)
    if resume is not None:
        s.load_state_dict(resume)
    n, objectives, result = config.num_envs, list(s.objectives), s.result
    while s.env_steps < config.total_steps:
        epsilon = linear_epsilon(s.env_steps, config.total_steps, config.dqn)
        actions = s.agent.act(s.obs, epsilon, s.explore_rng)
        next_obs, reward, terminated, truncated, info = s.envs.step(actions)
        s.env_steps += n
        done = terminated | truncated
        # SAME_STEP autoreset: a finished env already shows its next episode; store the true last state.
        final_obs = np.where(done[:, None], info["final_obs"], next_obs) if done.any() else next_obs
        s.replay.add(s.obs, actions, reward[:, objectives], final_obs, terminated, truncated)

        for episode in s.episodes.record(s.obs, actions, reward, objectives, done, terminated):
            result.episodes.append({"env_step": s.env_steps, "epsilon": epsilon, **episode.metrics})
            if s.trajectories is not None:
                s.trajectories.add(episode.trajectory)
                s.episodes_since_fit += 1
        if s.learner is not None and s.episodes_since_fit >= config.learner.episodes_per_round:
            s.episodes_since_fit = 0
            result.weight_updates.extend(fit_weights(s.learner, s.trajectories, s.learner_rng, s.env_steps))

        if s.env_steps >= config.dqn.learning_starts:
            s.due_updates += n / config.dqn.train_freq
            while s.due_updates >= 1.0:
                batch = s.replay.sample(config.dqn.batch_size, s.replay_rng)
                s.agent.update(batch, s.reward_fn(batch.obs, batch.actions, batch.objectives))
                s.due_updates -= 1.0

        if s.env_steps >= s.next_eval or s.env_steps >= config.total_steps:
            s.next_eval += config.eval_every
            summary = evaluate(s.agent.greedy, config.env, config.eval_episodes, config.eval_seed)
            result.evals.append({"env_step": s.env_steps, **summary.to_dict()})
        s.obs = next_obs
        if checkpoint is not None and s.checkpoint_due() and s.env_steps < config.total_steps:
            checkpoint(s.env_steps, s)
        if progress is not None:
            progress(s.env_steps, result.evals[-1] if result.evals else {})
    return result


class Session:
    """Everything a run changes as it trains, built from its config, with a state dict to resume from.

    One seed feeds `SeedSequence(seed).spawn(4)`: one generator each for the envs' seeds,
    exploration, replay sampling and the weight learner; torch is seeded once before the networks
    are built.
    """

    def __init__(self, config: TrainConfig) -> None:
        validate(config)
        self.config = config
        env_rng, self.explore_rng, self.replay_rng, self.learner_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(config.seed).spawn(4)
        )
        torch.manual_seed(config.seed)
        self.objectives = config.objective_indices
        n = config.num_envs
        self.envs = make_env(config.env, n, autoreset_mode="SameStep")
        self.agent = DQN(OBS_DIM, N_ACTIONS, config.dqn)
        self.replay = ReplayBuffer(config.dqn.buffer_size, OBS_DIM, len(self.objectives))
        self.learner: WeightLearner | None = None
        self.trajectories: TrajectoryBuffer | None = None
        if config.method == "pmorl":
            self.learner = WeightLearner(OBS_DIM, N_ACTIONS, len(self.objectives), config.learner)
            self.trajectories = TrajectoryBuffer(
                config.learner.buffer_capacity, config.learner.top_k, retention=config.learner.retention
            )
        self.reward_fn = (
            self.learner.reward if self.learner is not None else fixed_reward(_fixed_weights(config))
        )
        self.result = TrainResult(config, self.agent, self.learner)
        self.episodes = EpisodeRecorder(n, config.env.episode_length, len(self.objectives))
        self.obs, _ = self.envs.reset(seed=env_rng.integers(2**31, size=n).tolist())
        self.env_steps = 0
        self.due_updates = 0.0
        self.episodes_since_fit = 0
        self.next_eval = config.eval_every

    def checkpoint_due(self) -> bool:
        """Whether the last batch of env steps crossed a multiple of `checkpoint_every`."""
        every = self.config.checkpoint_every
        return self.env_steps // every > (self.env_steps - self.config.num_envs) // every

    def state_dict(self) -> dict[str, Any]:
        """The whole training state as state dicts, arrays and plain values (copies, not views)."""
        generators = {
            name: getattr(self, name).bit_generator.state
            for name in ("explore_rng", "replay_rng", "learner_rng")
        }
        return {
            "env_steps": self.env_steps,
            "due_updates": self.due_updates,
            "episodes_since_fit": self.episodes_since_fit,
            "next_eval": self.next_eval,
            "obs": self.obs.copy(),
            "generators": generators,
            "torch_rng": torch.get_rng_state(),
            "envs": self.envs.state_dict(),
            # Deep copies: a module's state dict shares storage with parameters that keep training.
            "dqn": copy.deepcopy(self.agent.state_dict()),
            "replay": self.replay.state_dict(),
            "weights": copy.deepcopy(self.learner.state_dict()) if self.learner is not None else None,
            "trajectories": self.trajectories.state_dict() if self.trajectories is not None else None,
            "recorder": self.episodes.state_dict(),
            "records": {
                "episodes": list(self.result.episodes),
                "weight_updates": list(self.result.weight_updates),
                "evals": list(self.result.evals),
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env_steps = int(state["env_steps"])
        self.due_updates = float(state["due_updates"])
        self.episodes_since_fit = int(state["episodes_since_fit"])
        self.next_eval = int(state["next_eval"])
        self.obs = np.asarray(state["obs"], dtype=np.float32).copy()
        for name, generator_state in state["generators"].items():
            getattr(self, name).bit_generator.state = generator_state
        torch.set_rng_state(state["torch_rng"])
        self.envs.load_state_dict(state["envs"])
        self.agent.load_state_dict(state["dqn"])
        self.replay.load_state_dict(state["replay"])
        if self.learner is not None and self.trajectories is not None:
            self.learner.load_state_dict(state["weights"])
            self.trajectories.load_state_dict(state["trajectories"])
        self.episodes.load_state_dict(state["recorder"])
        records = state["records"]
        self.result.episodes = [dict(r) for r in records["episodes"]]
        self.result.weight_updates = [dict(r) for r in records["weight_updates"]]
        self.result.evals = [dict(r) for r in records["evals"]]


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

    def state_dict(self) -> dict[str, Any]:
        return {
            "obs": self.obs.copy(),
            "actions": self.actions.copy(),
            "objectives": self.objectives.copy(),
            "totals": self.totals.copy(),
            "length": self.length.copy(),
            "count": self.count,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in ("obs", "actions", "objectives", "totals", "length"):
            getattr(self, name)[:] = np.asarray(state[name])
        self.count = int(state["count"])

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
