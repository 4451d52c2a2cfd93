"""The task description (`Task`) and the registry of tasks by name."""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
from gymnasium import spaces

from prefmorl_cli.config import EVALUATION_SEED, VALIDATION_SEED, check_section


class TaskError(ValueError):
    """A task or env cannot be used by prefmorl; the message is one line and says what to change."""


@dataclass(frozen=True)
class EnvShape:
    """What the learner's networks need to know about a task's env."""

    obs_dim: int
    n_actions: int
    reward_dim: int


@dataclass(frozen=True)
class Task:
    """What the learner needs to know about an environment, registered by name.

    `make_env(**env_kwargs)` returns one Gymnasium env whose observations are a flat float32 Box,
    whose actions are `Discrete`, and which declares a vector `reward_space` (MO-Gymnasium's
    convention: `step` returns one reward per objective, in the order of `objective_names`).
    """

    name: str
    """The name the task is registered and stored under (`prefmorl train --task NAME`)."""
    make_env: Callable[..., gym.Env]
    """`make_env(**env_kwargs)`: one env (flat float32 Box observations, Discrete actions, vector reward)."""
    objective_names: tuple[str, ...]
    """A name per entry of the reward vector (used in column names: letters, digits and _)."""
    title: str = ""
    """How messages name the task ("Efficient Delivery"); "": its name."""
    primary: int = 0
    """Index of the objective that is the task's own goal; the others may help reach it."""
    helpers: tuple[int, ...] | None = None
    """Default helper objectives given to pmorl; None: every objective but the primary."""
    make_vector_env: Callable[..., Any] | None = None
    """Optional `make_vector_env(num_envs, *, autoreset_mode, **env_kwargs)`: a batched env with the
    semantics of `prefmorl_cli.tasks.vector.GymVectorEnv` (float32 (N, obs) observations, (N, k)
    float32 rewards, SAME_STEP's `info["final_obs"]` as one (N, obs) array). None: Gymnasium's
    vector API over `make_env`."""
    score: str = ""
    """The evaluation-summary column reported as the task's score; "" is the primary return."""
    score_label: str = "primary return"
    """How the score reads on an axis or in a table title ("deliveries per episode")."""
    success: Callable[[np.ndarray, bool], bool] | None = None
    """`success(returns, terminated)`: whether an episode with these per-objective returns succeeded;
    None when the task has no success measure of its own."""
    expert_weights: tuple[float, ...] | None = None
    """The hand-set weights of the expert baseline over (primary, *helpers); None: all ones."""
    expert_helpers: tuple[int, ...] | None = None
    """The objectives beside the primary that the expert weighting is over, when they are not the
    learner's helpers (MiniGrid DoorKey: MiniGrid's own reward, an objective no learner is given);
    None: the helpers."""
    expert_label: str | None = None
    """What the task's own expert weighting is, for labels ("MiniGrid's reward"); None: its weights."""
    eval_seed: int = EVALUATION_SEED
    """First env seed of the evaluation episodes that results are reported on."""
    validation_seed: int = VALIDATION_SEED
    """First env seed of the validation episodes that choices between settings are made on."""
    reference: str | None = None
    """Optional reference player, "module:function" with `function(env_kwargs, episodes, seed)` giving
    its mean score on those episodes (compare's "% of reference")."""
    figure_gamma: float | None = None
    """The discount Figure 3(a) draws the task's runs at (Efficient Delivery: its paper's 0.9); None:
    the one the runs share."""
    reference_label: str = "reference"
    """The reference player's name in tables and figures ("planner")."""
    weight_map: str | None = None
    """Optional "module:function" drawing W over the task's states (`prefmorl plot weights`)."""
    episode_metrics: Callable[[np.ndarray, bool], dict[str, Any]] | None = None
    """Optional `episode_metrics(returns, terminated)`: the task's own columns of an episode record;
    None: `return_<name>` per objective, `success` (where defined) and `terminated`."""
    objective_columns: tuple[str, ...] | None = None
    """With `episode_metrics`: the episode column that holds each objective's return, in order."""
    episode_counts: Mapping[str, str] | None = None
    """Optional evaluation columns read from the batched env's `info` rather than the reward: column
    name -> info key of an (N,) array holding each env's count so far in its episode (of the episode
    that ended, in the step that ends one); an evaluation episode records its last step's value."""
    play_episodes: str | None = None
    """Optional "module:function", `function(policy, env_kwargs, episodes, seed)` giving the frame of
    the task's evaluation episodes played its own way (Efficient Delivery's batched env); None: the
    task's env stepped side by side (`training.evaluation.task_episodes`)."""
    summarise: Callable[[pd.DataFrame], dict[str, float]] | None = None
    """Optional summary of an evaluation's episode frame; None: the mean of every column (booleans
    as rates: `success_rate`, `termination_rate`)."""
    scalar_weights: tuple[float, ...] | None = None
    """Optional weights of the reward vector that give the env's own scalar reward (Gymnasium's
    LunarLander reward: 1, 1, 0.3, 0.03), by which `compare --metric return` sums the returns;
    None: every objective weighs 1."""
    kwargs: type | None = None
    """Optional frozen dataclass of the env kwargs, each field with its `config.domain` (as config
    fields have): a run's env kwargs are checked against it before anything is made; a key it does
    not have is refused. None: the kwargs go to `make_env` unchecked."""
    episode_limit: Callable[..., int | None] | None = None
    """Optional `episode_limit(**env_kwargs)`: the most steps an episode can last with these kwargs
    (n-step targets and W's windows are bounded by it); None, or None returned: no bound."""
    resolve: Callable[[Any], Any] | None = None
    """Optional `resolve(config)`: the run config with what it leaves open filled in the task's own
    way (Efficient Delivery spells helpers and env kwargs as its objectives and env section); None:
    `prefmorl_cli.tasks.resolve`'s defaults."""
    former_identity: Callable[[dict[str, Any]], dict[str, Any]] | None = None
    """Optional: a run config's dict in the layout the task's run ids hashed before the task model
    (Efficient Delivery's); None: that layout's constant sections (`config.FORMER_SECTIONS`)."""
    id_prefix: bool = True
    """Whether the task's run ids start with its label (`minigrid-doorkey-pmorl-...`), so that a listing
    tells runs of different tasks apart; False for a task whose ids were made before there were
    other tasks (Efficient Delivery's `pmorl-obj3-...`), so that no stored id changes."""
    expert_weights_variant: bool = False
    """Whether expert weights other than the defaults' make a variant of a setting (`compare`'s and
    `runs`' variant column: Efficient Delivery's ids hash the default weights on every run); False:
    a run's weights are its task's own, not a setting that varies."""
    planner: str | None = None
    """Optional scripted player, "module:function" with `function(env_kwargs, episodes, seed)` giving
    the frame of its evaluation episodes and the player itself for `playback` (`prefmorl eval
    --planner`); None: the task has none."""
    playback: str | None = None
    """Optional "module:function" drawing one episode, `function(policy, env_kwargs, seed, *, ansi,
    gif, console, planner)` (`prefmorl eval --render ansi`, `--gif`); None: the task has no drawing."""
    upgrade: Callable[[dict[str, Any], Mapping[str, Any]], dict[str, Any]] | None = None
    """Optional `upgrade(config_dict, former)`: a manifest's config stored with the sections of the
    layout before the task model (`former`: `objectives`, `env`), in today's layout; None: they are
    dropped (they were the benchmark's, at its defaults)."""
    alias: Callable[[str, Any], tuple[str, Any] | None] | None = None
    """Optional `alias(path, value)`: the task's own spelling of a setting (Efficient Delivery's
    `objectives` and `env.SETTING`) as a config path and value, or None; refused on other tasks."""
    alias_hints: Mapping[str, Any] | None = None
    """With `alias`: the type of each path it takes (a sweep file reads a list of values by it)."""
    episode_fields: tuple[tuple[str, str], ...] | None = None
    """With `episode_metrics`: its columns and their kinds ("float" or "bool"), in order."""
    packages: tuple[str, ...] = ()
    """Importable modules the env needs beyond prefmorl's own dependencies (checked before a run; their
    versions are recorded in the run's manifest)."""
    extra: str | None = None
    """The pip extra that installs `packages` (`pip install 'prefmorl[EXTRA]'`)."""
    description: str = ""
    """One line for `prefmorl tasks` and the docs."""

    @property
    def score_column(self) -> str:
        """The evaluation-summary column of the score."""
        return self.score or f"return_{self.objective_names[self.primary]}"

    def objective_column(self, index: int) -> str:
        """The episode-record column of objective `index`'s return."""
        if self.objective_columns is not None:
            return self.objective_columns[index]
        return f"return_{self.objective_names[index]}"

    def default_helpers(self) -> tuple[int, ...]:
        """The helpers a setting uses when it names none."""
        if self.helpers is not None:
            return tuple(self.helpers)
        return tuple(i for i in range(len(self.objective_names)) if i != self.primary)

    def expert_objectives(self) -> tuple[int, ...]:
        """The objectives the expert weighting is over when a run names no helpers: primary first."""
        others = self.expert_helpers if self.expert_helpers is not None else self.default_helpers()
        return (self.primary, *others)

    def check_kwargs(self, env_kwargs: Mapping[str, Any]) -> None:
        """ConfigError (path `task.env_kwargs.<key>`) for a kwarg outside the task's declared domain."""
        if self.kwargs is not None:
            check_section(self.kwargs, env_kwargs, "task.env_kwargs", self.name)

    def max_episode_steps(self, env_kwargs: Mapping[str, Any] | None = None) -> int | None:
        """The most steps an episode lasts with these kwargs, or None when the task declares no bound."""
        if self.episode_limit is None:
            return None
        limit = self.episode_limit(**dict(env_kwargs or {}))
        return None if limit is None else int(limit)

    def check_packages(self) -> None:
        """TaskError naming the extra to install when a module the env needs is missing."""
        for module in self.packages:
            if importlib.util.find_spec(module) is None:
                hint = f": pip install 'prefmorl[{self.extra}]'" if self.extra else ""
                raise TaskError(f"task {self.name} needs the {module} package, which is not installed{hint}")

    def env(self, env_kwargs: Mapping[str, Any] | None = None) -> gym.Env:
        """One env of the task, checked to be one prefmorl can learn on."""
        self.check_packages()
        try:
            env = self.make_env(**dict(env_kwargs or {}))
        except TypeError as exc:
            raise TaskError(f"task {self.name}: bad env kwargs ({exc})") from None
        check_env_shape(env, self.name, len(self.objective_names))
        return env

    def shape(self, env_kwargs: Mapping[str, Any] | None = None) -> EnvShape:
        """Observation size, action count and reward size of the task's env with these kwargs."""
        env = self.env(env_kwargs)
        try:
            return env_shape(env)
        finally:
            env.close()

    def episode_columns(self) -> tuple[tuple[str, str], ...]:
        """The task columns of an episode record and their kinds ("float", "bool"), in order."""
        if self.episode_fields is not None:
            return self.episode_fields
        columns = [(f"return_{name}", "float") for name in self.objective_names]
        if self.success is not None:
            columns.append(("success", "bool"))
        return (*columns, ("terminated", "bool"))

    def episode_record(self, returns: np.ndarray, terminated: bool) -> dict[str, Any]:
        """An episode's task columns (between `env` and `length` in the episodes table)."""
        if self.episode_metrics is not None:
            return self.episode_metrics(returns, terminated)
        record: dict[str, Any] = {
            f"return_{name}": float(value) for name, value in zip(self.objective_names, returns, strict=True)
        }
        if self.success is not None:
            record["success"] = bool(self.success(returns, terminated))
        record["terminated"] = bool(terminated)
        return record

    def summary(self, frame: pd.DataFrame) -> dict[str, float]:
        """The evaluation summary of a frame of episode records (`evaluate_episodes`)."""
        if self.summarise is not None:
            return self.summarise(frame)
        out: dict[str, float] = {"episodes": len(frame)}
        for column in frame.columns:
            if column in ("episode", "seed"):
                continue
            values = frame[column]
            name = _RATE_NAMES.get(column, f"{column}_rate") if values.dtype == bool else column
            out[name] = float(values.mean())
        return out


