"""Frozen configuration dataclasses: one per concern, one `TrainConfig` per run.

The CLI builds a `TrainConfig`, the run store saves `to_dict(config)` verbatim in the run's
manifest, and every later command rebuilds it with `from_dict`, which refuses unknown keys so
that a typo or a stale manifest is an error instead of a silently ignored setting.

Every field declares its domain next to its default (its docstring stays on the line below),
and nowhere else:

    gamma: float = field(default=0.9, metadata=domain(gt=0, le=1))

The type comes from the annotation: `int` refuses bools and floats, `float` takes ints and must be
finite (never NaN, never infinite), `bool` takes only bools, a `Literal` is the list of choices,
`X | None` also takes None, and a tuple checks its length and every item. `domain` adds bounds
(`gt`, `ge`, `lt`, `le`; on a tuple they bound every item), `choices` (the allowed values),
`length=(min, max)` for a variable-length tuple and `finite=False` for a float that may be
infinite. Relations between fields are `Rule`s in the class's `RULES` (paths relative to that
class: `TrainConfig.RULES` relates sections). A new section is a frozen dataclass whose fields
all carry a `domain(...)`, added as a field of `TrainConfig`; `validate` then checks it too.

`validate(config)` checks every field and then every rule before anything touches the runs folder,
and raises `ConfigError` for the first problem. The error keeps the dotted path of the setting
(`dqn.gamma`), and `error.render(name)` words it the way the user wrote it: a CLI flag
(`--gamma must be in (0, 1], got 1.5`) or a sweep file's block and path.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeVar

Method = Literal["pmorl", "dqn", "expert"]
METHODS: tuple[str, ...] = typing.get_args(Method)
Backend = Literal["numpy", "torch"]
BACKENDS: tuple[str, ...] = typing.get_args(Backend)
VectorMode = Literal["sync", "async"]
#: The default task (and the task of every run stored before tasks existed).
DEFAULT_TASK = "efficient-delivery"
#: `TaskConfig.name` of a Gymnasium env given by its id (`prefmorl train --env ID`).
GYM_TASK = "gym"

#: First env seed of the evaluation episodes every reported result is measured on.
EVALUATION_SEED = 1_000_000
#: First env seed of the validation episodes that choices between settings are made on (best-fixed),
#: so that the reported numbers are never those the choice was made with.
VALIDATION_SEED = 2_000_000

#: Largest int a stored table column (int64) or a seed holds.
INT64_MAX = 2**63 - 1
#: Most env steps a run may take (years of training at this code's speed).
MAX_STEPS = 10_000_000_000
#: Most episodes one evaluation plays (they are stepped together, one env each).
MAX_EPISODES = 100_000


@dataclass(frozen=True)
class Domain:
    """The values a config field may take beyond its annotated type; see the module docstring."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[Any, ...] | None = None
    length: tuple[int, int] | None = None
    finite: bool = True


def domain(**bounds: Any) -> dict[str, Domain]:
    """Field metadata declaring the field's domain: `field(default=..., metadata=domain(ge=1))`."""
    return {"domain": Domain(**bounds)}


@dataclass(frozen=True)
class Rule:
    """A relation between fields of one config class: `holds(*values)` must be true.

    `paths` are the fields it reads (relative to the class that declares the rule), the first being
    the one blamed; `says` completes "<first setting> ...", with `{n1}` the name of the second
    setting as the user wrote it, `{v0}` and `{v1}` their values (and so on).
    """

    paths: tuple[str, ...]
    holds: Callable[..., bool]
    says: str


class ConfigError(ValueError):
    """A setting outside its domain. `path` is its dotted path in `TrainConfig` (`dqn.gamma`).

    `str(error)` names settings by that path (as the Python API and sweep files spell them);
    `render(name)` by `name(path)`, e.g. the CLI flag.
    """

    def __init__(self, path: str, says: str, refs: Mapping[str, str] | None = None) -> None:
        self.path, self.says, self.refs = path, says, dict(refs or {})
        super().__init__(self.render(lambda p: p))

    def render(self, name: Callable[[str], str]) -> str:
        """The one-line message with every setting named by `name(dotted path)`."""
        names = {key: name(path) for key, path in self.refs.items()}
        return f"{name(self.path)} {self.says.format(**names)}"


