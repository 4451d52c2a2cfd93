"""The field's libraries on our env: Stable-Baselines3 trains on it, MO-Gymnasium's wrappers read it.

Each library is an optional extra (`prefmorl[sb3]`, `prefmorl[mo]`); without it its tests skip.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from prefmorl_cli.envs import ENV_ID, SCALAR_ENV_ID
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.training.evaluation import Policy, evaluate_episodes

SB3_REASON = "stable-baselines3 is the optional extra prefmorl[sb3]"
MO_REASON = "mo-gymnasium is the optional extra prefmorl[mo]"


# -- Stable-Baselines3 ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sb3_model():
    sb3 = pytest.importorskip("stable_baselines3", reason=SB3_REASON)
    env = gym.make(SCALAR_ENV_ID)
    model = sb3.DQN(
        "MlpPolicy",
        env,
        seed=0,
        device="cpu",
        learning_starts=500,
        buffer_size=5_000,
        batch_size=32,
        target_update_interval=500,
        policy_kwargs={"net_arch": [32, 32]},
    )
    model.learn(total_timesteps=3_000)
    return model


def greedy(model) -> Policy:
    def policy(obs: np.ndarray) -> np.ndarray:
        actions, _ = model.predict(obs, deterministic=True)
        return np.asarray(actions)

    return policy


def test_sb3_dqn_trains_its_timesteps_on_the_scalar_env(sb3_model) -> None:
    assert sb3_model.num_timesteps == 3_000
    # Gradient steps start after learning_starts, one per train_freq = 4 env steps.
    assert sb3_model._n_updates == pytest.approx((3_000 - 500) / 4, abs=2)
    assert sb3_model.observation_space.shape == (10,)
    assert sb3_model.action_space.n == 4


def test_sb3_greedy_policy_is_scored_by_prefmorls_evaluation(sb3_model) -> None:
    policy = greedy(sb3_model)
    obs = np.random.default_rng(0).random((16, 10), dtype=np.float32)
    actions = policy(obs)
    assert actions.shape == (16,)
    assert np.isin(actions, np.arange(4)).all()

    frame = evaluate_episodes(policy, EnvConfig(), episodes=6, seed=5)
    assert list(frame["seed"]) == [5, 6, 7, 8, 9, 10]
    assert frame["length"].between(1, 100).all()
    assert (frame["deliveries"] >= 0).all()
    # The greedy policy and the seeded episodes are deterministic: scoring it twice agrees.
    assert frame.equals(evaluate_episodes(policy, EnvConfig(), episodes=6, seed=5))


# -- MO-Gymnasium --------------------------------------------------------------------------------------


def rollout(env: gym.Env, seed: int, rng: np.random.Generator) -> tuple[list, list, dict]:
    """One episode that shuttles off the station and back (so charging fires every other step) with
    a random move now and then: the rewards and infos of every step and the last info."""
    env.reset(seed=seed)
    rewards, infos = [], []
    for t in range(1_000):
        shuttle = 1 if t % 2 == 0 else 3  # right, then left back onto the station at (0, 0)
        action = int(rng.integers(0, 4)) if rng.random() < 0.2 else shuttle
        _, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            return rewards, infos, info
    raise AssertionError("the episode never ended")


def test_mo_make_gives_a_vector_reward_of_the_three_objectives() -> None:
    mo = pytest.importorskip("mo_gymnasium", reason=MO_REASON)
    env = mo.make(ENV_ID)
    assert env.unwrapped.reward_space.shape == (3,)
    rewards, _, _ = rollout(env, seed=1, rng=np.random.default_rng(1))
    assert all(np.asarray(r).shape == (3,) for r in rewards)
    assert np.asarray(rewards)[:, 1].sum() > 0


def test_mo_linear_reward_scalarises_with_the_given_weights_and_keeps_the_vector() -> None:
    mo = pytest.importorskip("mo_gymnasium", reason=MO_REASON)
    weights = np.array([1.0, 0.25, 0.5])
    env = mo.wrappers.LinearReward(mo.make(ENV_ID), weight=weights)
    rewards, infos, _ = rollout(env, seed=2, rng=np.random.default_rng(2))
    vectors = np.array([info["vector_reward"] for info in infos])
    assert vectors.shape == (len(rewards), 3) and vectors.sum() > 0
    np.testing.assert_allclose(rewards, vectors @ weights)


def test_mo_record_episode_statistics_records_the_vector_return() -> None:
    mo = pytest.importorskip("mo_gymnasium", reason=MO_REASON)
    env = mo.wrappers.MORecordEpisodeStatistics(mo.make(ENV_ID), gamma=0.9)
    rewards, _, last = rollout(env, seed=3, rng=np.random.default_rng(3))
    episode = last["episode"]
    np.testing.assert_allclose(episode["r"], np.sum(rewards, axis=0))
    np.testing.assert_allclose(
        episode["dr"], np.sum([0.9**t * r for t, r in enumerate(rewards)], axis=0), rtol=1e-5
    )
    assert int(episode["l"]) == len(rewards)