_RATE_NAMES = {"success": "success_rate", "terminated": "termination_rate", "crashed": "crash_rate"}


def env_shape(env: gym.Env) -> EnvShape:
    """The `EnvShape` of a checked env."""
    obs_space, action_space = env.observation_space, env.action_space
    reward_space = env.get_wrapper_attr("reward_space")
    return EnvShape(int(obs_space.shape[0]), int(action_space.n), int(reward_space.shape[0]))


def check_env_shape(env: gym.Env, name: str, reward_dim: int | None = None) -> None:
    """TaskError unless `env` has Discrete actions, a flat float32 Box observation and a vector reward."""
    if not isinstance(env.action_space, spaces.Discrete):
        kind = "continuous" if isinstance(env.action_space, spaces.Box) else "non-discrete"
        raise TaskError(
            f"{name} has a {kind} action space ({env.action_space}); prefmorl's DQN needs Discrete actions"
        )
    obs_space = env.observation_space
    if not (
        isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1 and obs_space.dtype == np.float32
    ):
        raise TaskError(f"{name}: observations must be a flat float32 Box, got {obs_space}")
    try:
        reward_space = env.get_wrapper_attr("reward_space")
    except AttributeError:
        reward_space = None
    if not isinstance(reward_space, spaces.Box) or len(reward_space.shape) != 1:
        raise TaskError(
            f"{name} has a scalar reward; prefmorl needs a vector reward (a Box `reward_space`, "
            "MO-Gymnasium's convention)"
        )
    if reward_dim is not None and reward_space.shape[0] != reward_dim:
        raise TaskError(
            f"{name}: reward_space has {reward_space.shape[0]} objectives, the task names {reward_dim}"
        )