def show(value: Any) -> str:
    """A value as a message shows it: a tuple as `a,b` (as the CLI takes it), a str quoted."""
    if isinstance(value, tuple | list):
        return ",".join(show(v) for v in value)
    if isinstance(value, str):
        return repr(value)
    return str(value)


def _bound(value: float) -> str:
    return f"{value:,}" if isinstance(value, int) and abs(value) >= 10_000 else f"{value:g}"


def _range_text(d: Domain, value: float) -> str:
    """The bounds `value` breaks: both as an interval when they are small, else the one it breaks."""
    low = d.gt if d.gt is not None else d.ge
    high = d.lt if d.lt is not None else d.le
    if low is not None and high is not None and abs(high) < 10_000:
        left = "(" if d.gt is not None else "["
        right = ")" if d.lt is not None else "]"
        return f"in {left}{_bound(low)}, {_bound(high)}{right}"
    if low is not None and not _in_range(value, dataclasses.replace(d, lt=None, le=None)):
        return f"{'>' if d.gt is not None else '>='} {_bound(low)}"
    return f"{'<' if d.lt is not None else '<='} {_bound(high)}"


def _in_range(value: float, d: Domain) -> bool:
    return not (
        (d.gt is not None and not value > d.gt)
        or (d.ge is not None and not value >= d.ge)
        or (d.lt is not None and not value < d.lt)
        or (d.le is not None and not value <= d.le)
    )


_KIND = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def _requirement(hint: Any, d: Domain, value: Any) -> str | None:
    """What `value` fails to be for type `hint` in domain `d` ("must be ..."), or None if it fits."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        hint = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Literal:
        ok = value in args and not isinstance(value, bool)
        return None if ok else f"must be one of {', '.join(map(str, args))}"
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    else:
        ok = isinstance(value, typing.get_origin(hint) or hint)  # dict[str, Any]: a dict
    if not ok:
        return f"must be {_KIND.get(hint, getattr(hint, '__name__', str(hint)))}"
    if hint is float and (math.isnan(value) or (d.finite and math.isinf(value))):
        return "must be a finite number"
    if d.choices is not None and value not in d.choices:
        return f"must be one of {', '.join(map(show, d.choices))}"
    if hint in (int, float) and not _in_range(value, d):
        return f"must be {_range_text(d, value)}"
    return None


def value_problem(hint: Any, d: Domain, value: Any) -> str | None:
    """Why a field's `value` is outside its type and domain (the text after its name), or None."""
    if d.choices is not None and value in d.choices and not isinstance(value, bool):
        return None  # e.g. None among the choices of a `float | None`
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint):
        if value is None:
            return None  # "not given"
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(inner) == 1 and typing.get_origin(inner[0]) is tuple:
            hint = inner[0]  # an optional sequence: its items are checked as a sequence's
    if typing.get_origin(hint) is not tuple:
        needs = _requirement(hint, d, value)
        if needs is not None and d.choices is not None:
            needs = f"must be one of {', '.join(map(show, d.choices))}"
        return None if needs is None else f"{needs}, got {show(value)}"
    args = typing.get_args(hint)
    kind = _KIND.get(args[0], "a value").split(" ", 1)[1]
    if not isinstance(value, tuple | list):
        return f"must be a list of {kind}s, got {show(value)}"
    fixed = args[-1] is not Ellipsis
    low, high = (len(args), len(args)) if fixed else (d.length or (0, None))
    if len(value) < low or (high is not None and len(value) > high):
        count = str(low) if low == high else f"{low} to {high}" if high is not None else f"at least {low}"
        return f"must hold {count} value{'' if high == 1 else 's'}, got {show(value) or 'none'}"
    item_domain = dataclasses.replace(d, length=None)
    for item in value:
        needs = _requirement(args[0], item_domain, item)
        if needs is not None:
            return f"values {needs.replace('must be', 'must each be', 1)}, got {show(value)}"
    return None


