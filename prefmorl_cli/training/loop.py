"""`train(config)`: collect trajectories, fit W on TPD pairs, update the DQN — the one loop of a run."""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np
import pandas as pd
import torch

from prefmorl_cli.agents.dqn import DQN, linear_epsilon
from prefmorl_cli.agents.replay_buffer import BATCH_FIELDS, NStepBatch, ReplayBatch, ReplayBuffer
from prefmorl_cli.config import TrainConfig
from prefmorl_cli.preference.helper_budget import BudgetedReward, RewardFn, budgeted_trajectory, helper_budget
from prefmorl_cli.preference.trajectory_buffer import Trajectory, TrajectoryBuffer
from prefmorl_cli.preference.weight_learner import (
    WeightLearner,
    numpy_head_weights,
    numpy_heads,
    numpy_weights,
)
from prefmorl_cli.tasks import (
    Task,
    check_config,
    env_kwargs,
    extra_inputs,
    identity,
    resolve,
    run_shape,
    task_of,
)
from prefmorl_cli.training.evaluation import evaluate_task, evaluation_policy, make_task_env

if TYPE_CHECKING:
    from prefmorl_cli.agents.numpy_ensemble import EnsembleBatch
    from prefmorl_cli.preference.weight_learner import EventSteps, WeightNetwork

#: Steps an episode buffer holds at first when the task's env declares no time limit (it grows).
EPISODE_CAPACITY = 256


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

    def digest(self, learner: bool = True) -> str:
        """The first 16 hex digits of a SHA-256 over the frames and the agent's parameters and Adam
        state, and with `learner` W's parameters and Adam state: equal digests, bit-for-bit equal runs
        (on one kind of CPU, see docs/runs.md#reproducibility)."""
        sha = hashlib.sha256()
        for name, frame in self.frames().items():
            sha.update(name.encode())
            sha.update(pd.util.hash_pandas_object(frame, index=True).values.tobytes())
            sha.update(",".join(frame.columns).encode())
        for key, value in self.agent.state_dict().items():
            sha.update(key.encode())
            sha.update(value.numpy().tobytes() if hasattr(value, "numpy") else repr(value).encode())
        if learner and self.learner is not None:
            for value in self.learner.network.state_dict().values():
                sha.update(value.numpy().tobytes())
            for state in self.learner.optimizer.state_dict()["state"].values():
                for value in state.values():
                    sha.update(value.numpy().tobytes())
        return sha.hexdigest()[:16]


ProgressFn = Callable[[int, dict[str, Any]], None]
"""Called with the env steps done and the latest metrics, so a caller can draw a progress bar."""

CheckpointFn = Callable[[int, "Session"], None]
"""Called with the env steps done and the session every `checkpoint_every` steps, at a point from
which `train(config, resume=session.state_dict())` continues exactly as this run goes on."""
LogFn = Callable[["Session", float, Callable[[], dict[str, float]] | None], None]
"""Called after every batch of env steps with the session, the epsilon it explored with, and (once a
Q update has run) a function giving that last update's `loss` and `q_mean`: a metrics log reads the
records the session has made since its last call (`experiment.tensorboard`). Reading never changes
what the run computes."""


def train(
    config: TrainConfig,
    progress: ProgressFn | None = None,
    checkpoint: CheckpointFn | None = None,
    resume: dict[str, Any] | None = None,
    log: LogFn | None = None,
) -> TrainResult:
    """Train one agent as `config.method` says and return it with its metrics: `train_together`
    with one member.

    With `resume` (a `Session.state_dict()` taken by `checkpoint`), training continues from that
    point and ends exactly as the uninterrupted run would have: same metrics, same parameters.
    `config.dqn.backend` picks the Q-learning arithmetic: "numpy" (fast: `EnsembleQ`) or "torch"
    (the straightforward reference: `TorchQ`).
    """
    return train_together([config], [Hooks(progress, checkpoint, log)], [resume])[0]