def load_entry_point(entry_point: str) -> Callable[..., Any]:
    """The function named by "module:function"."""
    module, _, attribute = entry_point.partition(":")
    return getattr(importlib.import_module(module), attribute)


_REGISTRY: dict[str, Task] = {}


def find_task(name: str) -> Task | None:
    """The registered task of that name, or None (never builds a Gymnasium task)."""
    return _REGISTRY.get(name)


def registered_tasks() -> tuple[Task, ...]:
    """Every registered task, in registration order."""
    return tuple(_REGISTRY.values())


def register_task(task: Task, *, replace: bool = False) -> Task:
    """Add `task` to the registry under `task.name`; ValueError if the name is taken (unless `replace`)."""
    if not isinstance(task, Task):
        raise TypeError(f"register_task takes a Task, got {type(task).__name__}")
    if not task.name or not all(c.isalnum() or c in "-_." for c in task.name):
        raise ValueError(f"task name {task.name!r}: use letters, digits, '-', '_' and '.'")
    if task.name in _REGISTRY and not replace:
        raise ValueError(f"task {task.name!r} is already registered")
    if not task.objective_names:
        raise ValueError(f"task {task.name!r} names no objectives")
    bad = [n for n in task.objective_names if not n.replace("_", "").isalnum()]
    if bad or len(set(task.objective_names)) != len(task.objective_names):
        raise ValueError(
            f"task {task.name!r}: objective names must be distinct words, got {task.objective_names}"
        )
    if not 0 <= task.primary < len(task.objective_names):
        raise ValueError(f"task {task.name!r}: primary {task.primary} is not an objective index")
    count = len(task.objective_names)
    if task.expert_helpers is not None and not all(
        0 <= i < count and i != task.primary for i in task.expert_helpers
    ):
        raise ValueError(f"task {task.name!r}: expert_helpers must be objective indices, not the primary")
    if task.expert_weights is not None and len(task.expert_weights) != len(task.expert_objectives()):
        raise ValueError(
            f"task {task.name!r}: expert_weights needs {len(task.expert_objectives())} values, "
            "one for the primary and each of the expert's helpers"
        )
    _REGISTRY[task.name] = task
    return task


def get_task(name: str) -> Task:
    """The registered task `name`; TaskError naming the registered ones for an unknown name."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise TaskError(f"unknown task {name!r}; choose one of {', '.join(task_names())}") from None


def task_names() -> tuple[str, ...]:
    """The registered task names, in order of registration."""
    return tuple(_REGISTRY)
