"""Evaluation on a fixed set of seeded episodes, by the task's protocol, the same for every method.

The protocol is `TaskConfig.eval_epsilon`: 0 plays the greedy policy (Efficient Delivery's, and every
run stored before the setting existed); above 0, each step takes a uniformly random action with that
probability, as the DQN papers evaluate (Dopamine's `dqn_nature.gin`, "Hyperparameters used in Mnih
et al. (2015)": `DQNAgent.epsilon_eval = 0.05`). A greedy policy on MiniGrid's partial view can loop
forever where the same agent with a little noise reaches the goal (docs/other-tasks.md).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any, Protocol

import numpy as np
import pandas as pd

from prefmorl_cli.config import TrainConfig
from prefmorl_cli.envs import DeliveryVectorEnv
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.tasks import (
    GymVectorEnv,
    HelperReturnsObservation,
    RepeatObservation,
    env_kwargs,
    extra_inputs,
    helper_columns,
    load_entry_point,
    observation_digest,
    sees_helper_returns,
    sees_repeats,
    task_of,
)

Policy = Callable[[np.ndarray], np.ndarray]
"""Maps observations (N, 10) to actions (N,)."""


@dataclass(frozen=True)
class EvalSummary:
    """Means over the evaluation episodes."""

    episodes: int
    deliveries: float
    charges: float
    pickups: float
    crash_rate: float
    length: float

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


class Actor(Protocol):
    """What an evaluation plays: a DQN agent's greedy and epsilon-greedy actions."""

    def greedy(self, obs: np.ndarray) -> np.ndarray: ...

    def act(self, obs: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray: ...


def evaluation_policy(agent: Actor, config: TrainConfig, seed: int) -> Policy:
    """The run's task protocol as a policy: `agent.greedy`, or epsilon-greedy at `task.eval_epsilon`.

    The exploring steps draw from a generator seeded by `seed` (the first episode's seed), made anew
    for each evaluation: an evaluation is a function of the agent and its episodes, as a greedy one is.
    """
    epsilon = config.task.eval_epsilon
    if epsilon == 0:
        return agent.greedy
    rng = np.random.default_rng(seed)
    return lambda obs: agent.act(obs, epsilon, rng)


def one_episode_policy(policy: Policy, config: TrainConfig) -> Policy:
    """`policy` fed one episode's observations of the env alone (a drawing's player), with the inputs
    the run's learners also read: the repeat flag (`RepeatObservation`) of the one episode played.
    A run that reads its helper returns is refused (a player does not give it the rewards)."""
    if sees_helper_returns(config):
        raise ValueError("the agent also reads the episode's helper returns (learner.helper_returns_input)")
    if not sees_repeats(config):
        return policy
    seen: set[int] = set()  # as RepeatObservation keys an episode's observations

    def flagged(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        flags = np.empty((len(obs), 1), dtype=np.float32)
        for i, row in enumerate(obs):
            key = observation_digest(row)
            flags[i, 0] = float(key in seen)
            seen.add(key)
        return policy(np.concatenate([obs, flags], axis=1))

    return flagged


def make_env(config: EnvConfig, num_envs: int, **kwargs) -> DeliveryVectorEnv:
    """A batched env with the config's constants (the field names are the constructor's)."""
    return DeliveryVectorEnv(num_envs, **asdict(config), **kwargs)


def make_task_env(config: TrainConfig, num_envs: int, autoreset_mode: str = "SameStep") -> Any:
    """The run's batched env: the task's own (Efficient Delivery's `DeliveryVectorEnv`) or, for a
    task without one, Gymnasium's vector API over its env (`config.vector_env`: sync or async)."""
    task, kwargs = task_of(config), env_kwargs(config)
    if task.make_vector_env is not None:
        venv = task.make_vector_env(num_envs, autoreset_mode=autoreset_mode, **kwargs)
    elif autoreset_mode != "SameStep":
        raise ValueError("tasks collected through Gymnasium's vector API autoreset in SameStep mode")
    else:
        reward_dim = task.shape(kwargs).reward_dim
        venv = GymVectorEnv([partial(task.env, kwargs)] * num_envs, reward_dim, mode=config.vector_env)
    if sees_helper_returns(config):  # the learners' inputs end with the episode's helper returns
        if autoreset_mode != "SameStep":
            raise ValueError("helper returns are observed in SameStep autoreset mode only")
        venv = HelperReturnsObservation(venv, helper_columns(config))
    if sees_repeats(config):  # ... and then with whether the episode was already at the observation
        if autoreset_mode != "SameStep":
            raise ValueError("repeats are observed in SameStep autoreset mode only")
        venv = RepeatObservation(venv)
    return venv


def evaluate_task(policy: Policy, config: TrainConfig, episodes: int, seed: int) -> dict[str, float]:
    """The evaluation summary of the run's task: Efficient Delivery's `EvalSummary`, or the task's
    summary of `task_episodes` (per-objective returns, success where defined, length)."""
    return task_of(config).summary(task_episodes(policy, config, episodes, seed))


def task_episodes(policy: Policy, config: TrainConfig, episodes: int, seed: int) -> pd.DataFrame:
    """One row per episode (seeds `seed`, `seed + 1`, ...) of the run's task, played side by side.

    Efficient Delivery's rows are those of `evaluate_episodes`; another task's have the task's
    episode columns (`Task.episode_record`) and its counts (`Task.episode_counts`). An env's steps
    after its episode ended are not counted.
    """
    task = task_of(config)
    # The task's own player (Efficient Delivery's batched env) shows the env's observations only.
    if task.play_episodes is not None and not extra_inputs(config):
        return load_entry_point(task.play_episodes)(policy, env_kwargs(config), episodes, seed)
    venv = make_task_env(config, episodes)
    try:
        obs, _ = venv.reset(seed=[seed + i for i in range(episodes)])
        totals: np.ndarray | None = None
        running = np.ones(episodes, dtype=bool)
        terminated_at_end = np.zeros(episodes, dtype=bool)
        length = np.zeros(episodes, dtype=np.int64)
        counted = dict(task.episode_counts or {})
        counts = {column: np.zeros(episodes, dtype=np.int64) for column in counted}
        while running.any():
            obs, reward, terminated, truncated, info = venv.step(policy(obs))
            if totals is None:
                totals = np.zeros(reward.shape)
            totals[running] += reward[running]
            for column, key in counted.items():
                counts[column][running] = info[key][running]
            length += running
            terminated_at_end |= running & terminated
            running &= ~(terminated | truncated)
    finally:
        venv.close()
    assert totals is not None
    rows = [
        {
            "episode": i,
            "seed": seed + i,
            **task.episode_record(totals[i], bool(ended)),
            **{column: int(values[i]) for column, values in counts.items()},
            "length": n,
        }
        for i, (n, ended) in enumerate(zip(length.tolist(), terminated_at_end.tolist(), strict=True))
    ]
    return pd.DataFrame(rows)


def evaluate_episodes(
    policy: Policy, env_config: EnvConfig | Mapping[str, Any], episodes: int = 100, seed: int = 1_000_000
) -> pd.DataFrame:
    """One row per episode (seeds `seed`, `seed + 1`, ...): deliveries, charges, pickups, crashed, length.
    `env_config`: the world, or a run's env kwargs."""
    if not isinstance(env_config, EnvConfig):
        env_config = EnvConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in env_config.items()})
    return play_episodes(lambda obs, info, running: policy(obs), env_config, episodes, seed)