@dataclass(frozen=True)
class Hooks:
    """A member's callbacks in `train_together`: progress and checkpoint, as `train` takes them."""

    progress: ProgressFn | None = None
    checkpoint: CheckpointFn | None = None
    log: LogFn | None = None


def train_together(
    configs: Sequence[TrainConfig],
    hooks: Sequence[Hooks] | None = None,
    resume: Sequence[dict[str, Any] | None] | None = None,
) -> list[TrainResult]:
    """The training loop, for one seed or several seeds of one setting in lock-step.

    Every member keeps its own envs, generators, replay and trajectory buffers and W; the loop is
    the same for one member or K, and only how the Q update is done for the K members differs
    (`q_learning`: one NumPy ensemble, or each member's torch DQN in turn). Batching never changes a
    member's numbers: each result is bit for bit what the member gives when trained alone. The
    configs may differ only in their seed (and checkpoint spacing), and resumed members must all
    resume from the same env step.
    """
    check_lockstep(configs)
    hooks = list(hooks) if hooks is not None else [Hooks() for _ in configs]
    sessions = [Session(c) for c in configs]
    for session, state in zip(sessions, resume or [None] * len(configs), strict=True):
        if state is not None:
            session.load_state_dict(state)
    if len({s.env_steps for s in sessions}) != 1:
        raise ValueError("members trained together must resume from the same env step")
    q = q_learning(sessions)
    config, lead = configs[0], sessions[0]
    while lead.env_steps < config.total_steps:
        epsilon = linear_epsilon(lead.env_steps, config.total_steps, config.dqn)
        # Collect: one step of every env, its transitions and finished episodes stored.
        for session, actions in zip(sessions, q.act(sessions, epsilon), strict=True):
            session.collect(actions, epsilon)
        # Fit W on TPD pairs of the stored trajectories, every `episodes_per_round` episodes.
        for session in sessions:
            if session.fit_due():
                session.fit_weights()
        # The due Q updates: num_envs / train_freq per batch of env steps, the fraction carried over.
        if lead.env_steps >= config.dqn.learning_starts:
            due = lead.due_updates + config.num_envs / config.dqn.train_freq
            while due >= 1.0:
                q.update(sessions)
                due -= 1.0
            for session in sessions:
                session.due_updates = due
        # Evaluate on the fixed evaluation episodes when due, checkpoint when due, report.
        evaluating = lead.eval_due()
        for k, (session, hook) in enumerate(zip(sessions, hooks, strict=True)):
            saving = hook.checkpoint is not None and session.checkpoint_due()
            if evaluating or saving:  # the member's torch agent is brought up to date once for both
                q.sync(k, session)
            if evaluating:
                session.evaluate()
            if saving:
                hook.checkpoint(session.env_steps, session)
            if hook.progress is not None:
                hook.progress(session.env_steps, session.latest_eval)
            if hook.log is not None:
                hook.log(session, epsilon, q.last_stats(k))
    for k, session in enumerate(sessions):
        q.sync(k, session)
    return [s.result for s in sessions]


class QLearning(Protocol):
    """How the loop acts and does one Q update for its K members (`TorchQ`, `EnsembleQ`)."""

    def act(self, sessions: Sequence[Session], epsilon: float) -> Sequence[np.ndarray]:
        """Each member's epsilon-greedy actions for its envs' current observations."""
        ...

    def update(self, sessions: Sequence[Session]) -> None:
        """One Q update of every member, each on a batch from its own replay buffer."""
        ...

    def sync(self, k: int, session: Session) -> None:
        """Bring member k's `session.agent` up to date (for evaluation, checkpoints and the result)."""
        ...

    def last_stats(self, k: int) -> Callable[[], dict[str, float]] | None:
        """Member k's last update's `loss` and `q_mean`, as a function (None before any update)."""
        ...


def q_learning(sessions: Sequence[Session]) -> QLearning:
    """The Q update the members' backend does: "numpy" as one ensemble, "torch" member by member."""
    if sessions[0].config.dqn.backend == "numpy":
        return EnsembleQ(sessions)
    return TorchQ(sessions)