def _check(config: Any, prefix: str) -> None:
    cls = type(config)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(config):
        path = prefix + f.name
        value = getattr(config, f.name)
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, hint):
                raise ConfigError(path, f"must be a {hint.__name__}, got {type(value).__name__}")
            _check(value, f"{path}.")
            continue
        problem = value_problem(hint, f.metadata.get("domain", Domain()), value)
        if problem:
            raise ConfigError(path, problem)
    for rule in getattr(cls, "RULES", ()):
        values = [_get(config, p) for p in rule.paths]
        if not rule.holds(*values):
            refs = {f"n{i}": prefix + p for i, p in enumerate(rule.paths)}
            text = rule.says.format(
                **{f"n{i}": f"{{n{i}}}" for i in range(len(values))},
                **{f"v{i}": show(v) for i, v in enumerate(values)},
            )
            raise ConfigError(prefix + rule.paths[0], text, refs)


def check_section(cls: type, values: Any, path: str, owner: str = "") -> None:
    """ConfigError unless `values` (some of the fields of dataclass `cls`, by name) are each in their
    field's domain and the section they make (the others at their defaults) keeps `cls.RULES`;
    errors name the setting `path.<field>`. A name `cls` has no field of is refused."""
    where = f" on {owner}" if owner else ""
    if not isinstance(values, Mapping):
        raise ConfigError(path, f"must be a table of settings{where}, got {show(values)}")
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [key for key in values if key not in names]
    if unknown:
        raise ConfigError(path, f"has no setting {str(unknown[0])!r}{where}; it takes {', '.join(names)}")
    hints = typing.get_type_hints(cls)
    section = cls(**{key: _coerce(hints[key], value) for key, value in values.items()})
    _check(section, f"{path}.")


def _get(config: Any, path: str) -> Any:
    for part in path.split("."):
        config = getattr(config, part)
    return config


@dataclass(frozen=True)
class TaskConfig:
    """The task a run learns on (`prefmorl_cli.tasks`); the defaults are Efficient Delivery."""

    name: str = field(default=DEFAULT_TASK, metadata=domain())
    """Registered task to learn on (see docs/tasks.md); "gym" for the Gymnasium env named by --env."""
    env_id: str = field(default="", metadata=domain())
    """Gymnasium id of an env with a vector reward (e.g. mo-lunar-lander-v3); sets the task to "gym"."""
    env_kwargs: dict[str, Any] = field(default_factory=dict, metadata=domain())
    """Keyword arguments of the env (JSON), each checked against the task's declared domain; one not
    given is the task's default (Efficient Delivery's are also spelled --env-SETTING)."""
    primary: int | None = field(default=None, metadata=domain(ge=0, le=1023))
    """Index of the primary objective in the env's reward vector; none: the task's (Efficient
    Delivery's is 0, deliveries)."""
    helpers: tuple[int, ...] | None = field(default=None, metadata=domain(ge=0, le=1023, length=(0, 1024)))
    """Helper objectives given to pmorl and expert, as indices (1,2; "" for none); none: the task's
    default helpers (Efficient Delivery's selections are also spelled --objectives 1|2|3)."""
    eval_epsilon: float = field(default=0.0, metadata=domain(ge=0, le=1))
    """The evaluation protocol, one per task for every method: the share of evaluation steps that take
    a uniformly random action (0: the greedy policy; 0.05: the DQN papers' epsilon-greedy evaluation)."""


