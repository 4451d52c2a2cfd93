"""The training loop: every method runs, reports its metrics, and is reproducible from its seed."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from gymnasium import spaces

from prefmorl_cli.api import PrefMORL
from prefmorl_cli.config import DQNConfig, LearnerConfig, TaskConfig, TrainConfig
from prefmorl_cli.tasks import get_task
from prefmorl_cli.training.loop import EpisodeRecorder, Session, fixed_reward, train, train_together


def tiny(method: str, **overrides) -> TrainConfig:
    return TrainConfig(
        method=method,
        total_steps=4_000,
        num_envs=4,
        eval_every=2_000,
        eval_episodes=8,
        dqn=DQNConfig(hidden=(32, 32), learning_starts=500, buffer_size=5_000, batch_size=32),
        learner=LearnerConfig(
            hidden=(16, 16), episodes_per_round=4, updates_per_round=3, buffer_capacity=30, top_k=10
        ),
        **overrides,
    )


def test_same_seed_gives_the_same_metrics():
    a, b = train(tiny("pmorl", seed=3)), train(tiny("pmorl", seed=3))
    for name in ("episodes", "weight_updates", "evals"):
        assert a.frames()[name].equals(b.frames()[name]), name
    c = train(tiny("pmorl", seed=4))
    assert not a.frames()["episodes"].equals(c.frames()["episodes"])


@pytest.mark.parametrize("method", ["pmorl", "dqn", "expert"])
def test_every_method_runs_and_reports_episodes_and_evaluations(method):
    result = train(tiny(method))
    frames = result.frames()
    assert list(frames["evals"]["env_step"]) == [2_000, 4_000]
    assert {"deliveries", "charges", "pickups", "crash_rate", "length"} <= set(frames["evals"])
    episodes = frames["episodes"]
    assert len(episodes) > 10 and {"env_step", "deliveries", "crashed", "epsilon", "length"} <= set(episodes)
    assert episodes["length"].between(1, 100).all()
    assert (len(frames["weight_updates"]) > 0) == (method == "pmorl")


def test_pmorl_reports_loss_accuracy_and_mean_weights_per_update():
    updates = train(tiny("pmorl", task=TaskConfig(helpers=(1,)))).frames()["weight_updates"]
    assert {"loss", "holdout_accuracy", "w_delivery", "w_charging"} <= set(updates)
    assert "w_acceleration" not in updates  # the two-objective setting does not see pickups
    assert updates["loss"].notna().all() and updates["w_delivery"].between(0, 1).all()


def test_dqn_baseline_rewards_only_deliveries_and_expert_uses_its_weights():
    objectives = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=np.float32)
    dqn = fixed_reward(np.ones(1, dtype=np.float32))(None, None, objectives[:, :1])
    assert dqn.tolist() == [1.0, 0.0, 0.0, 1.0]
    expert = fixed_reward(np.array([1.0, 0.5, 0.25], dtype=np.float32))(None, None, objectives)
    assert expert.tolist() == [1.0, 0.5, 0.25, 1.75]


def test_episode_recorder_turns_finished_episodes_into_trajectories_of_their_events():
    task = get_task("efficient-delivery")
    recorder = EpisodeRecorder(
        num_envs=2, episode_length=10, num_objectives=2, obs_dim=10, reward_dim=3, metrics=task.episode_record
    )
    obs = np.arange(20, dtype=np.float32).reshape(2, 10)
    steps = [
        (np.array([[0, 1, 0], [0, 0, 0]]), [False, False]),
        (np.array([[0, 0, 0], [1, 0, 1]]), [False, False]),
        (np.array([[1, 0, 0], [0, 0, 0]]), [True, False]),
    ]
    finished = []
    for reward, done in steps:
        reward = reward.astype(np.float32)
        done = np.array(done)
        finished += recorder.record(obs, np.array([1, 2]), reward, reward[:, [0, 1]], done, done)
    assert len(finished) == 1
    episode = finished[0]
    assert (
        episode.metrics["deliveries"] == 1.0
        and episode.metrics["charges"] == 1.0
        and episode.metrics["length"] == 3
    )
    assert episode.trajectory.evaluation.tolist() == [1.0, 1.0]
    assert episode.trajectory.num_events == 2  # the step with no event is not stored
    assert recorder.length.tolist() == [0, 3]


def test_a_helper_earned_again_where_the_episode_already_was_is_unpaid_and_costs_stay():
    task = get_task("efficient-delivery")
    recorder = EpisodeRecorder(
        num_envs=2, episode_length=4, num_objectives=3, obs_dim=2, reward_dim=3, metrics=task.episode_record
    )
    here, there = np.array([0.0, 1.0], dtype=np.float32), np.array([0.5, 1.0], dtype=np.float32)
    # Env 0 goes here -> there -> here, paid a helper each time it acts at `here` with action 1;
    # env 1 is paid at three different states.
    path = [
        (np.stack([here, here]), [1, 1]),
        (np.stack([there, there]), [0, 1]),
        (np.stack([here, here + 0.25]), [1, 1]),
        (np.stack([here, here + 0.5]), [1, 1]),
    ]
    paid = []
    for t, (obs, actions) in enumerate(path):
        actions = np.array(actions)
        reward = np.array([[0.0, 1.0, -0.5], [0.0, 1.0, 0.0]], dtype=np.float32)
        learned = reward.copy()
        recorder.unpay_repeats(obs, actions, learned)
        paid.append(learned)
        done = np.array([t == 3, False])
        finished = recorder.record(obs, actions, reward, learned, done, done)
    # Env 0: paid at its first visit of (here, 1) and at (there, 0); its returns to (here, 1) pay no
    # helper, but the cost (-0.5) stays. Env 1 never repeats and is paid every time.
    assert [p[0].tolist() for p in paid] == [[0, 1, -0.5], [0, 1, -0.5], [0, 0, -0.5], [0, 0, -0.5]]
    assert [p[1].tolist() for p in paid] == [[0, 1, 0]] * 4
    # The episode's metrics count what the env paid; its trajectory (what W is fitted on) what was paid.
    (episode,) = finished
    assert episode.metrics["charges"] == 4.0
    assert episode.trajectory.evaluation.tolist() == [0.0, 2.0, -2.0]
    # A new episode starts with nothing seen.
    learned = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]], dtype=np.float32)
    recorder.unpay_repeats(np.stack([here, here]), np.array([1, 1]), learned)
    assert learned[0].tolist() == [0.0, 1.0, 0.0] and learned[1].tolist() == [0.0, 0.0, 0.0]


def test_bad_settings_are_refused_before_training():
    with pytest.raises(ValueError, match="helpers"):
        train(tiny("pmorl", task=TaskConfig(helpers=(1, 2, 3))))
    with pytest.raises(ValueError, match="gamma"):
        train(TrainConfig(dqn=DQNConfig(gamma=1.5)))


def assert_identical_results(a, b) -> None:
    """Every metrics table and every Q-network parameter of two training results, bit for bit."""
    for name, frame in a.frames().items():
        pd.testing.assert_frame_equal(frame, b.frames()[name], check_exact=True)
    for x, y in zip(a.agent.online.parameters(), b.agent.online.parameters(), strict=True):
        assert torch.equal(x, y)


def numpy_tiny(method: str, **overrides) -> TrainConfig:
    config = tiny(method, **overrides)
    return dataclasses.replace(config, dqn=dataclasses.replace(config.dqn, backend="numpy"))


@pytest.mark.long
@pytest.mark.parametrize("method", ["pmorl", "dqn", "expert"])
def test_seeds_trained_together_give_exactly_what_each_gives_alone(method):
    configs = [numpy_tiny(method, seed=seed) for seed in (3, 4, 5)]
    together = train_together(configs)
    for config, member in zip(configs, together, strict=True):
        alone = train(config)
        assert_identical_results(alone, member)
    assert not together[0].frames()["episodes"].equals(together[1].frames()["episodes"])


def test_torch_seeds_trained_together_give_exactly_what_each_gives_alone():
    """The one loop takes K members on either backend: the torch DQN updates each member in turn."""
    configs = [dataclasses.replace(tiny("pmorl", seed=seed), total_steps=2_000) for seed in (3, 4)]
    together = train_together(configs)
    for config, member in zip(configs, together, strict=True):
        assert_identical_results(train(config), member)
        assert len(member.weight_updates) > 0
    assert not together[0].frames()["episodes"].equals(together[1].frames()["episodes"])


def test_collecting_never_fits_w_the_loop_does_when_due():
    from prefmorl_cli.training.loop import Session

    session = Session(tiny("pmorl"))
    per_round, rng = session.config.learner.episodes_per_round, np.random.default_rng(0)
    while session.episodes_since_fit < 3 * per_round:  # random play: episodes TPD can tell apart
        session.collect(rng.integers(0, 4, session.config.num_envs), 1.0)
    assert session.fit_due() and session.result.weight_updates == []
    session.fit_weights()
    assert not session.fit_due() and session.episodes_since_fit == 0
    assert len(session.result.weight_updates) == session.config.learner.updates_per_round


def test_members_of_different_settings_are_refused():
    with pytest.raises(ValueError, match="only in their seed"):
        train_together(
            [numpy_tiny("pmorl", seed=0), numpy_tiny("pmorl", seed=1, task=TaskConfig(helpers=(1,)))]
        )


def test_the_numpy_backend_resumes_bit_exactly_from_a_checkpoint():
    config = dataclasses.replace(numpy_tiny("pmorl"), checkpoint_every=1_000)
    states = {}
    full = train(config, checkpoint=lambda step, session: states.setdefault(step, session.state_dict()))
    resumed = train(config, resume=states[2_000])
    assert_identical_results(full, resumed)


def numpy_w_tiny(**overrides) -> TrainConfig:
    config = numpy_tiny("pmorl", **overrides)
    return dataclasses.replace(config, learner=dataclasses.replace(config.learner, backend="numpy"))


def test_the_numpy_w_fit_resumes_bit_exactly_and_trains_seeds_together_as_alone():
    config = dataclasses.replace(numpy_w_tiny(), checkpoint_every=1_000)
    states = {}
    full = train(config, checkpoint=lambda step, session: states.setdefault(step, session.state_dict()))
    assert len(full.weight_updates) > 0
    resumed = train(config, resume=states[2_000])
    together = train_together([config, numpy_w_tiny(seed=8)])[0]
    for other in (resumed, together):
        for name, frame in full.frames().items():
            pd.testing.assert_frame_equal(frame, other.frames()[name], check_exact=True)
        for x, y in zip(full.learner.network.parameters(), other.learner.network.parameters(), strict=True):
            assert torch.equal(x, y)
    # Against the torch fit: the first step is the same step up to float32 rounding, and the
    # rounding is enough to make the runs differ.
    reference = train(numpy_tiny("pmorl"))
    ours, theirs = full.frames()["weight_updates"], reference.frames()["weight_updates"]
    assert ours["loss"].iloc[0] == pytest.approx(theirs["loss"].iloc[0], rel=1e-5)
    assert not ours["loss"].equals(theirs["loss"])


def backends_curves(seeds: range, steps: int, method: str) -> dict[str, np.ndarray]:
    """Greedy-evaluation deliveries (seeds x eval points) of both backends on the same seeds."""
    curves = {}
    for backend in ("torch", "numpy"):
        configs = [
            TrainConfig(
                method=method,
                seed=seed,
                total_steps=steps,
                eval_every=steps // 3,
                eval_episodes=50,
                dqn=DQNConfig(hidden=(64, 64), learning_starts=1_000, backend=backend),
            )
            for seed in seeds
        ]
        if backend == "torch":
            results = [train(config) for config in configs]
        else:
            results = train_together(configs)
        curves[backend] = np.array([r.frames()["evals"]["deliveries"].to_numpy() for r in results])
    return curves


def assert_indistinguishable(curves: dict[str, np.ndarray]) -> None:
    """Each eval point: a permutation test of the across-seed means must not tell the backends apart.

    Float summation order differs between torch's and NumPy's matrix products, so the same seed
    does not give the same curve bit for bit (the first greedy action that flips sends the two runs
    down different trajectories); the claim is that the two curves come from one distribution.
    """
    from scipy.stats import permutation_test

    reference, fast = curves["torch"], curves["numpy"]
    assert reference.shape == fast.shape
    assert reference[:, -1].mean() > 0.2  # the budget must show learning, or the test proves nothing
    for point in range(reference.shape[1]):
        test = permutation_test(
            (reference[:, point], fast[:, point]),
            lambda x, y: np.mean(x) - np.mean(y),
            n_resamples=2_000,
            rng=np.random.default_rng(point),
        )
        assert test.pvalue > 0.01, (point, reference[:, point], fast[:, point])


@pytest.mark.long
def test_the_numpy_backend_learns_as_the_torch_reference_does():
    assert_indistinguishable(backends_curves(range(6), 15_000, "dqn"))


@pytest.mark.slow
def test_the_numpy_backend_learns_as_the_torch_reference_does_at_a_longer_budget():
    assert_indistinguishable(backends_curves(range(10), 60_000, "pmorl"))


def test_numpy_reward_counts_only_the_objectives_that_fired():
    from prefmorl_cli.training.loop import Session, numpy_reward

    session = Session(numpy_tiny("pmorl"))
    reward = numpy_reward(session)
    rng = np.random.default_rng(1)
    obs = rng.random((6, 10), dtype=np.float32)
    actions = rng.integers(0, 4, 6)
    objectives = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 0, 0]], np.float32)
    expected = session.learner.reward(obs, actions, objectives)
    np.testing.assert_allclose(reward(obs, actions, objectives), expected, rtol=1e-5, atol=1e-6)
    assert reward(obs, actions, objectives)[[0, 5]].tolist() == [0.0, 0.0]


def test_n_step_returns_discount_each_windows_rewards_and_its_bootstrap():
    from prefmorl_cli.agents.replay_buffer import NStepBatch, ReplayBatch
    from prefmorl_cli.training.loop import n_step_returns

    objectives = np.array([[[1.0], [0.0], [2.0]], [[0.0], [3.0], [5.0]]], dtype=np.float32)
    valid = np.array([[True, True, True], [True, True, False]])
    obs = np.zeros((2, 3, 10), dtype=np.float32)
    first = ReplayBatch(obs[:, 0], np.zeros(2, np.int64), objectives[:, 0], obs[:, 0], np.zeros(2, bool),
                        np.zeros(2, bool))  # fmt: skip
    window = NStepBatch(first, obs, np.zeros((2, 3), np.int64), objectives, valid)
    returns, discounts = n_step_returns(window, lambda o, a, r: 2.0 * r[:, 0], gamma=0.5)
    np.testing.assert_allclose(returns, [2.0 * (1 + 0.25 * 2), 2.0 * (0.5 * 3)])  # row 2's step 3 is cut
    np.testing.assert_allclose(discounts, [0.125, 0.25])


@pytest.mark.parametrize("method", ["pmorl", "expert"])
def test_n_step_training_changes_the_run_and_both_backends_agree(method):
    n_step = dataclasses.replace(tiny(method).dqn, n_step=3)
    torch_run = train(dataclasses.replace(tiny(method), dqn=n_step))
    numpy_run = train(dataclasses.replace(tiny(method), dqn=dataclasses.replace(n_step, backend="numpy")))
    one_step = train(tiny(method))
    episodes = {name: run.frames()["episodes"] for name, run in
                (("torch", torch_run), ("numpy", numpy_run), ("one", one_step))}  # fmt: skip
    assert not episodes["torch"].equals(episodes["one"])
    # Float summation order differs between the backends (see test_ensemble for the exact check of
    # the targets), so after 4k steps the parameters agree closely, not bit for bit.
    for x, y in zip(torch_run.agent.online.parameters(), numpy_run.agent.online.parameters(), strict=True):
        assert torch.allclose(x, y, atol=5e-2)


# --- prioritised replay ------------------------------------------------------------------------


def prioritized_tiny(backend: str = "numpy", **overrides) -> TrainConfig:
    config = tiny("pmorl", **overrides)
    dqn = dataclasses.replace(config.dqn, backend=backend, prioritized_replay=True)
    return dataclasses.replace(config, dqn=dqn, checkpoint_every=1_000)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_a_prioritized_run_resumes_bit_exactly_from_a_checkpoint(backend):
    config = prioritized_tiny(backend)
    states = {}
    full = train(config, checkpoint=lambda step, session: states.setdefault(step, session.state_dict()))
    # The checkpoint holds priorities set from TD errors, not only the 1.0 of new transitions.
    priorities = states[2_000]["replay"]["priorities"].numpy()
    assert len(np.unique(priorities)) > 100
    resumed = train(config, resume=states[2_000])
    assert_identical_results(full, resumed)
    uniform_dqn = dataclasses.replace(config.dqn, prioritized_replay=False)
    uniform = train(dataclasses.replace(config, dqn=uniform_dqn))
    assert not full.frames()["episodes"].equals(uniform.frames()["episodes"])


def test_prioritized_seeds_trained_together_give_exactly_what_each_gives_alone():
    configs = [prioritized_tiny(seed=seed) for seed in (3, 4)]
    together = train_together(configs)
    for config, member in zip(configs, together, strict=True):
        alone = train(config)
        assert_identical_results(alone, member)


def test_the_importance_weight_exponent_anneals_from_priority_beta_to_one():
    from prefmorl_cli.training.loop import Session

    session = Session(prioritized_tiny())
    assert session.priority_beta() == 0.4
    session.env_steps = 2_000
    assert session.priority_beta() == pytest.approx(0.7)
    session.env_steps = 4_000
    assert session.priority_beta() == 1.0


def test_prioritized_replay_settings_out_of_range_are_refused():
    from prefmorl_cli.config import validate

    base = DQNConfig(prioritized_replay=True)
    with pytest.raises(ValueError, match="dqn.prioritized_replay needs one-step targets, got dqn.n_step 3"):
        validate(TrainConfig(dqn=dataclasses.replace(base, n_step=3)))
    with pytest.raises(ValueError, match="priority_alpha"):
        validate(TrainConfig(dqn=dataclasses.replace(base, priority_alpha=-0.1)))
    for beta in (-0.1, 1.5):
        with pytest.raises(ValueError, match="priority_beta"):
            validate(TrainConfig(dqn=dataclasses.replace(base, priority_beta=beta)))
    validate(TrainConfig(dqn=dataclasses.replace(base, priority_alpha=0.0, priority_beta=1.0)))


@pytest.mark.parametrize(
    ("inputs", "helper_max"), [("state-action", 1.0), ("state-action", 4.0), ("state", 1.0)]
)
def test_rewards_of_members_together_are_bit_for_bit_each_members_own(inputs, helper_max):
    """`rewards_together` gives every member exactly the rewards its own `numpy_reward` gives, also
    for members with no event in their batch, and for batches without any event."""
    from prefmorl_cli.preference.weight_learner import WeightLearner
    from prefmorl_cli.training.loop import numpy_reward, rewards_together

    rng = np.random.default_rng(7)
    config = LearnerConfig(hidden=(16, 16), weight_inputs=inputs, helper_weight_max=helper_max)
    learners = []
    for k in range(4):
        torch.manual_seed(k)
        learner = WeightLearner(10, 4, 3, config)
        with torch.no_grad():  # away from the zeroed heads, so that the members differ
            for param in learner.network.parameters():
                param.add_(torch.randn_like(param))
        learners.append(learner)
    members, size = len(learners), 64
    for share in (0.0, 0.05, 0.3, 1.0):
        obs = rng.standard_normal((members, size, 10)).astype(np.float32)
        actions = rng.integers(0, 4, size=(members, size))
        objectives = np.where(
            rng.random((members, size, 3)) < share, rng.standard_normal((members, size, 3)), 0
        )
        objectives = objectives.astype(np.float32)
        objectives[1] = 0.0  # a member without any event
        together = rewards_together([member.network for member in learners], obs, actions, objectives)
        for k, learner in enumerate(learners):
            session = type("S", (), {"learner": learner, "helper_budget": None})()
            own = numpy_reward(session)(obs[k], actions[k], objectives[k])
            assert together[k].dtype == np.float32
            assert np.array_equal(together[k].view(np.int32), own.view(np.int32)), (share, k)


class Switch(gym.Env):
    """A switch the agent flips with action 1; turning it on pays the helper (reward [goal, on])."""

    def __init__(self, max_steps: int = 8):
        self.max_steps = max_steps
        self.observation_space = spaces.Box(0.0, 1.0, (2,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.reward_space = spaces.Box(0.0, 1.0, (2,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.on, self.t = 0, 0
        return np.eye(2, dtype=np.float32)[self.on], {}

    def step(self, action):
        self.t += 1
        reward = np.zeros(2, dtype=np.float32)
        if action == 1:
            self.on = 1 - self.on
            reward[1] = float(self.on)
        return np.eye(2, dtype=np.float32)[self.on], reward, False, self.t >= self.max_steps, {}


@pytest.mark.parametrize(
    ("repeats", "q_paid", "fitted"),
    [
        ("paid", [1, 0, 1, 0, 1, 0, 1, 0], 4.0),
        ("unpaid", [1, 0] + [0] * 6, 1.0),
        ("unpaid-to-q", [1, 0] + [0] * 6, 4.0),
    ],
)
def test_a_switch_turned_on_again_pays_q_and_ws_fit_as_helper_repeats_says(repeats, q_paid, fitted):
    model = PrefMORL(
        Switch, name="switch-repeats", helpers=(1,), num_envs=1, **{"learner.helper_repeats": repeats}
    )
    session = Session(model.config)
    for _ in range(8):  # one episode of flipping every step: on, off, on, off, ...
        session.collect(np.array([1]), epsilon=1.0)
    assert session.replay.objectives[:8, 1].tolist() == q_paid
    (trajectory,) = session.trajectories.trajectories
    assert trajectory.evaluation.tolist() == [0.0, fitted]
    # The episode's record counts every turn on, paid or not.
    assert session.result.episodes[0]["return_r1"] == 4.0
