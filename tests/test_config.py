"""The config's domains: declared on every field, checked by one `validate`, named as the user wrote them."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from prefmorl_cli.config import (
    PRESETS,
    ConfigError,
    DQNConfig,
    LearnerConfig,
    TaskConfig,
    TrainConfig,
    preset_settings,
    validate,
    with_settings,
)
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.tasks import check_config
from prefmorl_cli.tasks.minigrid_doorkey import DoorKeyKwargs

SECTIONS = (TrainConfig, TaskConfig, EnvConfig, DQNConfig, LearnerConfig, DoorKeyKwargs)


def test_every_config_field_declares_its_domain_next_to_its_default():
    for cls in SECTIONS:
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(f.type) or f.name in ("task", "env", "dqn", "learner"):
                continue
            assert "domain" in f.metadata, f"{cls.__name__}.{f.name} has no domain"


def test_the_defaults_and_every_preset_are_inside_their_domains():
    validate(TrainConfig())
    for name in PRESETS:
        validate(with_settings(TrainConfig(), preset_settings(name)))


@pytest.mark.parametrize(
    "config, message",
    [
        (TrainConfig(seed=-1), "seed must be >= 0, got -1"),
        (TrainConfig(total_steps=10**30), "total_steps must be <= 10,000,000,000, got 10"),
        (TrainConfig(eval_every=0), "eval_every must be >= 1, got 0"),
        (TrainConfig(seed=True), "seed must be an integer, got True"),
        (TrainConfig(expert_weights=(1.0, math.nan, 1.0)), "expert_weights values must each be a finite"),
        (TrainConfig(dqn=DQNConfig(learning_rate=math.inf)), "dqn.learning_rate must be a finite number"),
        (TrainConfig(dqn=DQNConfig(tau=0.0)), "dqn.tau must be in (0, 1], got 0.0"),
        (TrainConfig(dqn=DQNConfig(epsilon_start=2.0)), "dqn.epsilon_start must be in [0, 1], got 2.0"),
        (TrainConfig(dqn=DQNConfig(hidden=(0, 0))), "dqn.hidden values must each be in [1, 4096], got 0,0"),
        (
            TrainConfig(learner=LearnerConfig(holdout_fraction=1.5)),
            "learner.holdout_fraction must be in [0, 1)",
        ),
    ],
)
def test_a_value_outside_its_domain_is_one_error_naming_its_dotted_path(config, message):
    with pytest.raises(ConfigError) as error:
        validate(config)
    assert str(error.value).startswith(message) and "\n" not in str(error.value)


@pytest.mark.parametrize(
    "config, path, message",
    [
        (
            TrainConfig(dqn=DQNConfig(batch_size=256, learning_starts=100)),
            "dqn.learning_starts",
            "dqn.learning_starts must be >= dqn.batch_size (256), got 100",
        ),
        (
            TrainConfig(learner=LearnerConfig(top_k=400)),
            "learner.top_k",
            "learner.top_k must be <= learner.buffer_capacity (300), got 400",
        ),
        (
            TrainConfig(task=TaskConfig(env_kwargs={"station": [20, 20]})),
            "task.env_kwargs.station",
            "task.env_kwargs.station must be a cell of the grid: row and col below task.env_kwargs.size "
            "(10), got 20,20",
        ),
        (
            TrainConfig(task=TaskConfig(env_kwargs={"station": [1]})),
            "task.env_kwargs.station",
            "task.env_kwargs.station must hold 2 values, got 1",
        ),
        (
            TrainConfig(dqn=DQNConfig(n_step=101)),
            "dqn.n_step",
            "dqn.n_step must be <= the episode length of efficient-delivery (100), got 101",
        ),
    ],
)
def test_a_broken_relation_blames_its_first_setting_and_names_the_other(config, path, message):
    with pytest.raises(ConfigError) as error:
        check_config(config)  # the config's relations, then the task's (n-step within an episode)
    assert error.value.path == path and str(error.value) == message
    flagged = error.value.render(lambda p: "--" + p.split(".")[-1].replace("_", "-"))
    assert flagged.startswith("--") and "dqn." not in flagged and "env." not in flagged


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_no_float_field_takes_nan_or_infinity(value):
    config = TrainConfig(dqn=DQNConfig(gamma=value))
    if not math.isfinite(value) or not 0 < value <= 1:
        with pytest.raises(ConfigError, match=r"^dqn\.gamma must be"):
            validate(config)
    else:
        validate(config)