@dataclass(frozen=True)
class DQNConfig:
    """Deep Q-learning on the scalarised reward."""

    gamma: float = field(default=0.9, metadata=domain(gt=0, le=1))
    """Discount factor."""
    hidden: tuple[int, ...] = field(default=(64, 64), metadata=domain(ge=1, le=4096, length=(1, 16)))
    """Hidden layer widths of the Q-network MLP."""
    learning_rate: float = field(default=5e-4, metadata=domain(gt=0))
    """Adam step size."""
    batch_size: int = field(default=128, metadata=domain(ge=1, le=65_536))
    """Transitions per gradient step."""
    buffer_size: int = field(default=100_000, metadata=domain(ge=1, le=10_000_000))
    """Replay buffer capacity in transitions."""
    learning_starts: int = field(default=5_000, metadata=domain(ge=0))
    """Env steps collected before the first gradient step."""
    train_freq: int = field(default=4, metadata=domain(ge=1))
    """Env transitions (summed over the batched envs) per gradient step."""
    target_update_interval: int = field(default=1_000, metadata=domain(ge=1))
    """Gradient steps between target-network updates."""
    tau: float = field(default=1.0, metadata=domain(gt=0, le=1))
    """Target update rate: 1.0 is a hard copy every interval, < 1 a Polyak average every interval."""
    double_dqn: bool = field(default=True, metadata=domain())
    """Pick the bootstrap action with the online network (Double DQN)."""
    max_grad_norm: float = field(default=10.0, metadata=domain(gt=0))
    """Gradient-norm clip."""
    epsilon_start: float = field(default=1.0, metadata=domain(ge=0, le=1))
    """Exploration rate at step 0."""
    epsilon_end: float = field(default=0.05, metadata=domain(ge=0, le=1))
    """Exploration rate after the schedule."""
    exploration_fraction: float = field(default=0.4, metadata=domain(ge=0, le=1))
    """Share of the run over which epsilon decays linearly."""
    bootstrap_on_truncation: bool = field(default=False, metadata=domain())
    """Bootstrap at the time limit; only right when the clock is not part of the observation."""
    backend: Backend = field(default="numpy", metadata=domain())
    """Q-learning arithmetic: numpy (fast; seeds of a sweep train as one ensemble) or torch (reference)."""
    n_step: int = field(default=1, metadata=domain(ge=1))
    """Rewards summed into each TD target (n-step return, cut at the episode's end); 1 = one-step."""
    prioritized_replay: bool = field(default=False, metadata=domain())
    """Sample transitions in proportion to |TD error|^alpha instead of uniformly, with importance
    weights (proportional prioritised replay, Schaul et al. 2016); one-step targets only."""
    priority_alpha: float = field(default=0.6, metadata=domain(ge=0))
    """How strongly priorities skew replay sampling: 0 = uniform, 1 = proportional to |TD error|."""
    priority_beta: float = field(default=0.4, metadata=domain(ge=0, le=1))
    """Importance-weight exponent of prioritised replay at step 0, annealed linearly to 1 at the end
    of the run (1 undoes the sampling bias fully)."""

    RULES: ClassVar[tuple[Rule, ...]] = (
        Rule(("learning_starts", "batch_size"), lambda starts, batch: starts >= batch,
             "must be >= {n1} ({v1}), got {v0}"),
        Rule(("buffer_size", "batch_size"), lambda size, batch: size >= batch,
             "must be >= {n1} ({v1}), got {v0}"),
        Rule(("prioritized_replay", "n_step"), lambda prioritized, n: not prioritized or n == 1,
             "needs one-step targets, got {n1} {v1}"),
    )  # fmt: skip


