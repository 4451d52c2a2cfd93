"""Any Gymnasium env with a vector reward as a task: `prefmorl train --env ID`.

An id in Gymnasium's registry (MO-Gymnasium's ids once it is installed, MiniGrid's once it is)
becomes a `Task` named after the id: observations that are not a flat Box are flattened with
Gymnasium's `FlattenObservation` and cast to float32, the objective names come from a small
table for MO-Gymnasium envs whose reward vector is documented (else `r0`, `r1`, ...), the score
is the primary objective's return.
"""

from __future__ import annotations

import json
import warnings
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import DtypeObservation, FlattenObservation

from prefmorl_cli.tasks.base import Task, TaskError, check_env_shape

#: Reward-vector names of MO-Gymnasium envs, as their docstrings list the objectives.
KNOWN_OBJECTIVES: dict[str, tuple[str, ...]] = {
    "mo-lunar-lander-v3": ("landing", "shaping", "main_fuel", "side_fuel"),
    "mo-mountaincar-v0": ("time", "reverse", "forward"),
    "four-room-v0": ("blue", "green", "red"),
    "resource-gathering-v0": ("enemy", "gold", "diamond"),
    "deep-sea-treasure-v0": ("treasure", "time"),
}


def _landed(returns: np.ndarray, terminated: bool) -> bool:
    """The lunar lander came to rest: its landing objective paid +100 (a crash pays -100)."""
    return bool(returns[0] > 0)


#: Success measures of MO-Gymnasium envs that have one (the share of evaluation episodes with it is
#: `success_rate`); the score stays the primary return.
KNOWN_SUCCESS: dict[str, Any] = {"mo-lunar-lander-v3": _landed}
#: Weights that turn an env's reward vector into its single-objective counterpart's reward: MO-Gymnasium's
#: lunar lander reports the engines' unscaled power, which Gymnasium's LunarLander charges 0.3 and 0.03.
KNOWN_SCALAR_WEIGHTS: dict[str, tuple[float, ...]] = {"mo-lunar-lander-v3": (1.0, 1.0, 0.3, 0.03)}
#: Engines an env runs on beyond the package that registers it (their versions go in the manifest).
KNOWN_ENGINES: dict[str, tuple[str, ...]] = {"mo-lunar-lander-v3": ("Box2D",)}
#: Modules whose versions every manifest records anyway.
_OWN_MODULES = frozenset(("gymnasium", "prefmorl_cli", "builtins", "__main__"))
#: Ids that MO-Gymnasium registers without the "mo-" prefix (so a missing install can be named).
_MO_IDS = {
    "four-room-v0",
    "resource-gathering-v0",
    "deep-sea-treasure-v0",
    "deep-sea-treasure-concave-v0",
    "deep-sea-treasure-mirrored-v0",
    "fishwood-v0",
    "breakable-bottles-v0",
    "fruit-tree-v0",
    "minecart-v0",
    "minecart-deterministic-v0",
    "water-reservoir-v0",
}


def _provider(env_id: str) -> tuple[str, str] | None:
    """(module, pip extra) that registers `env_id`, for the ids whose provider is known."""
    if env_id.startswith("mo-") or env_id in _MO_IDS:
        return "mo_gymnasium", "mo"
    if env_id.startswith("MiniGrid-") or env_id.startswith("BabyAI-"):
        return "minigrid", "minigrid"
    return None


def ensure_registered(env_id: str) -> None:
    """Import the package that registers `env_id`; TaskError naming the extra when it is missing."""
    if not isinstance(env_id, str) or not env_id:
        raise TaskError("env id must be a non-empty string")
    if env_id in gym.registry or ":" in env_id:
        return  # "module:Env-v0" ids import their module in gym.make
    provider = _provider(env_id)
    modules = [provider[0]] if provider else ["mo_gymnasium", "minigrid"]
    for module in modules:
        try:
            __import__(module)
        except ImportError:
            if provider:
                package = module.replace("_", "-")
                raise TaskError(
                    f"env {env_id} needs the {package} package, which is not installed: "
                    f"pip install 'prefmorl[{provider[1]}]'"
                ) from None
    if env_id not in gym.registry:
        raise TaskError(
            f"unknown env id {env_id!r}: not in Gymnasium's registry (register your own env with "
            "gymnasium.register, or pass a factory to the Python API)"
        )


