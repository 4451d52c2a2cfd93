"""Frozen configuration dataclasses: one per concern, one `TrainConfig` per run.

The CLI builds a `TrainConfig`, the run store saves `to_dict(config)` verbatim in the run's
manifest, and every later command rebuilds it with `from_dict`, which refuses unknown keys so
that a typo or a stale manifest is an error instead of a silently ignored setting.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

Method = Literal["pmorl", "dqn", "expert"]
METHODS: tuple[str, ...] = typing.get_args(Method)
Backend = Literal["numpy", "torch"]
BACKENDS: tuple[str, ...] = typing.get_args(Backend)

#: The objectives the learner is given for `objectives=1|2|3` (indices into the env's reward vector).
OBJECTIVE_SETS: dict[int, tuple[int, ...]] = {1: (0,), 2: (0, 1), 3: (0, 1, 2)}
OBJECTIVE_NAMES: tuple[str, ...] = ("delivery", "charging", "acceleration")
#: First env seed of the evaluation episodes every reported result is measured on.
EVALUATION_SEED = 1_000_000
#: First env seed of the validation episodes that choices between settings are made on (best-fixed),
#: so that the reported numbers are never those the choice was made with.
VALIDATION_SEED = 2_000_000


@dataclass(frozen=True)
class EnvConfig:
    """The Efficient Delivery world; the defaults are the benchmark."""

    size: int = 10
    """Side of the square grid."""
    station: tuple[int, int] = (0, 0)
    """(row, col) of the charging station."""
    episode_length: int = 100
    """Steps after which an episode is truncated."""
    battery_capacity: int = 30
    """Battery units when full; every step costs one."""
    boost_steps: int = 8
    """Boosted steps granted by an accelerator pickup."""
    boost_speed: int = 2
    """Cells moved per boosted step."""


@dataclass(frozen=True)
class DQNConfig:
    """Deep Q-learning on the scalarised reward."""

    gamma: float = 0.9
    """Discount factor."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the Q-network MLP."""
    learning_rate: float = 5e-4
    """Adam step size."""
    batch_size: int = 128
    """Transitions per gradient step."""
    buffer_size: int = 100_000
    """Replay buffer capacity in transitions."""
    learning_starts: int = 5_000
    """Env steps collected before the first gradient step."""
    train_freq: int = 4
    """Env transitions (summed over the batched envs) per gradient step."""
    target_update_interval: int = 1_000
    """Gradient steps between target-network updates."""
    tau: float = 1.0
    """Target update rate: 1.0 is a hard copy every interval, < 1 a Polyak average every interval."""
    double_dqn: bool = True
    """Pick the bootstrap action with the online network (Double DQN)."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip."""
    epsilon_start: float = 1.0
    """Exploration rate at step 0."""
    epsilon_end: float = 0.05
    """Exploration rate after the schedule."""
    exploration_fraction: float = 0.4
    """Share of the run over which epsilon decays linearly."""
    bootstrap_on_truncation: bool = False
    """Bootstrap at the time limit; only right when the clock is not part of the observation."""
    backend: Backend = "numpy"
    """Q-learning arithmetic: numpy (fast; seeds of a sweep train as one ensemble) or torch (reference)."""
    n_step: int = 1
    """Rewards summed into each TD target (n-step return, cut at the episode's end); 1 = one-step."""
    prioritized_replay: bool = False
    """Sample transitions in proportion to |TD error|^alpha instead of uniformly, with importance
    weights (proportional prioritised replay, Schaul et al. 2016); one-step targets only."""
    priority_alpha: float = 0.6
    """How strongly priorities skew replay sampling: 0 = uniform, 1 = proportional to |TD error|."""
    priority_beta: float = 0.4
    """Importance-weight exponent of prioritised replay at step 0, annealed linearly to 1 at the end
    of the run (1 undoes the sampling bias fully)."""