@dataclass(frozen=True)
class LearnerConfig:
    """The trajectory buffer and the weight network W(s, a) fitted on TPD pairs."""

    hidden: tuple[int, ...] = field(default=(64, 64), metadata=domain(ge=1, le=4096, length=(1, 16)))
    """Hidden layer widths of the weight MLP."""
    learning_rate: float = field(default=1e-3, metadata=domain(gt=0))
    """Adam step size."""
    buffer_capacity: int = field(default=300, metadata=domain(ge=1, le=1_000_000))
    """Trajectories kept (M)."""
    top_k: int = field(default=100, metadata=domain(ge=1))
    """Best trajectories by TPD rank that are never evicted (K); the rest are first in, first out."""
    episodes_per_round: int = field(default=10, metadata=domain(ge=1))
    """New finished episodes between two rounds of W updates."""
    updates_per_round: int = field(default=20, metadata=domain(ge=1))
    """W gradient steps per round."""
    pairs_per_update: int = field(default=64, metadata=domain(ge=1, le=65_536))
    """TPD pairs drawn from the buffer per W gradient step."""
    holdout_fraction: float = field(default=0.25, metadata=domain(ge=0, lt=1))
    """Share of each update's pairs held out to report accuracy."""
    incomparable_label: float | None = field(default=None, metadata=domain(choices=(None, 0.5)))
    """Label of pairs that neither dominates: None skips them, 0.5 keeps them as a tie."""
    weight_inputs: Literal["state-action", "state", "constant"] = field(
        default="state-action", metadata=domain()
    )
    """What W sees: state-action = W(s, a) (the paper), state = W(s), constant = one learned vector."""
    retention: Literal["topk", "fifo"] = field(default="topk", metadata=domain())
    """Trajectory buffer eviction: topk protects the top_k best (the paper), fifo drops the oldest."""
    comparison: Literal["tpd", "primary"] = field(default="tpd", metadata=domain())
    """Pair labels: tpd breaks primary ties by Pareto dominance (the paper); primary: a tie is unlabelled."""
    tie_break: Literal["everywhere", "above-worst"] = field(default="above-worst", metadata=domain())
    """Where TPD's Pareto tie-break orders two trajectories of equal primary return: everywhere (the
    paper), or above-worst: not at the lowest primary return of the pairs drawn, so that among
    failures more helper reward (a farmed helper) is never preferred."""
    weight_output: Literal["sigmoid", "clipped"] = field(default="sigmoid", metadata=domain())
    """W's output: sigmoid (the paper; never exactly 0 or 1) or clipped, (1 + 2 m) sigmoid - m clipped
    to [0, 1] with m = 0.1, which reaches 0 exactly (a farmed helper can be paid nothing) and keeps
    the sigmoid's gradient where it clips, so a weight at 0 can rise again."""
    helper_returns_input: bool = field(default=False, metadata=domain())
    """Whether W and the Q-network see, beside the observation, how much of each helper's reward
    (its positive part) the episode has collected so far, as x / (1 + x): the first opening of a
    door and the fifth are then different inputs, and Q knows which one it is paid for."""
    helper_budget: bool = field(default=False, metadata=domain())
    """Whether a helper's reward in an episode is paid only up to what the stored trajectory of the
    best primary return collected (the least among ties), in the Q-learner's reward and in W's fit:
    what the primary did not need pays 0 (`preference.helper_budget`). Needs helper_returns_input."""
    helper_budget_fit: bool = field(default=True, metadata=domain())
    """With helper_budget: whether W is also fitted on the budgeted rewards (true), or on the
    trajectories' rewards as collected while only the Q-learner's reward is capped (false)."""
    helper_repeats: Literal["paid", "unpaid", "unpaid-to-q"] = field(default="paid", metadata=domain())
    """A helper's reward earned at a state-action pair its episode was already at: paid (the paper);
    unpaid: the Q-learner and W's fit see 0 for it (its positive part; costs stay), so an episode
    that comes back to where it was is paid nothing again for going round (a cycle pays nothing, as
    with potential-based shaping), whatever W's weight; unpaid-to-q: 0 in the Q-learner's reward
    only, W fitted on the helpers as collected. Where no state repeats within an episode (a clock in
    the observation, continuous states) everything is paid as before."""
    repeat_input: bool = field(default=False, metadata=domain())
    """Whether W and the Q-network also see, after the observation, whether the episode was already at
    this observation (1) or not (0): a state the episode comes back to is then another input than its
    first visit, so that W can price a repeat apart and Q can tell a repeat that is not paid."""
    weight_decay: float = field(default=0.0, metadata=domain(ge=0))
    """L2 penalty on W's parameters (torch Adam's weight_decay: added to the gradient)."""
    label_smoothing: float = field(default=0.0, metadata=domain(ge=0, lt=0.5))
    """Pulls each pair label toward 1/2 by this much (y -> y (1 - 2 e) + e), so no weight saturates."""
    helper_weight_max: float = field(default=1.0, metadata=domain(gt=0))
    """Upper end of every helper objective's weight (the primary's stays in [0, 1]); the paper's is 1."""
    return_scale: float = field(default=1.0, metadata=domain(gt=0))
    """Multiplies R_hat(a) - R_hat(b) in the Bradley-Terry sigmoid; below 1 a confident order needs a
    larger return gap, so weights that order pairs are pushed further toward their caps."""
    segment_length: int = field(default=0, metadata=domain(ge=0))
    """0: pairs of whole trajectories (the paper). L > 0: pairs of time-aligned windows of L steps
    from a random step t, labelled by TPD of the returns from t to the episode's end; R_hat sums only
    the window, so W must price each event by what it leads to later (a recharge by the deliveries
    it makes possible)."""
    backend: Backend = field(default="torch", metadata=domain())
    """Bradley-Terry fit arithmetic: torch (what every stored result used) or numpy (faster, same steps
    up to float32 rounding)."""

    RULES: ClassVar[tuple[Rule, ...]] = (
        Rule(("top_k", "buffer_capacity"), lambda k, capacity: k <= capacity,
             "must be <= {n1} ({v1}), got {v0}"),
        Rule(("helper_budget", "helper_returns_input"), lambda budget, seen: not budget or seen,
             "needs {n1} true (the budget is read from what the episode collected), got {v1}"),
        Rule(("repeat_input", "helper_budget"), lambda repeat, budget: not (repeat and budget),
             "cannot be true with {n1} (the budget reads the observation's last inputs), got {v1}"),
    )  # fmt: skip