def summary_of_episodes(frame: pd.DataFrame) -> dict[str, float]:
    """`summarise` as a dict: Efficient Delivery's evaluation summary (`Task.summarise`)."""
    return summarise(frame).to_dict()


def play_episodes(
    act: Callable[[np.ndarray, dict, np.ndarray], np.ndarray],
    env_config: EnvConfig,
    episodes: int,
    seed: int,
) -> pd.DataFrame:
    """Run one episode per seed side by side in one batched env; `act(obs, info, running)` picks actions.

    An env's steps after its episode ended are not counted, so every player is scored on exactly
    the same episodes.
    """
    venv = make_env(env_config, episodes)
    obs, info = venv.reset(seed=[seed + i for i in range(episodes)])
    totals = np.zeros((episodes, 3))
    running = np.ones(episodes, dtype=bool)
    crashed = np.zeros(episodes, dtype=bool)
    length = np.zeros(episodes, dtype=np.int64)
    while running.any():
        obs, reward, terminated, truncated, info = venv.step(act(obs, info, running))
        totals[running] += reward[running]
        length += running
        crashed |= running & terminated
        running &= ~(terminated | truncated)
    return pd.DataFrame(
        {
            "episode": np.arange(episodes),
            "seed": seed + np.arange(episodes),
            "deliveries": totals[:, 0],
            "charges": totals[:, 1],
            "pickups": totals[:, 2],
            "crashed": crashed,
            "length": length,
        }
    )


def summarise(frame: pd.DataFrame) -> EvalSummary:
    return EvalSummary(
        episodes=len(frame),
        deliveries=float(frame["deliveries"].mean()),
        charges=float(frame["charges"].mean()),
        pickups=float(frame["pickups"].mean()),
        crash_rate=float(frame["crashed"].mean()),
        length=float(frame["length"].mean()),
    )


def early_crash_rate(frame: pd.DataFrame, before: int) -> float:
    """Share of the episodes of `evaluate_episodes` that crashed before step `before` (a crash on a
    later step is counted as a survival: a last-moment crash costs at most a delivery or two)."""
    return float((frame["crashed"] & (frame["length"] < before)).mean())


def evaluate(
    policy: Policy, env_config: EnvConfig, episodes: int = 100, seed: int = 1_000_000
) -> EvalSummary:
    """Greedy evaluation summary over the fixed episodes."""
    return summarise(evaluate_episodes(policy, env_config, episodes, seed))