class TorchQ:
    """The torch DQN (`agents/dqn.py`), each member's on its own: the reference arithmetic."""

    def __init__(self, sessions: Sequence[Session]) -> None:
        self.stats: list[dict[str, float] | None] = [None] * len(sessions)

    def act(self, sessions: Sequence[Session], epsilon: float) -> list[np.ndarray]:
        return [s.agent.act(s.obs, epsilon, s.explore_rng) for s in sessions]

    def update(self, sessions: Sequence[Session]) -> None:
        for k, s in enumerate(sessions):
            sample = s.sample(s.config.dqn.batch_size, s.reward_fn)
            self.stats[k] = s.agent.update(
                sample.batch, sample.rewards, discounts=sample.discounts, weights=sample.weights
            )
            if sample.slots is not None:
                s.replay.update_priorities(sample.slots, s.agent.last_td())

    def sync(self, k: int, session: Session) -> None:
        pass  # the session's agent is the one trained

    def last_stats(self, k: int) -> Callable[[], dict[str, float]] | None:
        stats = self.stats[k]
        return None if stats is None else (lambda: stats)


class EnsembleQ:
    """The members' Q-networks as one NumPy ensemble (`agents/numpy_ensemble.py`): one batched act
    and one batched update for all K, each member's numbers exactly what it computes alone."""

    def __init__(self, sessions: Sequence[Session]) -> None:
        from prefmorl_cli.agents.numpy_ensemble import QEnsemble

        self.q = QEnsemble.from_agents([s.agent for s in sessions])
        self.rewards = [numpy_reward(s) for s in sessions]
        self.updated = False  # whether there is a last update whose loss a metrics log may read

    def act(self, sessions: Sequence[Session], epsilon: float) -> np.ndarray:
        return self.q.act(np.stack([s.obs for s in sessions]), epsilon, [s.explore_rng for s in sessions])

    def update(self, sessions: Sequence[Session]) -> None:
        batch, slots = sample_together(sessions, self.rewards, sessions[0].config.dqn.batch_size)
        self.q.update(batch)
        self.updated = True
        if slots is not None:
            for session, member_slots, td in zip(sessions, slots, self.q.last_td(), strict=True):
                session.replay.update_priorities(member_slots, td)

    def sync(self, k: int, session: Session) -> None:
        session.agent.load_state_dict(self.q.member_state_dict(k))

    def last_stats(self, k: int) -> Callable[[], dict[str, float]] | None:
        return partial(_member_stats, self.q, k) if self.updated else None


def _member_stats(q: Any, k: int) -> dict[str, float]:
    """Member k's loss and mean Q(s, a) of the ensemble's last update, as `DQN.update` returns them."""
    return {"loss": float(q.last_losses()[k]), "q_mean": float(q.last_q_means()[k])}


def check_lockstep(configs: Sequence[TrainConfig]) -> None:
    """Refuse members that would not step in lock-step: everything but the seed must be equal."""
    if not configs:
        raise ValueError("train_together needs at least one config")
    first = schedule(configs[0])
    for config in configs[1:]:
        if schedule(config) != first:
            raise ValueError("configs trained together may differ only in their seed")


def schedule(config: TrainConfig) -> dict[str, Any]:
    """The config's identity without its seed: what members trained together share."""
    data = identity(config)
    data.pop("seed")
    return data