@dataclass(frozen=True)
class TrainConfig:
    """One training run."""

    method: Method = field(default="pmorl", metadata=domain())
    """pmorl: learned weights; dqn: delivery only; expert: fixed hand-set weights."""
    seed: int = field(default=0, metadata=domain(ge=0, le=INT64_MAX))
    """Seeds every generator of the run."""
    total_steps: int = field(default=300_000, metadata=domain(ge=1, le=MAX_STEPS))
    """Env steps, summed over the batched envs."""
    num_envs: int = field(default=8, metadata=domain(ge=1, le=4096))
    """Envs stepped together."""
    expert_weights: tuple[float, ...] | None = field(default=None, metadata=domain(length=(1, 1025)))
    """Weights of the expert method, one per objective: the primary, then each helper (Efficient
    Delivery: delivery, charging, acceleration); none: the task's own weighting."""
    eval_every: int = field(default=25_000, metadata=domain(ge=1))
    """Env steps between greedy evaluations (and one at the end)."""
    eval_episodes: int = field(default=100, metadata=domain(ge=1, le=MAX_EPISODES))
    """Episodes per greedy evaluation."""
    eval_seed: int = field(default=EVALUATION_SEED, metadata=domain(ge=0, le=INT64_MAX))
    """First env seed of the fixed evaluation episodes (seeds eval_seed, eval_seed + 1, ...);
    2,000,000 (the validation episodes) marks a run to choose among (best-fixed), not to report."""
    checkpoint_every: int = field(default=25_000, metadata=domain(ge=1))
    """Env steps between the checkpoints an interrupted run resumes from (results do not depend on it)."""
    vector_env: VectorMode = field(default="sync", metadata=domain())
    """How a task without a NumPy-batched env is stepped: sync (one process) or async (a process per
    env, for slow envs); the results do not depend on it."""
    tensorboard: bool = field(default=False, metadata=domain())
    """Also write the run's metrics as TensorBoard events under its folder while it trains
    (`pip install 'prefmorl[tensorboard]'`); the Parquet tables stay the record, the results do not
    depend on it."""
    task: TaskConfig = field(default_factory=TaskConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)

    @property
    def objective_indices(self) -> tuple[int, ...]:
        """Indices into the env's reward vector of the objectives the learner sees (primary first)."""
        if self.method == "dqn":
            return (self.task.primary,)  # type: ignore[return-value]
        return (self.task.primary, *(self.task.helpers or ()))  # type: ignore[return-value]


#: Fields that decide how a run is stored, never what it computes: left out of the run's identity,
#: so that changing them neither renames a run nor makes a finished one look different.
NON_IDENTITY_FIELDS: tuple[str, ...] = ("checkpoint_every", "vector_env", "tensorboard")