@dataclass(frozen=True)
class LearnerConfig:
    """The trajectory buffer and the weight network W(s, a) fitted on TPD pairs."""

    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the weight MLP."""
    learning_rate: float = 1e-3
    """Adam step size."""
    buffer_capacity: int = 300
    """Trajectories kept (M)."""
    top_k: int = 100
    """Best trajectories by TPD rank that are never evicted (K); the rest are first in, first out."""
    episodes_per_round: int = 10
    """New finished episodes between two rounds of W updates."""
    updates_per_round: int = 20
    """W gradient steps per round."""
    pairs_per_update: int = 64
    """TPD pairs drawn from the buffer per W gradient step."""
    holdout_fraction: float = 0.25
    """Share of each update's pairs held out to report accuracy."""
    incomparable_label: float | None = None
    """Label of pairs that neither dominates: None skips them, 0.5 keeps them as a tie."""
    weight_inputs: Literal["state-action", "state", "constant"] = "state-action"
    """What W sees: state-action = W(s, a) (the paper), state = W(s), constant = one learned vector."""
    retention: Literal["topk", "fifo"] = "topk"
    """Trajectory buffer eviction: topk protects the top_k best (the paper), fifo drops the oldest."""
    comparison: Literal["tpd", "primary"] = "tpd"
    """Pair labels: tpd breaks primary ties by Pareto dominance (the paper); primary: a tie is unlabelled."""
    weight_decay: float = 0.0
    """L2 penalty on W's parameters (torch Adam's weight_decay: added to the gradient)."""
    label_smoothing: float = 0.0
    """Pulls each pair label toward 1/2 by this much (y -> y (1 - 2 e) + e), so no weight saturates."""
    helper_weight_max: float = 1.0
    """Upper end of every helper objective's weight (the primary's stays in [0, 1]); the paper's is 1."""
    return_scale: float = 1.0
    """Multiplies R_hat(a) - R_hat(b) in the Bradley-Terry sigmoid; below 1 a confident order needs a
    larger return gap, so weights that order pairs are pushed further toward their caps."""
    segment_length: int = 0
    """0: pairs of whole trajectories (the paper). L > 0: pairs of time-aligned windows of L steps
    from a random step t, labelled by TPD of the returns from t to the episode's end; R_hat sums only
    the window, so W must price each event by what it leads to later (a recharge by the deliveries
    it makes possible)."""
    backend: Backend = "torch"
    """Bradley-Terry fit arithmetic: torch (what every stored result used) or numpy (faster, same steps
    up to float32 rounding)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    method: Method = "pmorl"
    """pmorl: learned weights; dqn: delivery only; expert: fixed hand-set weights."""
    objectives: int = 3
    """Objectives given to pmorl: 3 = all, 2 = delivery + charging, 1 = delivery only."""
    seed: int = 0
    """Seeds every generator of the run."""
    total_steps: int = 300_000
    """Env steps, summed over the batched envs."""
    num_envs: int = 8
    """Envs stepped together."""
    expert_weights: tuple[float, ...] = (1.0, 0.5, 0.5)
    """Weights of the expert method, one per objective (delivery, charging, acceleration)."""
    eval_every: int = 25_000
    """Env steps between greedy evaluations (and one at the end)."""
    eval_episodes: int = 100
    """Episodes per greedy evaluation."""
    eval_seed: int = EVALUATION_SEED
    """First env seed of the fixed evaluation episodes (seeds eval_seed, eval_seed + 1, ...);
    2,000,000 (the validation episodes) marks a run to choose among (best-fixed), not to report."""
    checkpoint_every: int = 25_000
    """Env steps between the checkpoints an interrupted run resumes from (results do not depend on it)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)

    @property
    def objective_indices(self) -> tuple[int, ...]:
        """Indices into the env's reward vector of the objectives the learner sees."""
        if self.method == "dqn":
            return OBJECTIVE_SETS[1]
        if self.method == "expert":
            return OBJECTIVE_SETS[len(self.expert_weights)]
        return OBJECTIVE_SETS[self.objectives]