def sample_together(
    sessions: Sequence[Session], rewards: Sequence[RewardFn], batch_size: int
) -> tuple[EnsembleBatch, list[np.ndarray] | None]:
    """One replay batch per member, each from its own buffer and generator, stacked (K, B, ...).

    Returns the batch of `QEnsemble.update` and, for prioritised replay, each member's sampled
    slots (None for uniform replay), to which the members' TD errors go back after the step.
    """
    from prefmorl_cli.agents.numpy_ensemble import EnsembleBatch

    count = len(sessions)
    # Members sample straight into one stacked batch: stacking K batches afterwards would copy
    # every array twice and cost a call per field.
    replay = sessions[0].replay
    stacked = {
        name: np.empty((count, batch_size, *getattr(replay, name).shape[1:]), getattr(replay, name).dtype)
        for name in BATCH_FIELDS
    }
    dqn = sessions[0].config.dqn
    networks = [getattr(fn, "weight_network", None) for fn in rewards]
    if (
        not dqn.prioritized_replay
        and dqn.n_step == 1
        and all(n is not None and n.inputs != "constant" for n in networks)
    ):
        # Uniform one-step batches, each member's reward its W's (`numpy_reward`): all members'
        # rewards in one pass.
        for k, session in enumerate(sessions):
            session.replay.sample(
                batch_size, session.replay_rng, out=ReplayBatch(**{n: a[k] for n, a in stacked.items()})
            )
        batch = EnsembleBatch(
            obs=stacked["obs"],
            actions=stacked["actions"],
            rewards=rewards_together(networks, stacked["obs"], stacked["actions"], stacked["objectives"]),
            next_obs=stacked["next_obs"],
            terminated=stacked["terminated"],
            truncated=stacked["truncated"],
        )
        return batch, None
    step_rewards = np.empty((count, batch_size), dtype=np.float32)
    discounts: list[np.ndarray | None] = []
    weights: list[np.ndarray | None] = []
    slots: list[np.ndarray | None] = []
    for k, (session, fn) in enumerate(zip(sessions, rewards, strict=True)):
        out = ReplayBatch(**{name: array[k] for name, array in stacked.items()})
        sample = session.sample(batch_size, fn, out=out)
        step_rewards[k] = sample.rewards
        if sample.batch is not out:  # n-step windows are gathered by their own sampler
            for name, array in stacked.items():
                array[k] = getattr(sample.batch, name)
        discounts.append(sample.discounts)
        weights.append(sample.weights)
        slots.append(sample.slots)
    batch = EnsembleBatch(
        obs=stacked["obs"],
        actions=stacked["actions"],
        rewards=step_rewards,
        next_obs=stacked["next_obs"],
        terminated=stacked["terminated"],
        truncated=stacked["truncated"],
        discounts=None if discounts[0] is None else np.stack(discounts),
        sample_weights=None if weights[0] is None else np.stack(weights),
    )
    return batch, None if slots[0] is None else slots  # type: ignore[return-value]


def rewards_together(
    networks: Sequence[WeightNetwork], obs: np.ndarray, actions: np.ndarray, objectives: np.ndarray
) -> np.ndarray:
    """(K, B) float32: member k's rewards sum_i w_i(s, a) r_i under its own W (`networks[k]`) of its
    batch (obs (K, B, obs_dim), actions (K, B), objectives (K, B, n)), bit for bit `numpy_reward`'s.

    Only the rows where some objective fired go through W. Each member's matrix products run on
    its own rows alone, as they do member by member (BLAS rounds a row differently beside other
    rows); the rest (the gathers, the sigmoid, the weighted sums: elementwise, so each element is
    what it is in any array) runs once for all members, in a few calls instead of some twenty each.
    """
    members, size = objectives.shape[:2]
    out = np.zeros(members * size, dtype=np.float32)
    fired = objectives.any(axis=2)
    rows = np.flatnonzero(fired)
    if rows.size:
        ends = np.cumsum(np.count_nonzero(fired, axis=1)).tolist()
        obs, actions = obs.reshape(members * size, -1)[rows], actions.reshape(-1)[rows]
        starts = [0, *ends[:-1]]
        heads = [numpy_heads(n, obs[a:b]) for n, a, b in zip(networks, starts, ends, strict=True) if b > a]
        w = numpy_head_weights(networks[0], np.concatenate(heads), actions)
        out[rows] = (w * objectives.reshape(members * size, -1)[rows]).sum(axis=1, dtype=np.float32)
    return out.reshape(members, size)


