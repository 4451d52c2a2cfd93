"""The task interface: the registry, Efficient Delivery as a task, Gymnasium ids as tasks, bad envs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

import prefmorl_cli
from prefmorl_cli.envs.delivery import OBJECTIVE_NAMES, OBS_DIM
from prefmorl_cli.tasks import (
    GymVectorEnv,
    HelperReturnsObservation,
    RepeatObservation,
    Task,
    TaskError,
    check_env_shape,
    get_task,
    gym_task,
    register_task,
    squash_returns,
    task_names,
)


class Chain(gym.Env):
    """A corridor of `length` cells: action 1 moves right, 0 left; a key at the right end is a helper
    event, and the goal (primary reward) at cell 0 pays only while carrying the key."""

    def __init__(self, length: int = 4, max_steps: int = 20) -> None:
        self.length, self.max_steps = length, max_steps
        self.observation_space = spaces.Box(0.0, 1.0, (length + 1,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.reward_space = spaces.Box(0.0, 1.0, (2,), dtype=np.float32)

    def _obs(self) -> np.ndarray:
        obs = np.zeros(self.length + 1, dtype=np.float32)
        obs[self.cell] = 1.0
        obs[-1] = float(self.key)
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cell, self.key, self.t = 1, False, 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        self.cell = int(np.clip(self.cell + (1 if action == 1 else -1), 0, self.length - 1))
        reward = np.zeros(2, dtype=np.float32)
        if self.cell == self.length - 1 and not self.key:
            self.key, reward[1] = True, 1.0
        terminated = self.cell == 0 and self.key
        reward[0] = float(terminated)
        return self._obs(), reward, terminated, self.t >= self.max_steps, {}


def test_efficient_delivery_is_registered_with_its_score_planner_and_batched_env():
    task = get_task("efficient-delivery")
    assert "efficient-delivery" in task_names()
    assert task.objective_names == OBJECTIVE_NAMES and task.primary == 0 and task.default_helpers() == (1, 2)
    assert task.score_column == "deliveries" and task.score_label == "deliveries per episode"
    assert task.reference_label == "planner" and task.make_vector_env is not None
    shape = task.shape()
    assert (shape.obs_dim, shape.n_actions, shape.reward_dim) == (OBS_DIM, 4, 3)


def test_unknown_task_is_refused_naming_the_registered_ones():
    with pytest.raises(TaskError, match="unknown task 'nope'.*efficient-delivery"):
        get_task("nope")


def test_a_task_name_is_registered_once():
    with pytest.raises(ValueError, match="already registered"):
        register_task(get_task("efficient-delivery"))


def test_registering_refuses_a_primary_that_is_not_an_objective():
    with pytest.raises(ValueError, match="primary 2"):
        register_task(Task(name="t-bad-primary", make_env=Chain, objective_names=("goal", "key"), primary=2))


def test_generic_episode_records_and_summary_name_each_objective():
    task = Task(
        name="chain", make_env=Chain, objective_names=("goal", "key"), success=lambda r, t: bool(r[0] > 0)
    )
    record = task.episode_record(np.array([1.0, 1.0]), True)
    assert record == {"return_goal": 1.0, "return_key": 1.0, "success": True, "terminated": True}
    import pandas as pd

    frame = pd.DataFrame([{"episode": 0, "seed": 5, **record, "length": 7}])
    summary = task.summary(frame)
    assert summary == {
        "episodes": 1,
        "return_goal": 1.0,
        "return_key": 1.0,
        "success_rate": 1.0,
        "termination_rate": 1.0,
        "length": 7.0,
    }
    assert task.score_column == "return_goal"


def test_mo_gymnasium_ids_become_tasks_with_named_objectives():
    pytest.importorskip("mo_gymnasium")
    task = gym_task("four-room-v0")
    assert task.objective_names == ("blue", "green", "red") and task.score_column == "return_blue"
    shape = task.shape()
    assert shape.reward_dim == 3 and shape.n_actions == 4
    env = task.env()
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (shape.obs_dim,)  # the dict/array obs flattened


@pytest.mark.parametrize(
    ("env_id", "message"),
    [
        ("CartPole-v1", "scalar reward"),
        ("MountainCarContinuous-v0", "continuous action space"),
        ("no-such-env-v0", "unknown env id 'no-such-env-v0'"),
    ],
)
def test_envs_prefmorl_cannot_learn_on_are_refused_in_one_line(env_id, message):
    with pytest.raises(TaskError, match=message) as error:
        gym_task(env_id)
    assert "\n" not in str(error.value)


def test_an_mo_gymnasium_id_without_mo_gymnasium_names_the_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "mo_gymnasium", None)  # import fails as if not installed
    with pytest.raises(TaskError, match=r"needs the mo-gymnasium package.*prefmorl\[mo\]"):
        gym_task("mo-not-registered-v0")  # not registered, so mo_gymnasium would have to be imported


def test_a_task_whose_package_is_missing_names_its_extra():
    task = Task(
        name="needs-pkg",
        make_env=Chain,
        objective_names=("goal", "key"),
        packages=("no_such_pkg_x",),
        extra="x",
    )
    with pytest.raises(TaskError, match=r"no_such_pkg_x package.*prefmorl\[x\]"):
        task.shape()


def test_gym_vector_env_gives_vector_rewards_and_same_step_final_observations():
    for mode in ("sync", "async"):
        venv = GymVectorEnv([lambda: Chain(length=3, max_steps=2)] * 2, reward_dim=2, mode=mode)
        obs, _ = venv.reset(seed=[0, 1])
        assert obs.shape == (2, 4) and obs.dtype == np.float32
        obs, reward, terminated, truncated, info = venv.step(np.array([1, 1]))
        assert reward.shape == (2, 2) and reward.dtype == np.float32
        assert (reward[:, 1] == 1).all()  # both reached the key at cell 2
        obs, reward, terminated, truncated, info = venv.step(np.array([1, 0]))
        assert truncated.all()  # two steps: the time limit, both reset in the same step
        assert info["final_obs"].shape == (2, 4)
        assert info["final_obs"][0, 2] == 1.0 and info["final_obs"][1, 1] == 1.0  # the last cells
        assert obs[0, 1] == 1.0 and obs[0, -1] == 0.0  # the next episode's first observation
        venv.close()


def _lunar_landers(count: int) -> GymVectorEnv:
    task = gym_task("mo-lunar-lander-v3")
    return GymVectorEnv([task.env] * count, reward_dim=4)


def test_gym_vector_env_rebuilt_from_its_state_continues_bit_for_bit_mid_episode():
    rng = np.random.default_rng(0)
    actions = rng.integers(4, size=(700, 2))  # random landers end and autoreset on the way
    venv = _lunar_landers(2)
    venv.reset(seed=[3, 4])
    for a in actions[:350]:
        venv.step(a)
    state = venv.state_dict()
    assert [len(a) for a in state["actions"]] != [350, 350]  # some episode ended: autoreset reset it
    rebuilt = _lunar_landers(2)
    rebuilt.reset(seed=[8, 9])  # any other state: loading replaces it
    rebuilt.load_state_dict(state)
    for a in actions[350:]:
        for x, y in zip(venv.step(a), rebuilt.step(a), strict=True):
            if isinstance(x, dict):
                assert x.keys() == y.keys()
                x, y = x.get("final_obs"), y.get("final_obs")
            np.testing.assert_array_equal(x, y)
    venv.close()
    rebuilt.close()


def test_helper_returns_observation_ends_each_observation_with_its_episodes_helper_returns_so_far():
    rng = np.random.default_rng(1)
    actions = rng.integers(4, size=(400, 2))  # random landers end and autoreset on the way
    plain, seen = _lunar_landers(2), HelperReturnsObservation(_lunar_landers(2), columns=(1, 2, 3))
    obs, _ = plain.reset(seed=[3, 4])
    first, _ = seen.reset(seed=[3, 4])
    np.testing.assert_array_equal(first, np.concatenate([obs, np.zeros((2, 3), np.float32)], axis=1))
    returns, ends = np.zeros((2, 3)), 0
    for a in actions:
        obs, reward, terminated, truncated, info = plain.step(a)
        got, got_reward, *_, got_info = seen.step(a)
        np.testing.assert_array_equal(got_reward, reward)
        returns += np.maximum(reward[:, 1:], 0.0)  # the positive part: what the episode collected
        if "final_obs" in info:  # the finished episode's last observation carries its whole return
            np.testing.assert_array_equal(got_info["final_obs"][:, :8], info["final_obs"])
            np.testing.assert_array_equal(got_info["final_obs"][:, 8:], squash_returns(returns))
        done = terminated | truncated
        ends += int(done.sum())
        returns[done] = 0.0  # the next episode's first observation has seen no step yet
        np.testing.assert_array_equal(got, np.concatenate([obs, squash_returns(returns)], axis=1))
    assert ends >= 2 and seen.single_observation_space.shape == (11,)
    plain.close()
    seen.close()


def test_helper_returns_observation_rebuilt_from_its_state_continues_bit_for_bit():
    rng = np.random.default_rng(2)
    actions = rng.integers(4, size=(300, 2))
    venv = HelperReturnsObservation(_lunar_landers(2), columns=(1, 3))
    venv.reset(seed=[5, 6])
    for a in actions[:150]:
        venv.step(a)
    state = venv.state_dict()
    assert np.any(state["helper_returns"] != 0)
    rebuilt = HelperReturnsObservation(_lunar_landers(2), columns=(1, 3))
    assert_rebuilt_steps_alike(venv, rebuilt, state, actions[150:])
    venv.close()
    rebuilt.close()


def assert_rebuilt_steps_alike(venv, rebuilt, state: dict, actions: np.ndarray) -> None:
    """`rebuilt`, reset elsewhere and then loaded from `state` (saved by `venv`), steps exactly as
    `venv` does under `actions`: observations, rewards, ends and final observations."""
    rebuilt.reset(seed=[1, 2])  # any other state: loading replaces it
    rebuilt.load_state_dict(state)
    for a in actions:
        for x, y in zip(venv.step(a), rebuilt.step(a), strict=True):
            if isinstance(x, dict):
                x, y = x.get("final_obs"), y.get("final_obs")
            np.testing.assert_array_equal(x, y)


def _chains(n: int) -> GymVectorEnv:
    return GymVectorEnv([Chain] * n, reward_dim=2)


def test_repeat_observation_flags_an_observation_its_episode_was_already_at():
    rng = np.random.default_rng(3)
    actions = rng.integers(2, size=(120, 2))  # random walks on the chain revisit cells and time out
    plain, flagged = _chains(2), RepeatObservation(_chains(2))
    obs, _ = plain.reset(seed=[1, 2])
    got, _ = flagged.reset(seed=[1, 2])
    np.testing.assert_array_equal(got, np.concatenate([obs, np.zeros((2, 1), np.float32)], axis=1))
    seen = [{obs[i].tobytes()} for i in range(2)]
    repeats = ends = 0
    for a in actions:
        obs, reward, terminated, truncated, info = plain.step(a)
        got, got_reward, *_, got_info = flagged.step(a)
        np.testing.assert_array_equal(got_reward, reward)
        done = terminated | truncated
        for i in range(2):
            if done[i]:  # the last observation is flagged against the episode it ends
                final = info["final_obs"][i]
                assert got_info["final_obs"][i, -1] == float(final.tobytes() in seen[i])
                seen[i], ends = set(), ends + 1
            assert got[i, -1] == float(obs[i].tobytes() in seen[i])
            repeats += int(got[i, -1])
            seen[i].add(obs[i].tobytes())
        np.testing.assert_array_equal(got[:, :-1], obs)
    assert ends >= 2 and repeats > 0 and flagged.single_observation_space.shape == (6,)


def test_repeat_observation_rebuilt_from_its_state_continues_bit_for_bit():
    rng = np.random.default_rng(4)
    actions = rng.integers(2, size=(90, 2))
    venv = RepeatObservation(_chains(2))
    venv.reset(seed=[5, 6])
    for a in actions[:45]:
        venv.step(a)
    state = venv.state_dict()
    assert any(state["seen"])
    assert_rebuilt_steps_alike(venv, RepeatObservation(_chains(2)), state, actions[45:])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6, allow_nan=False, width=32), min_size=2, max_size=20))
def test_squashed_returns_keep_the_order_and_sign_of_returns_inside_minus_one_one(values):
    x = np.sort(np.asarray(values))
    y = squash_returns(x)
    assert np.all(np.abs(y) <= 1.0) and np.all(np.diff(y) >= 0)
    assert np.array_equal(np.sign(y), np.sign(x))
    np.testing.assert_array_equal(squash_returns(np.array([0.0, 1.0, 2.0])), np.float32([0.0, 0.5, 2 / 3]))


def test_gym_vector_env_refuses_a_state_it_cannot_rebuild_exactly():
    venv = _lunar_landers(1)
    venv.reset(seed=[5])
    venv.step(np.array([2]))
    state = venv.state_dict()
    state["obs"] = state["obs"] + np.float32(1.0)  # not where reset 5 and action 2 lead
    with pytest.raises(ValueError, match="not rebuilt exactly"):
        _lunar_landers(1).load_state_dict(state)
    async_envs = GymVectorEnv([lambda: Chain()], reward_dim=2, mode="async")
    assert not async_envs.resumable
    with pytest.raises(ValueError, match="async"):
        async_envs.state_dict()
    async_envs.close()


def test_check_env_shape_refuses_non_flat_observations():
    env = Chain()
    env.observation_space = spaces.Box(0.0, 1.0, (2, 2), dtype=np.float32)
    with pytest.raises(TaskError, match="flat float32 Box"):
        check_env_shape(env, "chain")


class Corridor(gym.Env):
    """Walk right to the goal at the end of a corridor: rewards [goal, progress], progress +1 the first
    time each cell is entered. A uniformly random walk reaches the goal (`length - 1` net steps right
    within `max_steps`) with probability below 1e-5 per episode, so a learner that only sees the goal
    reward has nothing to learn from within a few thousand steps; the progress helper leads there."""

    def __init__(self, length: int = 24, max_steps: int = 26) -> None:
        self.length, self.max_steps = length, max_steps
        self.observation_space = spaces.Box(0.0, 1.0, (length,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.reward_space = spaces.Box(0.0, 1.0, (2,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cell, self.furthest, self.t = 0, 0, 0
        return np.eye(self.length, dtype=np.float32)[0], {}

    def step(self, action):
        self.t += 1
        self.cell = min(max(self.cell + (1 if action == 1 else -1), 0), self.length - 1)
        reward = np.zeros(2, dtype=np.float32)
        if self.cell > self.furthest:
            self.furthest, reward[1] = self.cell, 1.0
        terminated = self.cell == self.length - 1
        reward[0] = float(terminated)
        return (
            np.eye(self.length, dtype=np.float32)[self.cell],
            reward,
            terminated,
            self.t >= self.max_steps,
            {},
        )


def random_walk_success(length: int, max_steps: int) -> float:
    """Exact probability that a uniformly random walk from cell 0 reaches cell length - 1 in time."""
    p = np.zeros(length)
    p[0] = 1.0
    reached = 0.0
    for _ in range(max_steps):
        q = np.zeros(length)
        for cell, mass in enumerate(p):
            q[max(cell - 1, 0)] += mass / 2
            q[min(cell + 1, length - 1)] += mass / 2
        reached += q[-1]
        q[-1] = 0.0
        p = q
    return reached


def corridor_config(method: str):
    from prefmorl_cli.config import DQNConfig, LearnerConfig, TaskConfig, TrainConfig

    return TrainConfig(
        method=method,
        seed=0,
        total_steps=3_000,
        num_envs=4,
        eval_every=3_000,
        eval_episodes=2,
        task=TaskConfig(name="test-corridor", helpers=(1,)),
        expert_weights=(1.0, 1.0) if method != "dqn" else TrainConfig.expert_weights,
        dqn=DQNConfig(hidden=(32,), learning_starts=400, buffer_size=5_000, batch_size=32),
        learner=LearnerConfig(hidden=(16,), episodes_per_round=8, updates_per_round=5, backend="numpy"),
    )


@pytest.fixture(scope="module")
def corridor_task():
    from prefmorl_cli.tasks import get_task

    if "test-corridor" not in task_names():
        register_task(
            Task(
                name="test-corridor",
                make_env=Corridor,
                objective_names=("goal", "progress"),
                success=lambda returns, terminated: bool(returns[0] > 0),
                score="success_rate",
                score_label="success rate",
            )
        )
    return get_task("test-corridor")


def test_primary_only_dqn_never_sees_the_goal_and_a_learned_helper_weight_reaches_it(corridor_task):
    from prefmorl_cli.training.loop import train

    assert random_walk_success(24, 26) < 1e-5  # exploration alone cannot find the goal in 3k steps
    dqn = train(corridor_config("dqn"))
    episodes = dqn.frames()["episodes"]
    # The primary-only learner never got a nonzero reward: every target it fitted was zero, so its
    # greedy policy is not steered toward the goal at all.
    assert len(episodes) > 100 and (episodes["return_goal"] == 0).all() and not episodes["success"].any()
    assert dqn.final_eval["success_rate"] == 0.0
    pmorl = train(corridor_config("pmorl"))
    updates = pmorl.frames()["weight_updates"]
    assert len(updates) > 0 and updates["w_progress"].notna().all()
    # The corridor has no randomness: every evaluation episode is the same walk, all or nothing.
    assert pmorl.final_eval["success_rate"] == 1.0
    assert pmorl.frames()["episodes"]["success"].any()


SHORT_RUN = [
    "--steps", "1200", "--num-envs", "4", "--learning-starts", "400", "--eval-every", "1200",
    "--eval-episodes", "3", "--hidden", "16", "--w-hidden", "8", "--buffer-size", "2000",
    "--w-episodes-per-round", "2", "--w-updates-per-round", "2",
]  # fmt: skip
TASK_ARGS = {
    "efficient-delivery": ["--task", "efficient-delivery"],
    "minigrid-doorkey": ["--task", "minigrid-doorkey"],
    "mo-lunar-lander-v3": ["--env", "mo-lunar-lander-v3"],
    "mo-mountaincar-v0": ["--env", "mo-mountaincar-v0"],
}


@pytest.mark.parametrize("task", list(TASK_ARGS))
def test_every_task_trains_evaluates_compares_and_plots_from_the_command_line(task, tmp_path):
    from typer.testing import CliRunner

    from prefmorl_cli.cli.app import app

    if task == "minigrid-doorkey":
        pytest.importorskip("minigrid")
    if task.startswith("mo-"):
        pytest.importorskip("mo_gymnasium")
    if task == "mo-lunar-lander-v3":
        pytest.importorskip("Box2D")
    runner, runs = CliRunner(), str(tmp_path / "runs")
    trained = runner.invoke(app, ["train", *TASK_ARGS[task], *SHORT_RUN, "--runs-dir", runs])
    assert trained.exit_code == 0, trained.output
    (folder,) = [p for p in (tmp_path / "runs").iterdir() if (p / "manifest.json").is_file()]
    score = get_task(task).score_column if not task.startswith("mo-") else gym_task(task).score_column
    evaluated = runner.invoke(app, ["eval", folder.name, "--runs-dir", runs, "--episodes", "2"])
    assert evaluated.exit_code == 0, evaluated.output
    listed = runner.invoke(app, ["runs", "--runs-dir", runs])
    # The benchmark's listing is the one it always was; another task's runs are named by their task.
    expected = "deliveries" if task == "efficient-delivery" else task[:10]
    assert listed.exit_code == 0 and expected in listed.output
    compare = ["compare", "--runs-dir", runs, "--baseline", "method=pmorl"]  # the one run is the baseline
    compared = runner.invoke(app, [*compare, "--format", "csv"])
    assert compared.exit_code == 0, compared.output
    assert compared.output.splitlines()[1].count(",") > 3  # one row of the run's group
    label = get_task(task).score_label if not task.startswith("mo-") else "primary return"
    table = runner.invoke(app, compare, terminal_width=200)
    assert label in table.output
    plotted = runner.invoke(app, ["plot", "fig3a", "--runs-dir", runs, "--out", str(tmp_path / "f.png")])
    assert plotted.exit_code == 0, plotted.output
    assert (tmp_path / "f.png").stat().st_size > 0
    helpers = runner.invoke(app, ["plot", "helpers", "--runs-dir", runs, "--out", str(tmp_path / "h.png")])
    assert helpers.exit_code == 0, helpers.output
    assert (tmp_path / "h.png").stat().st_size > 0
    import json

    manifest = json.loads((folder / "manifest.json").read_text())
    assert score in manifest["summary"]
    if task != "efficient-delivery":  # the task declares no planner and no drawing: refused in one line
        for flags, said in ((["--planner"], "has no scripted planner"), (["--render", "ansi"], "no drawing")):
            refused = runner.invoke(app, ["eval", folder.name, "--runs-dir", runs, *flags])
            assert refused.exit_code == 1 and said in refused.output, refused.output
            assert len(refused.output.strip().splitlines()) == 1, refused.output
    if task != "efficient-delivery":
        assert folder.name.startswith(f"{task}-pmorl-")
        assert set(manifest["versions"]) > {"prefmorl", "numpy", "torch", "gymnasium", "pandas", "python"}
    assert_tampering_is_corrupt(runner, folder, tmp_path)


def _evaluated_and_drawn(tmp_path: Path, flag: str) -> tuple[Any, str, Path]:
    """A short run trained with `flag`, evaluated and its weights drawn (each asserted to succeed):
    the CLI runner, the runs folder and the run's folder."""
    from typer.testing import CliRunner

    from prefmorl_cli.cli.app import app

    runner, runs = CliRunner(), str(tmp_path / "runs")
    trained = runner.invoke(app, ["train", *SHORT_RUN, flag, "--runs-dir", runs])
    assert trained.exit_code == 0, trained.output
    (folder,) = [p for p in (tmp_path / "runs").iterdir() if (p / "manifest.json").is_file()]
    evaluated = runner.invoke(app, ["eval", folder.name, "--runs-dir", runs, "--episodes", "2"])
    assert evaluated.exit_code == 0, evaluated.output
    drawn = runner.invoke(app, ["plot", "weights", "--runs-dir", runs, "--out", str(tmp_path / "w.png")])
    assert drawn.exit_code == 0 and (tmp_path / "w.png").stat().st_size > 0, drawn.output
    return runner, runs, folder


