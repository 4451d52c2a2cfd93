"""Objective selection, fixed-weight scalarisation, and the Gymnasium registration."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from prefmorl_cli.envs import (
    ENV_ID,
    SCALAR_ENV_ID,
    EfficientDelivery,
    LinearScalarization,
    ScalarDelivery,
    SelectObjectives,
    make_delivery,
)


@pytest.mark.parametrize("render_mode", [None, "ansi", "rgb_array"])
def test_scalarised_env_passes_gymnasium_check_env_without_warnings(render_mode):
    env = gym.make(SCALAR_ENV_ID, render_mode=render_mode, weights=(1.0, 0.5, 0.5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_vector_reward_env_has_a_reward_space_and_returns_arrays():
    env = gym.make(ENV_ID)
    assert env.unwrapped.reward_space.shape == (3,)
    env.reset(seed=0)
    _, reward, *_ = env.step(0)
    assert isinstance(reward, np.ndarray) and reward.shape == (3,) and reward.dtype == np.float32


@pytest.mark.parametrize("objectives", [(0, 1, 2), (0, 1), (0,)])
def test_select_objectives_keeps_only_the_chosen_objectives(objectives):
    env = make_delivery(objectives=objectives)
    assert env.get_wrapper_attr("reward_space").shape == (len(objectives),)
    env.reset(seed=0)
    env.unwrapped.uav, env.unwrapped.accel, env.unwrapped.target = (0, 1), (5, 5), (9, 9)
    _, reward, _, _, info = env.step(3)  # arrives on the station: charging fires
    assert reward.shape == (len(objectives),)
    assert info["objectives"].tolist() == [0.0, 1.0, 0.0]  # the full vector stays in info
    assert reward.tolist() == [0.0, 1.0, 0.0][: len(objectives)]


def test_two_objective_setting_keeps_the_accelerator_in_the_world():
    env = make_delivery(objectives=(0, 1))
    _, info = env.reset(seed=0)
    assert info["accel"] is not None
    env.unwrapped.uav, env.unwrapped.accel = (4, 4), (4, 5)
    _, reward, _, _, info = env.step(1)
    assert info["boost_left"] == 8 and reward.tolist() == [0.0, 0.0]


def test_linear_scalarisation_gives_the_weighted_sum_and_keeps_the_vector():
    env = LinearScalarization(EfficientDelivery(), (1.0, 0.5, 0.25))
    env.reset(seed=0)
    inner = env.unwrapped
    inner.uav, inner.accel, inner.target, inner.boost_left = (4, 4), (4, 5), (4, 6), 1
    _, reward, _, _, info = env.step(1)  # pickup and delivery in one step
    assert reward == pytest.approx(1.25)
    assert info["vector_reward"].tolist() == [1.0, 0.0, 1.0]


def test_scalar_delivery_matches_the_wrapped_weighted_sum():
    plain = ScalarDelivery(weights=(1.0, 0.3), objectives=(0, 1))
    wrapped = make_delivery(objectives=(0, 1), weights=(1.0, 0.3))
    plain.reset(seed=4)
    wrapped.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(500):
        a = int(rng.integers(4))
        p, w = plain.step(a), wrapped.step(a)
        assert p[1] == pytest.approx(w[1]) and np.array_equal(p[0], w[0]) and p[2:4] == w[2:4]
        if p[2] or p[3]:
            plain.reset()
            wrapped.reset()


def test_wrappers_refuse_mismatched_weights_and_objectives():
    with pytest.raises(ValueError, match="weights"):
        LinearScalarization(EfficientDelivery(), (1.0, 0.5))
    with pytest.raises(ValueError, match="objectives"):
        SelectObjectives(EfficientDelivery(), (0, 3))
    with pytest.raises(ValueError, match="weight"):
        ScalarDelivery(weights=(1.0,), objectives=(0, 1))