def flat_float_observations(env: gym.Env) -> gym.Env:
    """`env` with its observations as one flat float32 vector (Gymnasium's flatten and dtype wrappers)."""
    space = env.observation_space
    if not (isinstance(space, spaces.Box) and len(space.shape) == 1):
        env = FlattenObservation(env)
    if env.observation_space.dtype != np.float32:
        env = DtypeObservation(env, np.float32)
    return env


def make_gym_env(env_id: str, **env_kwargs: Any) -> gym.Env:
    """`gymnasium.make(env_id, **env_kwargs)` with flat float32 observations; TaskError if it cannot."""
    ensure_registered(env_id)
    try:
        with warnings.catch_warnings():
            # MO-Gymnasium's lunar lander declares float64 bounds on a float32 reward space.
            warnings.filterwarnings("ignore", message=".*precision lowered by casting", category=UserWarning)
            # MO-Gymnasium's make does the same: the passive checker would warn on every vector reward.
            env = gym.make(env_id, disable_env_checker=True, **env_kwargs)
    except gym.error.DependencyNotInstalled as exc:
        # Box2D (the lunar lander) comes with prefmorl's mo extra; other engines name their own install.
        hint = ": pip install 'prefmorl[mo]'" if "box2d" in str(exc).lower() else ""
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise TaskError(f"env {env_id} needs a package that is not installed ({first}){hint}") from None
    except ModuleNotFoundError as exc:
        raise TaskError(f"env {env_id} needs the {exc.name} package, which is not installed") from None
    except (gym.error.Error, TypeError) as exc:
        raise TaskError(
            f"cannot make env {env_id}: {str(exc).splitlines()[0] if str(exc) else exc!r}"
        ) from None
    return flat_float_observations(env)


def gym_task(env_id: str, env_kwargs: dict[str, Any] | None = None) -> Task:
    """The task of Gymnasium id `env_id` (made with `env_kwargs`); TaskError if it cannot be learnt on."""
    return _gym_task(env_id, json.dumps(env_kwargs or {}, sort_keys=True))


@lru_cache(maxsize=64)
def _gym_task(env_id: str, kwargs_json: str) -> Task:
    env = make_gym_env(env_id, **json.loads(kwargs_json))
    try:
        check_env_shape(env, f"env {env_id}")
        dim = int(env.get_wrapper_attr("reward_space").shape[0])
        limit = env.spec.max_episode_steps if env.spec is not None else None
        # The package the env's class comes from, and the engines it declares it runs on.
        home = type(env.unwrapped).__module__.split(".")[0]
    finally:
        env.close()
    packages = tuple(
        dict.fromkeys([*([home] if home not in _OWN_MODULES else []), *KNOWN_ENGINES.get(env_id, ())])
    )
    names = KNOWN_OBJECTIVES.get(env_id)
    known = names is not None and len(names) == dim  # the success and weights read these objectives
    if not known:
        names = tuple(f"r{i}" for i in range(dim))
    return Task(
        name=env_id,
        make_env=lambda **kwargs: make_gym_env(env_id, **kwargs),
        objective_names=names,
        success=KNOWN_SUCCESS.get(env_id) if known else None,
        scalar_weights=KNOWN_SCALAR_WEIGHTS.get(env_id) if known else None,
        episode_limit=lambda **kwargs: limit,
        packages=packages,
        description=f"Gymnasium env {env_id} (vector reward of {dim})",
    )