def test_a_run_that_sees_its_helper_returns_evaluates_and_draws_its_weights_but_refuses_a_drawing(tmp_path):
    from prefmorl_cli.cli.app import app

    runner, runs, folder = _evaluated_and_drawn(tmp_path, "--w-helper-returns-input")
    refused = runner.invoke(app, ["eval", folder.name, "--runs-dir", runs, "--render", "ansi"])
    assert refused.exit_code == 1 and "helper returns" in refused.output, refused.output
    assert len(refused.output.strip().splitlines()) == 1, refused.output


def test_a_run_that_sees_the_repeat_flag_evaluates_draws_its_weights_and_plays_an_episode(tmp_path):
    from prefmorl_cli.cli.app import app
    from prefmorl_cli.experiment.store import open_run
    from prefmorl_cli.training.evaluation import one_episode_policy

    runner, runs, folder = _evaluated_and_drawn(tmp_path, "--w-repeat-input")
    played = runner.invoke(
        app, ["eval", folder.name, "--runs-dir", runs, "--episodes", "1", "--render", "ansi"]
    )
    assert played.exit_code == 0 and "deliveries" in played.output, played.output
    # The player's policy flags what its one episode has shown before.
    seen_inputs = []
    policy = one_episode_policy(
        lambda obs: seen_inputs.append(obs) or np.zeros(len(obs), int), open_run(folder).config
    )
    a, b = np.zeros((1, OBS_DIM), np.float32), np.ones((1, OBS_DIM), np.float32)
    for obs in (a, b, a):
        policy(obs)
    assert [float(x[0, -1]) for x in seen_inputs] == [0.0, 0.0, 1.0]
    assert seen_inputs[0].shape == (1, OBS_DIM + 1)