#: Fields that decide how a run is stored, never what it computes: left out of the run's identity,
#: so that changing them neither renames a run nor makes a finished one look different.
NON_IDENTITY_FIELDS: tuple[str, ...] = ("checkpoint_every",)

#: Switches added after runs were first stored, with the value that does what the code did before
#: them: left out of the identity at that value, so that adding a switch renames no stored run.
LATER_FIELDS: dict[tuple[str, str], Any] = {
    ("dqn", "n_step"): 1,
    ("dqn", "prioritized_replay"): False,
    ("dqn", "priority_alpha"): 0.6,
    ("dqn", "priority_beta"): 0.4,
    ("learner", "weight_decay"): 0.0,
    ("learner", "label_smoothing"): 0.0,
    ("learner", "helper_weight_max"): 1.0,
    ("learner", "backend"): "torch",
    ("learner", "return_scale"): 1.0,
    ("learner", "segment_length"): 0,
}


#: Named sets of settings (dotted config paths): `--preset NAME` and `preset = "NAME"` in a sweep
#: start from one, and any setting given as well overrides it. "paper" is the defaults.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    # The levers of sweeps/study.toml whose gains cleared their intervals: a 128x128 Q-network over
    # the paper's settings (round 1), then helper weights up to 4x the delivery's on top of it (round 5).
    "tuned": {"dqn.hidden": (128, 128), "learner.helper_weight_max": 4.0},
    # Round 1's lever alone: the base of rounds 4 and 5 (and what "tuned" was before round 5).
    "wide": {"dqn.hidden": (128, 128)},
}


@dataclass(frozen=True)
class Selection:
    """Where a preset was chosen: the runs (method, seeds, evaluation episodes) whose scores kept it."""

    seeds: tuple[int, ...]
    eval_seed: int
    methods: tuple[str, ...] = ("pmorl",)


#: The provenance of the presets sweeps/study.toml chose (its rounds set no eval_seed, so they were
#: decided on the evaluation episodes): a run of one on these seeds and episodes is flattered by the
#: choice, and `prefmorl compare` marks it. `wide` was kept in round 1 on seeds 0-2; `tuned` in round 5,
#: after seeds 3 and 4 were added to decide it.
PRESET_SELECTION: dict[str, Selection] = {
    "wide": Selection(seeds=(0, 1, 2), eval_seed=EVALUATION_SEED),
    "tuned": Selection(seeds=(0, 1, 2, 3, 4), eval_seed=EVALUATION_SEED),
}


def preset_settings(name: str) -> dict[str, Any]:
    """The settings of preset `name`; ValueError naming the presets for an unknown one."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return dict(PRESETS[name])


def with_settings(config: TrainConfig, settings: dict[str, Any]) -> TrainConfig:
    """`config` with the fields at dotted paths (`dqn.n_step`, `seed`) set (not validated)."""
    data = to_dict(config)
    for path, value in settings.items():
        *parents, last = path.split(".")
        target = data
        for part in parents:
            target = target[part]
        if last not in target:
            raise ValueError(f"unknown setting {path!r}")
        target[last] = list(value) if isinstance(value, tuple) else value
    return from_dict(TrainConfig, data)


def identity(config: TrainConfig) -> dict[str, Any]:
    """The config as a dict without the fields that cannot change a run's results."""
    data = to_dict(config)
    for name in NON_IDENTITY_FIELDS:
        data.pop(name)
    for (section, name), before in LATER_FIELDS.items():
        if data[section][name] == before:
            data[section].pop(name)
    if not config.dqn.prioritized_replay:
        # Uniform replay never reads them, so they cannot change its results.
        for name in ("priority_alpha", "priority_beta"):
            data["dqn"].pop(name, None)
    if config.method != "pmorl":
        # Only pmorl has a W: how it would be fitted cannot change a baseline's results, so a preset
        # that sets a W switch gives its baselines the ids they have without it.
        for section, name in LATER_FIELDS:
            if section == "learner":
                data["learner"].pop(name, None)
    return data