def n_step_returns(window: NStepBatch, reward: RewardFn, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Each window's discounted reward sum under `reward` (W's, as it is now) and gamma ** its length."""
    valid = window.valid
    step_rewards = np.zeros(valid.shape, dtype=np.float32)
    step_rewards[valid] = reward(window.obs[valid], window.actions[valid], window.objectives[valid])
    powers = np.float32(gamma) ** np.arange(valid.shape[1], dtype=np.float32)
    returns = (step_rewards * powers).sum(axis=1, dtype=np.float32)
    return returns, (np.float32(gamma) ** window.steps).astype(np.float32)


class WeightReward:
    """The reward the Q update reads under a W: sum_i w_i(s, a) r_i, in NumPy on views of W's parameters.

    W is evaluated only on the transitions where some objective fired, since every weight
    multiplies a zero elsewhere: with sparse events that is a small share of each batch.
    `sample_together` computes the rewards of all members' `weight_network`s in one pass
    (`rewards_together`, the same numbers).
    """

    def __init__(self, network: WeightNetwork) -> None:
        self.weight_network = network

    def __call__(self, obs: np.ndarray, actions: np.ndarray, objectives: np.ndarray) -> np.ndarray:
        out = np.zeros(len(obs), dtype=np.float32)
        rows = np.flatnonzero(objectives.any(axis=1))
        if rows.size:
            w = numpy_weights(self.weight_network, obs[rows], actions[rows])
            out[rows] = (w * objectives[rows]).sum(axis=1, dtype=np.float32)
        return out


def numpy_reward(session: Session) -> RewardFn:
    """The session's reward in NumPy: its W's (`WeightReward`), or its fixed weights'."""
    if session.learner is None:
        return session.reward_fn
    if session.helper_budget is not None:
        return BudgetedReward(WeightReward(session.learner.network), session._budget)
    return WeightReward(session.learner.network)


class Sample(NamedTuple):
    """A replay batch as a Q-learning step takes it (`Session.sample`)."""

    batch: ReplayBatch
    """The sampled transitions (for n-step windows: the last step's next_obs and ends)."""
    rewards: np.ndarray
    """(B,) float32: their rewards under the reward function (m-step returns for n-step windows)."""
    discounts: np.ndarray | None
    """(B,) float32 gamma ** m of n-step windows; None: one-step targets (gamma)."""
    weights: np.ndarray | None
    """(B,) float32 importance weights of prioritised replay; None: uniform."""
    slots: np.ndarray | None
    """The sampled slots of prioritised replay, to give the TD errors back to; None: uniform."""