def assert_tampering_is_corrupt(runner, folder: Path, tmp_path: Path) -> None:
    """A run's manifest edited to another seed under its id is corrupt to `runs`, `eval`, `compare`
    and `plot`, each in one line naming the run's folder."""
    import json

    runs = str(folder.parent)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["config"]["seed"] = 9
    (folder / "manifest.json").write_text(json.dumps(manifest))
    listed = runner.invoke(app_of(), ["runs", "--runs-dir", runs, "--format", "csv"])
    assert listed.exit_code == 0 and ",corrupt,corrupt," in listed.output, listed.output
    assert "does not hash to the run's config_hash" in listed.output
    for args in (
        ["eval", folder.name, "--runs-dir", runs, "--episodes", "2"],
        ["compare", folder.name, "--runs-dir", runs, "--baseline", "method=pmorl"],
        ["plot", "fig3a", folder.name, "--runs-dir", runs, "--out", str(tmp_path / "t.png")],
    ):
        result = runner.invoke(app_of(), args)
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert result.exit_code == 1 and len(lines) == 1, (args, result.output)
        assert str(folder) in lines[0] and "config_hash" in lines[0], (args, result.output)


def app_of():
    from prefmorl_cli.cli.app import app

    return app


@pytest.mark.parametrize("task", ["minigrid-doorkey", "mo-lunar-lander-v3"])
def test_n_step_targets_are_bounded_by_the_tasks_own_episode_length(task, tmp_path):
    from typer.testing import CliRunner

    pytest.importorskip("minigrid" if task == "minigrid-doorkey" else "Box2D")
    # 150 steps: longer than Efficient Delivery's 100-step episodes, within DoorKey's 250 and Lunar
    # Lander's 1,000.
    args = ["train", *TASK_ARGS[task], *SHORT_RUN, "--n-step", "150", "--runs-dir", str(tmp_path)]
    trained = CliRunner().invoke(app_of(), args)
    assert trained.exit_code == 0, trained.output
    (folder,) = [p for p in tmp_path.iterdir() if (p / "manifest.json").is_file()]
    import json

    assert json.loads((folder / "manifest.json").read_text())["config"]["dqn"]["n_step"] == 150


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--task", "nope"], "unknown task 'nope'"),
        (["--env", "CartPole-v1"], "scalar reward"),
        (["--env", "MountainCarContinuous-v0"], "continuous action space"),
        (["--env", "four-room-v0", "--primary", "5"], "primary objective 5 is out of range"),
        (["--env", "four-room-v0", "--helpers", "1,7"], "helper objective 7 is out of range"),
        (["--env", "four-room-v0", "--objectives", "2"], "--objectives is Efficient Delivery's"),
        (["--primary", "1"], "--primary must be 0 on Efficient Delivery"),
        # Efficient Delivery's own settings are refused on another task even at their defaults.
        (["--env", "mo-lunar-lander-v3", "--objectives", "3"], "--objectives is Efficient Delivery's"),
        (["--task", "minigrid-doorkey", "--env-size", "10"], "--env-size is Efficient Delivery's"),
        (["--task", "minigrid-doorkey", "--env-episode-length", "100"], "Efficient Delivery's setting"),
        # A task's env kwargs are checked against the domains it declares, before any env is made.
        (["--task", "minigrid-doorkey", "--env-kwargs", '{"size": 1000000}'],
         "--env-kwargs size must be one of 5, 6, 8, 16, got 1000000"),
        (["--task", "minigrid-doorkey", "--env-kwargs", '{"max_steps": 0}'],
         "--env-kwargs max_steps must be"),
        (["--task", "minigrid-doorkey", "--env-kwargs", '{"sise": 5}'], "has no setting 'sise'"),
        (["--env-kwargs", '{"sise": 5}'], "has no setting 'sise' on efficient-delivery"),
        (["--helpers", "2"], "must be one of Efficient Delivery's selections"),
        # n-step and window lengths are bounded by the task's own episode length.
        (["--task", "minigrid-doorkey", "--n-step", "251"],
         "--n-step must be <= the episode length of minigrid-doorkey (250), got 251"),
        (["--n-step", "101"], "--n-step must be <= the episode length of efficient-delivery (100), got 101"),
        (["--env", "mo-mountaincar-v0", "--w-segment-length", "201"],
         "episode length of mo-mountaincar-v0 (200)"),
    ],
)  # fmt: skip
def test_bad_task_settings_are_one_line_errors_and_create_no_run(args, message, tmp_path):
    from typer.testing import CliRunner

    from prefmorl_cli.cli.app import app

    pytest.importorskip("mo_gymnasium")
    result = CliRunner().invoke(app, ["train", *args, "--steps", "100", "--runs-dir", str(tmp_path / "r")])
    assert result.exit_code != 0
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.output
    assert not (tmp_path / "r").exists()