def validate(config: TrainConfig) -> None:
    """Raise ValueError with a one-line message when a setting is out of range."""
    if config.method not in METHODS:
        raise ValueError(f"unknown method {config.method!r}; choose one of {', '.join(METHODS)}")
    if config.objectives not in OBJECTIVE_SETS:
        raise ValueError(f"objectives must be 1, 2 or 3, got {config.objectives}")
    if not 0.0 < config.dqn.gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {config.dqn.gamma}")
    if config.total_steps <= 0:
        raise ValueError(f"steps must be positive, got {config.total_steps}")
    if config.dqn.backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {config.dqn.backend!r}")
    if config.learner.backend not in BACKENDS:
        raise ValueError(f"w_backend must be one of {', '.join(BACKENDS)}, got {config.learner.backend!r}")
    if config.checkpoint_every <= 0:
        raise ValueError(f"checkpoint_every must be positive, got {config.checkpoint_every}")
    if config.dqn.n_step < 1:
        raise ValueError(f"n_step must be at least 1, got {config.dqn.n_step}")
    if not config.dqn.priority_alpha >= 0:
        raise ValueError(f"priority_alpha must be >= 0, got {config.dqn.priority_alpha}")
    if not 0.0 <= config.dqn.priority_beta <= 1.0:
        raise ValueError(f"priority_beta must be in [0, 1], got {config.dqn.priority_beta}")
    if config.dqn.prioritized_replay and config.dqn.n_step > 1:
        raise ValueError(f"prioritized_replay needs one-step targets, got n_step {config.dqn.n_step}")
    if config.learner.weight_decay < 0:
        raise ValueError(f"weight_decay must be >= 0, got {config.learner.weight_decay}")
    if not config.learner.helper_weight_max > 0:
        raise ValueError(f"helper_weight_max must be positive, got {config.learner.helper_weight_max}")
    if not config.learner.return_scale > 0:
        raise ValueError(f"return_scale must be positive, got {config.learner.return_scale}")
    if config.learner.segment_length < 0:
        raise ValueError(f"segment_length must be >= 0, got {config.learner.segment_length}")
    if not 0.0 <= config.learner.label_smoothing < 0.5:
        raise ValueError(f"label_smoothing must be in [0, 0.5), got {config.learner.label_smoothing}")
    if config.num_envs <= 0:
        raise ValueError(f"num_envs must be positive, got {config.num_envs}")
    if config.method == "expert" and len(config.expert_weights) not in OBJECTIVE_SETS:
        raise ValueError("expert_weights needs 1 to 3 values (delivery, charging, acceleration)")
    if not 0 < config.learner.top_k <= config.learner.buffer_capacity:
        raise ValueError("top_k must be in (0, buffer_capacity]")
    if config.learner.incomparable_label not in (None, 0.5):
        raise ValueError("incomparable_label must be None (skip) or 0.5")
    learner_hints = typing.get_type_hints(LearnerConfig)
    for name in ("weight_inputs", "retention", "comparison"):
        # The field's Literal annotation is the one list of choices, for the CLI and this check alike.
        choices, value = typing.get_args(learner_hints[name]), getattr(config.learner, name)
        if value not in choices:
            raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a config dataclass (tuples become lists)."""
    return dataclasses.asdict(config)


T = TypeVar("T")


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Rebuild a config dataclass from `to_dict` output; unknown keys are an error."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown keys {', '.join(unknown)}")
    values = {name: _coerce(hints[name], value) for name, value in data.items()}
    return cls(**values)


def _coerce(hint: Any, value: Any) -> Any:
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value)
    origin = typing.get_origin(hint)
    if origin is tuple and isinstance(value, list | tuple):
        return tuple(value)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            if arg is not type(None) and value is not None:
                return _coerce(arg, value)
    return value