#: Switches added after runs were first stored, with the value that does what the code did before
#: them: left out of the identity at that value, so that adding a switch renames no stored run.
LATER_FIELDS: dict[tuple[str, str], Any] = {
    ("dqn", "n_step"): 1,
    ("task", "eval_epsilon"): 0.0,
    ("dqn", "prioritized_replay"): False,
    ("dqn", "priority_alpha"): 0.6,
    ("dqn", "priority_beta"): 0.4,
    ("learner", "weight_decay"): 0.0,
    ("learner", "label_smoothing"): 0.0,
    ("learner", "helper_weight_max"): 1.0,
    ("learner", "backend"): "torch",
    ("learner", "return_scale"): 1.0,
    ("learner", "segment_length"): 0,
    ("learner", "weight_output"): "sigmoid",
    ("learner", "tie_break"): "everywhere",
    ("learner", "helper_returns_input"): False,
    ("learner", "helper_budget"): False,
    ("learner", "helper_budget_fit"): True,
    ("learner", "helper_repeats"): "paid",
    ("learner", "repeat_input"): False,
}
#: Sections added after runs were first stored, with the values that do what the code did before
#: them: left out of the identity at those values (every run before tasks was Efficient Delivery's).
LATER_SECTIONS: dict[str, dict[str, Any]] = {
    "task": {"name": DEFAULT_TASK, "env_id": "", "env_kwargs": {}, "primary": 0, "helpers": None}
}
#: Settings every run id hashed before the task model (the first benchmark's, on every run whatever
#: its task), with the values a run of a task that gives them no meaning hashed: kept in the identity
#: so that no id changes (a task may give its own, `Task.former_identity`).
FORMER_SECTIONS: dict[str, Any] = {
    "objectives": 3,
    "env": {"size": 10, "station": [0, 0], "episode_length": 100, "battery_capacity": 30,
            "boost_steps": 8, "boost_speed": 2},
}  # fmt: skip
#: Settings that became "not given" (None: the task's own value) after runs were first stored, with the
#: value every run id hashed for them before: a config that leaves one open keeps that id.
FORMER_DEFAULTS: dict[tuple[str, ...], Any] = {
    ("expert_weights",): (1.0, 0.5, 0.5),
    ("task", "primary"): 0,
}


#: W's settings of the method as published: the sigmoid output and the Pareto tie-break everywhere.
PAPER_LEARNER: dict[str, Any] = {
    "learner.weight_output": "sigmoid",
    "learner.tie_break": "everywhere",
    "learner.helper_returns_input": False,
    "learner.helper_budget": False,
    "learner.helper_repeats": "paid",
}

#: Named sets of settings (dotted config paths): `--preset NAME` and `preset = "NAME"` in a sweep
#: start from one, and any setting given as well overrides it. "unfarmable" is the defaults.
PRESETS: dict[str, dict[str, Any]] = {
    # A W a farmed helper cannot buy: two failures are never ordered by how much helper reward they
    # collected, so W's weight of a helper that only failures repeat falls toward 0 (docs/farming.md
    # chose it among four variants on DoorKey's validation episodes).
    "unfarmable": {
        "learner.weight_output": "sigmoid",
        "learner.tie_break": "above-worst",
        "learner.helper_returns_input": False,
        "learner.helper_budget": False,
        "learner.helper_repeats": "paid",
    },
    # The method as published (every stored result of the paper's figures was made with it).
    "paper": dict(PAPER_LEARNER),
    # The levers of sweeps/study.toml whose gains cleared their intervals: a 128x128 Q-network over
    # the paper's settings (round 1), then helper weights up to 4x the delivery's on top of it (round 5).
    "tuned": {**PAPER_LEARNER, "dqn.hidden": (128, 128), "learner.helper_weight_max": 4.0},
    # Round 1's lever alone: the base of rounds 4 and 5 (and what "tuned" was before round 5).
    "wide": {**PAPER_LEARNER, "dqn.hidden": (128, 128)},
}
#: The preset the defaults are (`--preset`'s default).
DEFAULT_PRESET = "unfarmable"


@dataclass(frozen=True)
class Selection:
    """Where a preset was chosen: the runs (method, seeds, episode sets) whose scores kept it."""

    seeds: tuple[int, ...]
    eval_seeds: tuple[int, ...]
    """The episode sets (`eval_seed`) its choice looked at."""
    methods: tuple[str, ...] = ("pmorl",)