class Session:
    """Everything a run changes as it trains, built from its config, with a state dict to resume from.

    One seed feeds `SeedSequence(seed).spawn(4)`: one generator each for the envs' seeds,
    exploration, replay sampling and the weight learner; torch is seeded once before the networks
    are built.
    """

    def __init__(self, config: TrainConfig) -> None:
        config = resolve(config)  # what the config leaves open (None) is the task's
        check_config(config)
        self.config = config
        env_rng, self.explore_rng, self.replay_rng, self.learner_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(config.seed).spawn(4)
        )
        torch.manual_seed(config.seed)
        self.objectives = config.objective_indices
        n = config.num_envs
        self.task: Task = task_of(config)
        shape = run_shape(config)  # with the helper returns when the learners see them
        self.objective_names = tuple(self.task.objective_names[i] for i in self.objectives)
        self.envs = make_task_env(config, n, autoreset_mode="SameStep")
        self.agent = DQN(shape.obs_dim, shape.n_actions, config.dqn)
        self.replay = ReplayBuffer(
            config.dqn.buffer_size,
            shape.obs_dim,
            len(self.objectives),
            prioritized=config.dqn.prioritized_replay,
        )
        self.learner: WeightLearner | None = None
        self.trajectories: TrajectoryBuffer | None = None
        if config.method == "pmorl":
            self.learner = WeightLearner(shape.obs_dim, shape.n_actions, len(self.objectives), config.learner)
            self.trajectories = TrajectoryBuffer(
                config.learner.buffer_capacity, config.learner.top_k, retention=config.learner.retention
            )
        self.reward_fn = (
            self.learner.reward if self.learner is not None else fixed_reward(_fixed_weights(config))
        )
        # Helper budgets (pmorl with `learner.helper_budget`): unlimited until a fit sets them.
        self.helper_budget: np.ndarray | None = None
        if self.learner is not None and config.learner.helper_budget:
            self.helper_budget = np.full(len(self.objectives) - 1, np.inf)
            self.reward_fn = BudgetedReward(self.learner.reward, self._budget)
        # `learner.helper_repeats = "unpaid"`: a helper earned again where the episode already was pays 0.
        self.unpaid_repeats = self.learner is not None and config.learner.helper_repeats != "paid"
        self.result = TrainResult(config, self.agent, self.learner)
        self.episodes = EpisodeRecorder(
            n,
            _episode_capacity(config, self.task),
            len(self.objectives),
            obs_dim=shape.obs_dim,
            reward_dim=shape.reward_dim,
            metrics=self.task.episode_record,
        )
        self.obs, _ = self.envs.reset(seed=env_rng.integers(2**31, size=n).tolist())
        self.env_steps = 0
        self.due_updates = 0.0
        self.episodes_since_fit = 0
        self.next_eval = config.eval_every

    def collect(self, actions: np.ndarray, epsilon: float) -> None:
        """Step the envs once; store the transitions, the finished episodes and their trajectories."""
        config, result, objectives = self.config, self.result, list(self.objectives)
        next_obs, reward, terminated, truncated, info = self.envs.step(actions)
        self.env_steps += config.num_envs
        done = terminated | truncated
        # SAME_STEP autoreset: a finished env already shows its next episode; store the true last state.
        final_obs = np.where(done[:, None], info["final_obs"], next_obs) if done.any() else next_obs
        collected = reward[:, objectives]  # a copy (fancy index)
        learned = collected  # what the Q-learner is paid
        if self.unpaid_repeats:
            learned = collected.copy()
            self.episodes.unpay_repeats(self.obs, actions, learned, extra_inputs(config))
        fitted = learned if config.learner.helper_repeats == "unpaid" else collected  # W's trajectories
        self.replay.add(
            obs=self.obs,
            actions=actions,
            objectives=learned,
            next_obs=final_obs,
            terminated=terminated,
            truncated=truncated,
        )
        for episode in self.episodes.record(self.obs, actions, reward, fitted, done, terminated):
            result.episodes.append({"env_step": self.env_steps, "epsilon": epsilon, **episode.metrics})
            if self.trajectories is not None:
                self.trajectories.add(episode.trajectory)
                self.episodes_since_fit += 1
        self.obs = next_obs

    def fit_due(self) -> bool:
        """Whether W (pmorl only) is due a round of fits: `episodes_per_round` episodes since the last."""
        return self.learner is not None and self.episodes_since_fit >= self.config.learner.episodes_per_round

    def fit_weights(self) -> None:
        """One round of W updates on TPD pairs of the stored trajectories; recorded. With helper
        budgets, the budgets are set from the stored trajectories first and W fits their paid rewards."""
        assert self.learner is not None and self.trajectories is not None
        self.episodes_since_fit = 0
        stored = self.trajectories.trajectories
        if self.helper_budget is not None and stored:
            self.helper_budget = helper_budget(stored)
            if self.config.learner.helper_budget_fit:
                stored = [budgeted_trajectory(t, self.helper_budget) for t in stored]
        records = fit_weights(self.learner, stored, self.learner_rng, self.env_steps, self.objective_names)
        self.result.weight_updates.extend(records)

    def _budget(self) -> np.ndarray:
        assert self.helper_budget is not None
        return self.helper_budget

    def sample(self, batch_size: int, reward: RewardFn, out: ReplayBatch | None = None) -> Sample:
        """A replay batch with its rewards under `reward`, per-transition discounts (None: gamma), and
        for prioritised replay the importance weights and the sampled slots (None, None: uniform).

        One-step batches are gathered into `out` when it is given (`ReplayBuffer.sample`); n-step
        windows are not.
        """
        dqn = self.config.dqn
        if dqn.prioritized_replay:  # validate() allows one-step targets only
            batch, slots, weights = self.replay.sample_prioritized(
                batch_size, self.replay_rng, dqn.priority_alpha, self.priority_beta(), out=out
            )
            rewards = reward(batch.obs, batch.actions, batch.objectives)
            return Sample(batch, rewards, discounts=None, weights=weights, slots=slots)
        if dqn.n_step == 1:
            batch = self.replay.sample(batch_size, self.replay_rng, out=out)
            rewards = reward(batch.obs, batch.actions, batch.objectives)
            return Sample(batch, rewards, discounts=None, weights=None, slots=None)
        window = self.replay.sample_n_step(batch_size, self.replay_rng, dqn.n_step, self.config.num_envs)
        returns, discounts = n_step_returns(window, reward, dqn.gamma)
        return Sample(window.batch, returns, discounts=discounts, weights=None, slots=None)

    def priority_beta(self) -> float:
        """Prioritised replay's importance-weight exponent now: priority_beta at step 0, 1 at the end."""
        start = self.config.dqn.priority_beta
        return min(1.0, start + (1.0 - start) * self.env_steps / self.config.total_steps)

    def eval_due(self) -> bool:
        return self.env_steps >= self.next_eval or self.env_steps >= self.config.total_steps

    def evaluate(self) -> None:
        """The current agent on the fixed evaluation episodes, by the task's protocol; recorded."""
        config = self.config
        self.next_eval += config.eval_every
        policy = evaluation_policy(self.agent, config, config.eval_seed)
        summary = evaluate_task(policy, config, config.eval_episodes, config.eval_seed)
        self.result.evals.append({"env_step": self.env_steps, **summary})

    @property
    def latest_eval(self) -> dict[str, Any]:
        return self.result.evals[-1] if self.result.evals else {}

    @property
    def resumable(self) -> bool:
        """Whether the envs can be saved (snapshotted, or rebuilt from their resets and actions:
        `GymVectorEnv` in sync mode), so that a checkpoint resumes the run exactly."""
        return bool(getattr(self.envs, "resumable", hasattr(self.envs, "state_dict")))

    def checkpoint_due(self) -> bool:
        """Whether the last batch of env steps crossed a multiple of `checkpoint_every` (not the last).

        Never for envs that cannot be saved (Gymnasium's async vector API): a run on them starts
        over rather than resume with envs in another state than the uninterrupted run's.
        """
        every = self.config.checkpoint_every
        if self.env_steps >= self.config.total_steps or not self.resumable:
            return False  # the finished run is stored whole instead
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
            **({"helper_budget": self.helper_budget.copy()} if self.helper_budget is not None else {}),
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
        if self.helper_budget is not None:
            self.helper_budget = np.asarray(state["helper_budget"], dtype=np.float64).copy()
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
    learner: WeightLearner,
    stored: Sequence[Trajectory],
    rng: np.random.Generator,
    env_step: int,
    names: Sequence[str],
) -> list[dict[str, Any]]:
    """One round of W updates on the stored trajectories, each record with the mean weight of every
    objective (`names`, in the order the learner sees them) where it fired."""
    if len(stored) < 2:  # no pairs to fit on
        return []
    # The fit and the mean weights read the same concatenated steps: built once per round.
    steps = learner.event_steps(stored)
    records = learner.fit(stored, rng, steps=steps)
    if not records:
        return []
    means = mean_event_weights(learner, steps, names)
    return [{"env_step": env_step, **record, **means} for record in records]


