"""Tasks: what the learner needs to know about an environment, registered by name.

A `Task` (see `prefmorl_cli.tasks.base.Task` for every field) says how to make one env (and
optionally a batched one), names the objectives of its reward vector, which one is primary, the
helpers a setting uses by default, the score reported for it and its label, the task's own success
measure, the evaluation and validation seeds, and optional extras (a reference player, a weight-map
figure). `efficient-delivery` and `minigrid-doorkey` (the `minigrid` extra) are registered here;
`--env ID` turns any Gymnasium id with a vector `reward_space` into a task on the fly (`gym_task`).

How to register a task
----------------------
1. Write the env (or a wrapper) so that `make_env(**env_kwargs)` returns a Gymnasium env with
   `Discrete` actions, flat float32 Box observations (wrap dict/image observations, e.g. with
   `flat_float_observations`) and a vector reward declared as `reward_space` (a 1-D Box; `step`
   returns one float per objective). Return fresh arrays and dicts from `reset` and `step`.
2. In `prefmorl_cli/tasks/<name>.py`::

       from prefmorl_cli.tasks.base import Task, register_task

       def make_env(**env_kwargs):
           from mypackage import MyEnv  # import optional packages here, not at module level
           return MyWrapper(MyEnv(**env_kwargs))

       TASK = register_task(Task(
           name="my-task",
           make_env=make_env,
           objective_names=("goal", "key", "door"),   # one per reward entry, in order
           primary=0,
           score="success_rate", score_label="success rate",   # default: the primary return
           success=lambda returns, terminated: bool(returns[0] > 0),
           expert_weights=(1.0, 0.1, 0.1),            # over (primary, *helpers)
           packages=("mypackage",), extra="mypackage", # missing -> "pip install 'prefmorl[mypackage]'"
           description="one line",
       ))

3. Import the module at the bottom of this file (`_BUILTIN`), so that `get_task("my-task")`
   finds it; `prefmorl train --task my-task` and the Python API then work, and `eval`, `compare`
   and `plot` rebuild the task from the run's manifest by its name.

A task without a NumPy-batched env is collected through Gymnasium's vector API
(`tasks.vector.GymVectorEnv`: `SyncVectorEnv`, or `AsyncVectorEnv` with `vector_env="async"`).
"""

from __future__ import annotations

import importlib

from prefmorl_cli.tasks.base import (
    EnvShape,
    Task,
    TaskError,
    check_env_shape,
    env_shape,
    find_task,
    get_task,
    load_entry_point,
    register_task,
    registered_tasks,
    task_names,
)
from prefmorl_cli.tasks.gym_env import flat_float_observations, gym_task, make_gym_env
from prefmorl_cli.tasks.runs import (
    check_config,
    check_task,
    config_from_dict,
    env_kwargs,
    extra_inputs,
    helper_columns,
    identity,
    resolve,
    run_shape,
    sees_helper_returns,
    sees_repeats,
    task_label,
    task_of,
    task_versions,
    unalias,
)
from prefmorl_cli.tasks.vector import (
    VECTOR_MODES,
    GymVectorEnv,
    HelperReturnsObservation,
    RepeatObservation,
    observation_digest,
    squash_returns,
)

#: Modules that register the built-in tasks when imported.
_BUILTIN: tuple[str, ...] = ("prefmorl_cli.tasks.delivery", "prefmorl_cli.tasks.minigrid_doorkey")
for _module in _BUILTIN:
    importlib.import_module(_module)

__all__ = [
    "EnvShape",
    "GymVectorEnv",
    "HelperReturnsObservation",
    "RepeatObservation",
    "Task",
    "TaskError",
    "VECTOR_MODES",
    "check_env_shape",
    "check_config",
    "check_task",
    "config_from_dict",
    "identity",
    "unalias",
    "find_task",
    "registered_tasks",
    "env_kwargs",
    "extra_inputs",
    "helper_columns",
    "resolve",
    "run_shape",
    "sees_helper_returns",
    "sees_repeats",
    "observation_digest",
    "squash_returns",
    "task_label",
    "task_of",
    "task_versions",
    "env_shape",
    "flat_float_observations",
    "get_task",
    "gym_task",
    "load_entry_point",
    "make_gym_env",
    "register_task",
    "task_names",
]