def test_efficient_delivery_run_ids_and_records_do_not_change_with_tasks():
    from prefmorl_cli.config import PAPER_LEARNER, TaskConfig, TrainConfig, with_settings
    from prefmorl_cli.experiment.store import episodes_schema, run_id_for

    # The id every stored Figure 3 run (the paper's W) has had since before tasks existed.
    assert run_id_for(with_settings(TrainConfig(seed=0), PAPER_LEARNER)) == "pmorl-obj3-g0.9-s0-d6920150"
    paper = with_settings(TrainConfig(seed=0, task=TaskConfig()), PAPER_LEARNER)
    assert run_id_for(paper) == "pmorl-obj3-g0.9-s0-d6920150"
    assert episodes_schema(TrainConfig()).names == [
        "env_step", "episode", "env", "deliveries", "charges", "pickups", "crashed", "length", "epsilon",
    ]  # fmt: skip


#: The digest of `test_efficient_delivery_trains_bit_for_bit_as_before_tasks`'s run as the code before
#: the task interface (commit f740342) gives it, per CPU vendor and torch dispatch level: the matrix
#: kernels, and so the float results, are chosen per CPU (docs/runs.md#reproducibility; an Intel CPU
#: with AVX2 forced matches neither). Each was measured with that commit and with the current code.
BEFORE_TASKS_DIGEST = {
    ("GenuineIntel", "AVX512"): "724d14af1111b867",  # Intel Xeon
    ("AuthenticAMD", "AVX2"): "d6772a6fd634f217",  # AMD EPYC
}