def mean_event_weights(learner: WeightLearner, steps: EventSteps, names: Sequence[str]) -> dict[str, float]:
    """Mean w_i(s, a) over the stored steps where objective i fired (the only steps where w_i matters),
    from the buffer's event steps (`learner.event_steps`).

    Averaging over steps where the objective fired, with the action actually taken, avoids mixing
    in heads for (objective, action) pairs that never fire and so never train.
    """
    if not len(steps.actions):
        return {}
    obs, actions, objectives = steps.obs, steps.actions, steps.objectives
    w = learner.weights(obs, actions)
    means = {}
    for i in range(objectives.shape[1]):
        fired = objectives[:, i] != 0
        means[f"w_{names[i]}"] = float(w[fired, i].mean()) if fired.any() else float("nan")
    return means


class FinishedEpisode:
    __slots__ = ("metrics", "trajectory")

    def __init__(self, metrics: dict[str, Any], trajectory: Trajectory) -> None:
        self.metrics = metrics
        self.trajectory = trajectory


def _episode_capacity(config: TrainConfig, task: Task) -> int:
    """Steps the episode arrays hold at first: the task's bound on episode length, at most
    `EPISODE_CAPACITY` (they grow when an episode runs longer; a long bound costs no memory up front)."""
    limit = task.max_episode_steps(env_kwargs(config))
    return min(limit, EPISODE_CAPACITY) if limit else EPISODE_CAPACITY