#: The provenance of the presets. sweeps/study.toml chose them on the evaluation episodes (its rounds
#: set no eval_seed): `wide` in round 1 on seeds 0-2, `tuned` in round 5 after seeds 3 and 4 were added
#: to decide it. sweeps/study-validation.toml decided both again on seeds 0-4's validation episodes.
#: A run of one on these seeds, evaluated on either episode set, is flattered by the choice (the
#: seeds played a part in it), and `prefmorl compare` marks it.
PRESET_SELECTION: dict[str, Selection] = {
    "wide": Selection(seeds=(0, 1, 2, 3, 4), eval_seeds=(EVALUATION_SEED, VALIDATION_SEED)),
    "tuned": Selection(seeds=(0, 1, 2, 3, 4), eval_seeds=(EVALUATION_SEED, VALIDATION_SEED)),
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


def identity(
    config: TrainConfig, former: Callable[[dict[str, Any]], dict[str, Any]] | None = None
) -> dict[str, Any]:
    """The config as a dict without the fields that cannot change a run's results, in the layout
    every run id has hashed: with `FORMER_SECTIONS`, or what `former(data)` makes of the config's
    dict (the task's own, `prefmorl_cli.tasks.identity`)."""
    data = to_dict(config)
    data = former(data) if former is not None else {**data, **FORMER_SECTIONS}
    return identity_of(data)


def identity_of(data: dict[str, Any]) -> dict[str, Any]:
    """`identity` of a config's dict in the layout run ids hash (a manifest's of an older layout too:
    a field it lacks is one added since, which it left out at its old value)."""
    data = json.loads(json.dumps(data))  # a copy, tuples as lists (as the hash sees them)
    for path, before in FORMER_DEFAULTS.items():
        *parents, last = path
        section = data
        for part in parents:
            section = section.get(part, {})
        if last in section and section[last] is None:
            section[last] = list(before) if isinstance(before, tuple) else before
    for name in NON_IDENTITY_FIELDS:
        data.pop(name, None)
    for (section, name), before in LATER_FIELDS.items():
        if section in data and data[section].get(name, before) == before:
            data[section].pop(name, None)
    for section, before in LATER_SECTIONS.items():
        if data.get(section, before) == before:
            data.pop(section, None)
    if not data["dqn"].get("prioritized_replay", False):
        # Uniform replay never reads them, so they cannot change its results.
        for name in ("priority_alpha", "priority_beta"):
            data["dqn"].pop(name, None)
    if data["method"] != "pmorl":
        # Only pmorl has a W: how it would be fitted cannot change a baseline's results, so a preset
        # that sets a W switch gives its baselines the ids they have without it.
        for section, name in LATER_FIELDS:
            if section == "learner":
                data["learner"].pop(name, None)
    return data


def validate(config: TrainConfig) -> None:
    """Raise ConfigError (a ValueError) for the first setting outside its domain or rule.

    Every field's type and `domain`, then every class's `RULES`, then the task section's own checks
    (`_validate_task`); see the module docstring.
    """
    _check(config, "")
    _validate_task(config)


def _validate_task(config: TrainConfig) -> None:
    """The task section's relations; an index past the env's reward vector is the task's to refuse."""
    task = config.task
    if task.name == GYM_TASK and not task.env_id:
        raise ConfigError("task.env_id", 'must name a Gymnasium id for the task "gym"')
    if task.name != GYM_TASK and task.env_id:
        raise ConfigError(
            "task.name", f'must be "gym" (or left out) for the env {task.env_id!r}, got {task.name!r}'
        )
    # None is "not given" (the task's, `prefmorl_cli.tasks.resolve`): only given values relate.
    if task.helpers is not None and (
        len(set(task.helpers)) != len(task.helpers) or task.primary in task.helpers
    ):
        primary = "" if task.primary is None else f" {task.primary}"
        raise ConfigError(
            "task.helpers",
            f"must be distinct objectives other than the primary{primary}, got {show(task.helpers)}",
        )
    weights = config.expert_weights
    if config.method == "expert" and weights is not None and task.helpers is not None:
        if len(weights) != 1 + len(task.helpers):
            raise ConfigError(
                "expert_weights",
                f"must hold {1 + len(task.helpers)} values, one for the primary and each helper, "
                f"got {show(weights)}",
            )


def to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a config dataclass (tuples become lists)."""
    return dataclasses.asdict(config)


T = TypeVar("T")


def with_former_values(data: dict[str, Any]) -> dict[str, Any]:
    """A stored config's dict with each later field it lacks at the value that does what the code did
    before the field (`LATER_FIELDS`): a manifest written before a default changed keeps its meaning."""
    out = dict(data)
    for (section, name), before in LATER_FIELDS.items():
        if isinstance(out.get(section), dict) and name not in out[section]:
            out[section] = {**out[section], name: list(before) if isinstance(before, tuple) else before}
    return out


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