def cpu_kind() -> tuple[str, str]:
    """(CPU vendor, torch's CPU dispatch level) of this machine; the vendor is "" off Linux."""
    cpuinfo = Path("/proc/cpuinfo")
    text = cpuinfo.read_text() if cpuinfo.exists() else ""
    vendor = next(
        (line.split(":", 1)[1].strip() for line in text.splitlines() if line.startswith("vendor_id")), ""
    )
    return vendor, torch.backends.cpu.get_cpu_capability()


def test_efficient_delivery_trains_bit_for_bit_as_before_tasks():
    """The frames and Q-network of a short pmorl run hash to what they were before the task interface."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_training_loop import tiny

    from prefmorl_cli.config import PAPER_LEARNER, with_settings
    from prefmorl_cli.training.loop import train

    result = train(with_settings(tiny("pmorl"), PAPER_LEARNER))  # the W of that time
    kind = cpu_kind()
    if kind not in BEFORE_TASKS_DIGEST:
        pytest.skip(f"no digest recorded for {kind} CPUs; add this machine's from commit f740342")
    # The frames and the Q-network's state (W's were not part of the digest recorded then).
    assert result.digest(learner=False) == BEFORE_TASKS_DIGEST[kind]


def test_expert_weights_given_at_the_benchmarks_default_are_trained_as_given_on_doorkey(tmp_path):
    from typer.testing import CliRunner

    from prefmorl_cli.config import TaskConfig, TrainConfig
    from prefmorl_cli.experiment.store import open_run
    from prefmorl_cli.tasks import resolve
    from prefmorl_cli.training.loop import Session

    pytest.importorskip("minigrid")
    args = ["--method", "expert", "--helpers", "1,2", "--expert-weights", "1,0.5,0.5"]
    trained = CliRunner().invoke(
        app_of(), ["train", *TASK_ARGS["minigrid-doorkey"], *SHORT_RUN, *args, "--runs-dir", str(tmp_path)]
    )
    assert trained.exit_code == 0, trained.output
    (folder,) = [p for p in tmp_path.iterdir() if (p / "manifest.json").is_file()]
    config = open_run(folder).config
    assert config.expert_weights == (1.0, 0.5, 0.5) and config.objective_indices == (0, 1, 2)
    rewards = Session(config).reward_fn(None, None, np.eye(3, dtype=np.float32))
    assert rewards.tolist() == [1.0, 0.5, 0.5]  # the reward the expert is trained on
    # Not given, the weights are the task's (over its expert objectives) or, over other helpers, ones.
    expert = TrainConfig(method="expert", task=TaskConfig(name="minigrid-doorkey"))
    assert resolve(expert).expert_weights == (0.0, 1.0) and resolve(expert).objective_indices == (0, 3)
    over_helpers = TrainConfig(method="expert", task=TaskConfig(name="minigrid-doorkey", helpers=(1,)))
    assert resolve(over_helpers).expert_weights == (1.0, 1.0)


#: The modules that may name Efficient Delivery: its task, its env, the planner (reference/), the
#: CLI's spellings of its settings (--objectives, --env-*) and its drawing (`Task.playback`).
DELIVERY_OWN = {"tasks/delivery.py", "envs/delivery.py", "cli/options.py", "cli/playback.py"}


def _delivery_tests(source: str) -> list[str]:
    """Where a module's code tests for Efficient Delivery by name: a comparison with the default
    task's name (or the task module's NAME, or the literal), an import of the task module, or a
    rule keyed on `former_identity` being given."""
    import ast

    names = {"DEFAULT_TASK", "DELIVERY", "DELIVERY_TASK"}
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module == "prefmorl_cli.tasks.delivery":
            found.append(f"line {node.lineno}: imports prefmorl_cli.tasks.delivery")
        if isinstance(node, ast.Compare):
            for operand in [node.left, *node.comparators]:
                for sub in ast.walk(operand):
                    named = (isinstance(sub, ast.Name) and sub.id in names) or (
                        isinstance(sub, ast.Attribute) and sub.attr in {*names, "former_identity"}
                    )
                    literal = isinstance(sub, ast.Constant) and sub.value == "efficient-delivery"
                    if named or literal:
                        found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def test_no_module_outside_the_benchmarks_own_tests_for_it_by_name():
    package = Path(prefmorl_cli.__file__).parent
    checked, found = 0, {}
    for path in sorted(package.rglob("*.py")):
        name = path.relative_to(package).as_posix()
        if name in DELIVERY_OWN or name.startswith("reference/"):
            continue
        checked += 1
        if hits := _delivery_tests(path.read_text()):
            found[name] = hits
    assert checked > 30 and not found, found


def test_the_check_for_delivery_by_name_notices_each_kind_of_test():
    hits = _delivery_tests(
        "from prefmorl_cli.tasks.delivery import NAME\n"
        "a = config.task.name == DEFAULT_TASK\n"
        "b = row.task in (None, DEFAULT_TASK)\n"
        "c = task.former_identity is not None\n"
        "d = name != 'efficient-delivery'\n"
        "e = task.id_prefix and name == other\n"
    )
    assert [hit.split(":")[0] for hit in hits] == ["line 1", "line 2", "line 3", "line 4", "line 5"]


def test_a_run_config_of_another_task_holds_no_delivery_setting():
    import dataclasses

    from prefmorl_cli.config import TaskConfig, TrainConfig
    from prefmorl_cli.tasks import resolve

    pytest.importorskip("minigrid")
    config = resolve(TrainConfig(task=TaskConfig(name="minigrid-doorkey")))
    paths = set(_dotted(dataclasses.asdict(config)))
    assert not paths & {"objectives", "env.size", "env.episode_length", "task.env_kwargs.battery_capacity"}
    assert not any(p.startswith(("env.", "task.env_kwargs.")) for p in paths), paths
    assert config.expert_weights != get_task("efficient-delivery").expert_weights


def _dotted(data: dict, prefix: str = "") -> list[str]:
    out = []
    for key, value in data.items():
        out += _dotted(value, f"{prefix}{key}.") if isinstance(value, dict) and value else [f"{prefix}{key}"]
    return out