class EpisodeRecorder:
    """Per-env arrays of the running episodes, turned into metrics and trajectories when they end.

    `metrics(returns, terminated)` gives a finished episode's task columns from its whole reward
    vector's sums (`Task.episode_record`). The arrays hold `episode_length` steps and grow when an
    episode runs longer.
    """

    def __init__(
        self,
        num_envs: int,
        episode_length: int,
        num_objectives: int,
        *,
        obs_dim: int,
        reward_dim: int,
        metrics: Callable[[np.ndarray, bool], dict[str, Any]],
    ) -> None:
        self.metrics = metrics
        self.obs = np.zeros((num_envs, episode_length, obs_dim), dtype=np.float32)
        self.actions = np.zeros((num_envs, episode_length), dtype=np.int64)
        self.objectives = np.zeros((num_envs, episode_length, num_objectives), dtype=np.float32)
        self.totals = np.zeros((num_envs, reward_dim))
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
            value = np.asarray(state[name])
            if value.shape == getattr(self, name).shape:
                getattr(self, name)[:] = value
            else:  # saved after the arrays grew
                setattr(self, name, value.astype(getattr(self, name).dtype))
        self.count = int(state["count"])

    def _grow(self) -> None:
        """Double the steps the arrays hold (an episode reached their end)."""
        for name in ("obs", "actions", "objectives"):
            array = getattr(self, name)
            setattr(self, name, np.concatenate([array, np.zeros_like(array)], axis=1))

    def unpay_repeats(
        self, obs: np.ndarray, actions: np.ndarray, learned: np.ndarray, extra: int = 0
    ) -> None:
        """Set in place to 0 the positive helper rewards of `learned` (N, k; primary first) of the envs
        whose (obs, action) their running episode already took (exactly, before this step); costs
        stay. The last `extra` inputs of an observation (the learners' own, `extra_inputs`) are not
        compared. Only envs paid some helper reward this step are looked up."""
        dim = obs.shape[1] - extra
        for i in np.flatnonzero((learned[:, 1:] > 0).any(axis=1)):
            t = int(self.length[i])
            earlier = np.flatnonzero(self.actions[i, :t] == actions[i])
            if earlier.size and (self.obs[i, earlier, :dim] == obs[i, :dim]).all(axis=1).any():
                np.minimum(learned[i, 1:], 0.0, out=learned[i, 1:])

    def record(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        reward: np.ndarray,
        learned: np.ndarray,
        done: np.ndarray,
        terminated: np.ndarray,
    ) -> list[FinishedEpisode]:
        """Append a step of every env: its whole reward vector `reward` to the episode's sums (the
        metrics), the learners' objectives `learned` (N, k) to its trajectory; the episodes that
        `done` ends, finished."""
        t = self.length
        if t.max() >= self.obs.shape[1]:
            self._grow()
        self.obs[self._rows, t] = obs
        self.actions[self._rows, t] = actions
        self.objectives[self._rows, t] = learned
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
                **self.metrics(self.totals[i], bool(terminated[i])),
                "length": steps,
            }
            finished.append(FinishedEpisode(metrics, trajectory))
            self.count += 1
            self.totals[i] = 0.0
            self.length[i] = 0
        return finished
