"""DoorKey with a vector reward: each event fires as the env's docstring counts it, on scripted episodes."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("minigrid", reason="minigrid extra not installed: pip install 'prefmorl[minigrid]'")

from prefmorl_cli.envs.minigrid_doorkey import (  # noqa: E402
    DOOR,
    GOAL,
    KEY,
    OBS_DIM,
    DoorKeyVector,
    ScalarDoorKey,
    doorkey_env_id,
)

LEFT, RIGHT, FORWARD, PICKUP, TOGGLE = range(5)
#: Seed 2 of the 5x5 layout: the agent at (1, 1) faces the locked door at (2, 1) (x, y); the key is at
#: (1, 3), the goal at (3, 3). Checked at the start of the tests that use it.
SEED = 2
#: Toggle the locked door (nothing), fetch the key, come back, unlock, close, reopen, walk to the goal.
SCRIPT = [TOGGLE, RIGHT, FORWARD, PICKUP, RIGHT, RIGHT, FORWARD, RIGHT, TOGGLE, TOGGLE, TOGGLE]
SCRIPT += [FORWARD, FORWARD, RIGHT, FORWARD, FORWARD]


def _layout_is_the_scripted_one(env: DoorKeyVector) -> None:
    m = env.minigrid_env
    assert tuple(int(v) for v in m.agent_pos) == (1, 1) and m.agent_dir == 0
    assert m.grid.get(2, 1).type == "door" and m.grid.get(2, 1).is_locked
    assert m.grid.get(1, 3).type == "key" and m.grid.get(3, 3).type == "goal"


def _play(env: DoorKeyVector, actions: list[int]) -> tuple[np.ndarray, list[tuple]]:
    steps = [env.step(a) for a in actions]
    return np.array([s[1] for s in steps]), steps


def test_scripted_episode_fires_key_once_every_door_opening_and_the_goal_last():
    env = DoorKeyVector(size=5)
    env.reset(seed=SEED)
    _layout_is_the_scripted_one(env)
    rewards, steps = _play(env, SCRIPT)
    # Toggling the locked door without the key opens nothing.
    assert rewards[0].tolist() == [0.0, 0.0, 0.0] and not steps[0][4]["door_open"]
    assert np.flatnonzero(rewards[:, KEY]).tolist() == [3]  # the pickup step
    # Unlock (step 8) and reopen (step 10) count; closing (step 9) does not.
    assert np.flatnonzero(rewards[:, DOOR]).tolist() == [8, 10]
    assert [s[4]["door_open"] for s in steps[8:11]] == [True, False, True]
    assert np.flatnonzero(rewards[:, GOAL]).tolist() == [len(SCRIPT) - 1]
    assert [s[2] for s in steps] == [False] * (len(SCRIPT) - 1) + [True]
    assert not any(s[3] for s in steps)
    assert env.door_opens == 2 and env.key_counted


def test_minigrid_reward_is_given_only_on_the_goal_step_with_minigrids_formula():
    env = DoorKeyVector(size=5, minigrid_component=True)
    env.reset(seed=SEED)
    rewards, steps = _play(env, SCRIPT)
    expected = 1.0 - 0.9 * len(SCRIPT) / env.max_steps
    assert env.reward_space.shape == (4,) and env.objective_names[-1] == "minigrid_reward"
    assert rewards[:-1, 3].tolist() == [0.0] * (len(SCRIPT) - 1)
    assert rewards[-1, 3] == pytest.approx(expected)
    assert [s[4]["minigrid_reward"] for s in steps[:-1]] == [0.0] * (len(SCRIPT) - 1)
    assert steps[-1][4]["minigrid_reward"] == pytest.approx(expected)


def test_the_same_actions_on_minigrids_own_env_give_its_reward_at_the_same_step():
    raw = gym.make("MiniGrid-DoorKey-5x5-v0").unwrapped
    raw.reset(seed=SEED)
    full_action = {LEFT: 0, RIGHT: 1, FORWARD: 2, PICKUP: 3, TOGGLE: 5}
    outcomes = [raw.step(full_action[a]) for a in SCRIPT]
    assert [o[2] for o in outcomes] == [False] * (len(SCRIPT) - 1) + [True]
    assert outcomes[-1][1] == pytest.approx(1.0 - 0.9 * len(SCRIPT) / raw.max_steps)


def test_door_farming_counts_every_reopening():
    env = DoorKeyVector(size=5)
    env.reset(seed=SEED)
    unlock = SCRIPT[:9]
    rewards, _ = _play(env, unlock)
    assert rewards[:, DOOR].sum() == 1.0
    farm, _ = _play(env, [TOGGLE] * 40)  # close, open, ... : 20 reopenings
    assert farm[:, DOOR].tolist() == [0.0, 1.0] * 20
    assert farm[:, KEY].sum() == 0.0 and farm[:, GOAL].sum() == 0.0
    assert env.door_opens == 21


def test_a_first_opening_door_pays_once_while_every_opening_is_still_counted():
    env = DoorKeyVector(size=5, door_reward="first")
    env.reset(seed=SEED)
    rewards, steps = _play(env, SCRIPT)
    # The unlock (step 8) pays; the reopening (step 10) opens the door again but pays nothing.
    assert np.flatnonzero(rewards[:, DOOR]).tolist() == [8]
    assert [s[4]["door_opens"] for s in steps[7:11]] == [0, 1, 1, 2]
    env.reset(seed=SEED)
    rewards, _ = _play(env, SCRIPT[:9] + [TOGGLE] * 40)
    assert rewards[:, DOOR].sum() == 1.0 and env.door_opens == 21
    # The other objectives are the every-opening env's, step for step.
    every = DoorKeyVector(size=5)
    every.reset(seed=SEED)
    same, _ = _play(every, SCRIPT[:9] + [TOGGLE] * 40)
    assert np.array_equal(np.delete(rewards, DOOR, axis=1), np.delete(same, DOOR, axis=1))


def test_evaluation_counts_door_openings_from_the_env_state_under_either_door_reward():
    from prefmorl_cli.config import TaskConfig, TrainConfig
    from prefmorl_cli.tasks import resolve
    from prefmorl_cli.training.evaluation import task_episodes

    def farm_after_unlock(obs: np.ndarray) -> np.ndarray:
        return np.full(len(obs), TOGGLE)  # seed 2's agent faces the door: nothing opens without the key

    def scripted(door_reward: str) -> tuple:
        task = TaskConfig(name="minigrid-doorkey", env_kwargs={"size": 5, "door_reward": door_reward})
        config = resolve(TrainConfig(method="dqn", task=task))
        step = iter(SCRIPT[:9] + [TOGGLE] * 6 + [FORWARD, FORWARD, RIGHT, FORWARD, FORWARD])
        frame = task_episodes(lambda obs: np.array([next(step)]), config, 1, SEED)
        return frame, task_episodes(farm_after_unlock, config, 3, SEED)

    every, stuck = scripted("every")
    first, _ = scripted("first")
    # Unlock, then close and reopen three times, then walk to the goal: four openings.
    assert every.loc[0, "door_openings"] == 4 and every.loc[0, "return_door"] == 4.0
    assert first.loc[0, "door_openings"] == 4 and first.loc[0, "return_door"] == 1.0
    assert first.loc[0, "success"] and every.loc[0, "success"]
    assert stuck["door_openings"].tolist() == [0, 0, 0]


def test_key_counts_once_even_when_pickup_is_repeated():
    env = DoorKeyVector(size=5)
    env.reset(seed=SEED)
    rewards, _ = _play(env, [RIGHT, FORWARD, PICKUP, PICKUP, PICKUP, LEFT, PICKUP])
    assert rewards[:, KEY].tolist() == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]


def test_a_new_episode_counts_the_key_again():
    env = DoorKeyVector(size=5)
    for _ in range(2):
        env.reset(seed=SEED)
        rewards, _ = _play(env, [RIGHT, FORWARD, PICKUP])
        assert rewards[:, KEY].tolist() == [0.0, 0.0, 1.0]


def test_timeout_truncates_without_goal_reward():
    env = DoorKeyVector(size=5, max_steps=6)
    env.reset(seed=SEED)
    rewards, steps = _play(env, [LEFT] * 6)
    assert [s[3] for s in steps] == [False] * 5 + [True]
    assert not any(s[2] for s in steps) and rewards.sum() == 0.0


@pytest.mark.parametrize("size", [5, 6, 8])
def test_observation_is_a_flat_float32_view_and_direction_one_hot(size):
    env = gym.make(doorkey_env_id(size))
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (OBS_DIM,) == (151,) and env.action_space.n == 5
    assert obs.dtype == np.float32 and obs.shape == (151,) and env.observation_space.contains(obs)
    raw = env.unwrapped.minigrid_env
    image = raw.gen_obs()["image"]
    assert np.allclose(obs[:147] * np.array([10, 5, 2] * 49), image.reshape(-1))
    assert obs[147:].tolist() == np.eye(4)[raw.agent_dir].tolist()
    assert raw.width == size and set(info) == {"minigrid_reward", "has_key", "door_open", "door_opens"}


def test_same_seed_same_episode_and_seeds_draw_different_layouts():
    actions = np.random.default_rng(0).integers(0, 5, size=200).tolist()

    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        env = DoorKeyVector(size=6)
        first, _ = env.reset(seed=seed)
        observations, rewards = [first], []
        for a in actions:
            obs, reward, terminated, truncated, _ = env.step(a)
            observations.append(obs)
            rewards.append(reward)
            if terminated or truncated:
                observations.append(env.reset()[0])
        return np.array(observations), np.array(rewards)

    a, b = run(7), run(7)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    layouts = set()
    for seed in range(10):
        env = DoorKeyVector(size=6)
        env.reset(seed=seed)
        layouts.add(env.minigrid_env.hash())
    assert len(layouts) > 1


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_scalarised_env_passes_gymnasium_check_env_without_warnings(render_mode):
    env = gym.make(doorkey_env_id(5, scalar=True), render_mode=render_mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_scalar_env_default_is_minigrids_reward_and_weights_scalarise_the_vector():
    own, weighted = ScalarDoorKey(size=5), ScalarDoorKey(weights=(1.0, 0.5, 0.25), size=5)
    own.reset(seed=SEED)
    weighted.reset(seed=SEED)
    own_rewards = [own.step(a)[1] for a in SCRIPT]
    weighted_steps = [weighted.step(a) for a in SCRIPT]
    assert sum(own_rewards) == pytest.approx(1.0 - 0.9 * len(SCRIPT) / own.max_steps)
    assert sum(s[1] for s in weighted_steps) == pytest.approx(1.0 + 0.5 + 0.25 * 2)
    assert weighted_steps[3][4]["vector_reward"].tolist() == [0.0, 1.0, 0.0]


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    size=st.sampled_from([5, 6]),
    actions=st.lists(st.integers(0, 4), min_size=1, max_size=300),
)
def test_events_match_the_env_state_on_any_action_sequence(seed, size, actions):
    env = DoorKeyVector(size=size, minigrid_component=True)
    env.reset(seed=seed)
    door_open, keys = False, 0.0
    for a in actions:
        _, reward, terminated, truncated, info = env.step(a)
        assert reward.dtype == np.float32 and env.reward_space.contains(reward)
        assert reward[DOOR] == float(info["door_open"] and not door_open)
        keys += reward[KEY]
        assert keys <= 1.0 and (reward[KEY] == 0.0 or info["has_key"])
        assert reward[GOAL] == float(terminated) and (reward[3] > 0.0) == terminated
        door_open = info["door_open"]
        if terminated or truncated:
            break


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    size=st.sampled_from([5, 6, 8, 16]),
    actions=st.lists(st.sampled_from([0, 1, 2, 2, 2, 3, 4, 5]), min_size=1, max_size=400),
)
def test_cached_view_is_minigrids_own_observation_under_all_seven_actions(seed, size, actions):
    from minigrid.envs.doorkey import DoorKeyEnv

    env = DoorKeyVector(size=size).minigrid_env
    obs, _ = env.reset(seed=seed)
    assert np.array_equal(obs["image"], DoorKeyEnv.gen_obs(env)["image"])
    for a in actions:  # MiniGrid's actions, drop (4) included, so the key can leave and come back
        obs, _, terminated, truncated, _ = env.step(a)
        assert np.array_equal(obs["image"], DoorKeyEnv.gen_obs(env)["image"])
        assert obs["direction"] == env.agent_dir
        if terminated or truncated:
            break


def test_scripted_views_match_minigrid_through_pickup_unlock_close_and_reopen():
    from minigrid.envs.doorkey import DoorKeyEnv

    env = DoorKeyVector(size=5)
    env.reset(seed=SEED)
    raw = env.minigrid_env
    for a in SCRIPT:
        env.step(a)
        view = raw.gen_obs()["image"]
        assert np.array_equal(view, DoorKeyEnv.gen_obs(raw)["image"])
        view[:] = 0  # a returned view is the caller's own: the next one is unchanged
        assert np.array_equal(raw.gen_obs()["image"], DoorKeyEnv.gen_obs(raw)["image"])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"size": 4}, "size must be an integer >= 5"),
        ({"size": 5.0}, "size must be an integer >= 5"),
        ({"max_steps": 0}, "max_steps must be a positive integer"),
        ({"render_mode": "human"}, "render_mode must be one of"),
        ({"door_reward": "second"}, "door_reward must be one of every, first"),
    ],
)
def test_bad_arguments_are_refused_with_the_setting_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DoorKeyVector(**kwargs)


def test_action_out_of_range_is_refused():
    env = DoorKeyVector()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be in 0..4"):
        env.step(5)


def test_package_import_does_not_import_minigrid_and_a_missing_minigrid_names_the_extra():
    code = (
        "import sys; import prefmorl_cli.envs, gymnasium as gym\n"
        "assert 'minigrid' not in sys.modules, 'imported at package import'\n"
        "sys.modules['minigrid'] = None\n"
        "try:\n    gym.make('prefmorl/DoorKeyVector-5x5-v0')\n"
        "except ImportError as exc:\n    print(exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pip install 'prefmorl[minigrid]'" in out.stdout


def test_task_is_registered_with_success_rate_and_minigrids_reward_as_the_expert():
    from prefmorl_cli.tasks import get_task

    task = get_task("minigrid-doorkey")
    assert task.objective_names == ("goal", "key", "door", "minigrid_reward")
    assert task.primary == 0 and task.default_helpers() == (1, 2)
    assert task.score_column == "success_rate" and task.score_label == "success rate"
    assert task.expert_objectives() == (0, 3) and task.expert_weights == (0.0, 1.0)
    assert task.shape({"size": 6}).__dict__ == {"obs_dim": 151, "n_actions": 5, "reward_dim": 4}


def test_task_records_a_scripted_success_and_a_timeout():
    import pandas as pd

    from prefmorl_cli.tasks import get_task

    task = get_task("minigrid-doorkey")
    records = []
    for actions in (SCRIPT, [LEFT] * 250):
        env = task.env({"size": 5})
        env.reset(seed=SEED)
        returns, terminated = np.zeros(4), False
        for a in actions:
            _, reward, terminated, truncated, _ = env.step(a)
            returns += reward
            if terminated or truncated:
                break
        records.append(task.episode_record(returns, terminated))
    assert records[0]["success"] and records[0]["return_door"] == 2.0 and records[0]["return_key"] == 1.0
    assert records[0]["return_minigrid_reward"] == pytest.approx(1.0 - 0.9 * len(SCRIPT) / 250)
    assert not records[1]["success"] and not records[1]["terminated"] and records[1]["return_goal"] == 0.0
    summary = task.summary(pd.DataFrame(records))
    assert summary["success_rate"] == 0.5 and summary["return_goal"] == 0.5


def test_task_collects_through_gymnasiums_vector_api_with_vector_rewards():
    from prefmorl_cli.tasks import GymVectorEnv, get_task

    task = get_task("minigrid-doorkey")
    venv = GymVectorEnv([lambda: task.env({"size": 5, "max_steps": 8})] * 2, reward_dim=4)
    obs, _ = venv.reset(seed=[0, 1])
    assert obs.shape == (2, 151) and obs.dtype == np.float32
    for _ in range(8):
        obs, reward, terminated, truncated, info = venv.step(np.array([LEFT, RIGHT]))
        assert reward.shape == (2, 4) and reward.dtype == np.float32
    assert truncated.all() and info["final_obs"].shape == (2, 151)
    venv.close()


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"expert_helpers": (0,)}, "expert_helpers must be objective indices"),
        ({"expert_helpers": (4,)}, "expert_helpers must be objective indices"),
        ({"expert_helpers": (3,), "expert_weights": (1.0, 0.5, 0.5)}, "expert_weights needs 2 values"),
    ],
)
def test_registering_refuses_expert_objectives_that_do_not_fit(fields, message):
    import dataclasses

    from prefmorl_cli.tasks import get_task, register_task

    bad = dataclasses.replace(get_task("minigrid-doorkey"), name="doorkey-bad", **fields)
    with pytest.raises(ValueError, match=message):
        register_task(bad)


@pytest.mark.parametrize("seed", [0, [5, 9, 11]])
def test_batch_steps_exactly_as_gymnasiums_sync_vector_env(seed):
    from prefmorl_cli.envs.minigrid_doorkey import DoorKeyBatch
    from prefmorl_cli.tasks import GymVectorEnv, get_task

    task = get_task("minigrid-doorkey")
    kwargs = {"size": 5, "max_steps": 30}
    batch = task.make_vector_env(3, autoreset_mode="SameStep", **kwargs)
    assert isinstance(batch, DoorKeyBatch)
    gym_venv = GymVectorEnv([lambda: task.env(kwargs)] * 3, reward_dim=4)
    obs_a, _ = batch.reset(seed=seed)
    obs_b, _ = gym_venv.reset(seed=seed)
    assert np.array_equal(obs_a, obs_b) and obs_a.dtype == np.float32
    ends = 0
    for actions in np.random.default_rng(1).integers(0, 5, (200, 3)):
        a, b = batch.step(actions), gym_venv.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            assert np.array_equal(x, y) and x.dtype == y.dtype
        assert ("final_obs" in a[4]) == ("final_obs" in b[4])
        ends += int((a[2] | a[3]).sum())
        if "final_obs" in a[4]:
            assert np.array_equal(a[4]["final_obs"], b[4]["final_obs"])
    assert ends >= 3 * (200 // 30)  # every env ended (and was reset on the same step) at least 6 times
    gym_venv.close()


def test_batch_refuses_other_autoreset_modes_and_seed_counts():
    from prefmorl_cli.envs.minigrid_doorkey import DoorKeyBatch

    with pytest.raises(ValueError, match="SAME_STEP autoreset only"):
        DoorKeyBatch(2, autoreset_mode="NextStep")
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        DoorKeyBatch(0)
    with pytest.raises(ValueError, match="need 2 seeds"):
        DoorKeyBatch(2).reset(seed=[1, 2, 3])


@pytest.mark.parametrize(
    ("method", "objectives", "weights"),
    [("expert", (0, 3), (0.0, 1.0)), ("pmorl", (0, 1, 2), None), ("dqn", (0,), None)],
)
def test_runs_resolve_to_minigrids_reward_for_the_expert_and_key_door_for_the_learner(
    method, objectives, weights
):
    from prefmorl_cli.config import TaskConfig, TrainConfig
    from prefmorl_cli.tasks import resolve

    config = resolve(TrainConfig(method=method, task=TaskConfig(name="minigrid-doorkey")))
    assert config.objective_indices == objectives
    if weights is not None:
        assert config.expert_weights == weights


def test_stored_doorkey_runs_keep_their_ids_under_the_greedy_protocol_and_epsilon_renames():
    from prefmorl_cli.config import TaskConfig, TrainConfig, from_dict, to_dict, with_settings
    from prefmorl_cli.experiment.store import run_id_for
    from prefmorl_cli.tasks import resolve

    # The ids of sweeps/minigrid-doorkey.toml's pmorl seed 0 and a default expert run, as the code
    # gave them before the evaluation protocol was a setting.
    task = TaskConfig(name="minigrid-doorkey", env_kwargs={"size": 5})
    pmorl = with_settings(
        resolve(TrainConfig(method="pmorl", total_steps=75_000, task=task)),
        {"dqn.gamma": 0.99, "dqn.bootstrap_on_truncation": True, "learner.tie_break": "everywhere"},
    )
    assert run_id_for(pmorl) == "minigrid-doorkey-pmorl-obj3-g0.99-s0-d21d0012"
    expert = resolve(TrainConfig(method="expert", task=TaskConfig(name="minigrid-doorkey")))
    assert run_id_for(expert) == "minigrid-doorkey-expert-obj2-g0.9-s0-25eb4d4a"
    # A manifest written before the setting has no eval_epsilon: it reads as greedy, with its id.
    old = to_dict(pmorl)
    del old["task"]["eval_epsilon"]
    assert from_dict(TrainConfig, old).task.eval_epsilon == 0.0
    assert run_id_for(with_settings(pmorl, {"task.eval_epsilon": 0.05})) != run_id_for(pmorl)
