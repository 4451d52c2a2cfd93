"""`bench_sb3` (SB3's DQN and prefmorl's on one budget, scored on the same seeds; needs prefmorl[sb3])
and the matrix-product floor under `bench train`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import pandas as pd
import pytest
import torch

from prefmorl_cli.agents.numpy_ensemble import QEnsemble
from prefmorl_cli.bench import (
    COUNTED_CALLS,
    ZOO_LUNAR_LANDER_DQN,
    JobWork,
    LibraryBenchResult,
    Product,
    SpeedResult,
    backward_products,
    bench_lunar_lander,
    bench_sb3,
    counting_work,
    job_products,
    sb3_dqn_kwargs,
    time_products,
    zoo_lunar_lander_config,
)
from prefmorl_cli.config import DQNConfig, LearnerConfig, TrainConfig
from prefmorl_cli.envs import SCALAR_ENV_ID
from prefmorl_cli.experiment.sweeps import load_sweep
from prefmorl_cli.preference import weight_learner as weights
from prefmorl_cli.training import loop as train
from prefmorl_cli.training.loop import train_together


@pytest.fixture
def sb3():
    return pytest.importorskip(
        "stable_baselines3", reason="stable-baselines3 is the optional extra prefmorl[sb3]"
    )


def test_sb3_is_configured_with_prefmorls_dqn_hyper_parameters(sb3) -> None:
    config = DQNConfig()
    model = sb3.DQN("MlpPolicy", gym.make(SCALAR_ENV_ID), seed=0, device="cpu", **sb3_dqn_kwargs(config))
    assert (model.gamma, model.batch_size, model.buffer_size) == (0.9, 128, 100_000)
    assert (model.learning_starts, model.train_freq.frequency, model.gradient_steps) == (5_000, 4, 1)
    # prefmorl updates its target every 1000 gradient steps, one per 4 env steps.
    assert model.target_update_interval == 4_000
    assert model.exploration_schedule(1.0) == 1.0 and model.exploration_schedule(0.0) == 0.05
    assert model.exploration_schedule(0.8) == pytest.approx(1.0 - 0.5 * 0.95)  # halfway through the decay
    assert model.replay_buffer.handle_timeout_termination is False
    linears = [m for m in model.q_net.q_net if hasattr(m, "out_features")]
    assert [m.out_features for m in linears] == [*config.hidden, 4]
    optimizer = model.policy.optimizer
    assert optimizer.param_groups[0]["lr"] == 5e-4 and optimizer.param_groups[0]["eps"] == 1e-8
    assert (
        sb3_dqn_kwargs(dataclasses.replace(config, target_update_interval=10))["target_update_interval"] == 40
    )


def test_bench_sb3_reports_both_trainers_on_the_same_budget_and_evaluation_episodes(sb3) -> None:
    threads = torch.get_num_threads()
    results = bench_sb3(steps=800, seed=0, eval_episodes=5, eval_seed=7, threads=1)
    assert torch.get_num_threads() == threads
    assert [r.name for r in results] == ["stable-baselines3 DQN", "prefmorl dqn"]
    for result in results:
        assert isinstance(result, LibraryBenchResult)
        assert result.steps == 800 and result.seconds > 0.0
        assert result.steps_per_second == pytest.approx(800 / result.seconds)
        assert result.evaluation.episodes == 5
        assert 0.0 <= result.deliveries == result.evaluation.deliveries
        row = result.to_dict()
        assert row["name"] == result.name and row["deliveries"] == result.deliveries


# -- the matrix-product floor ------------------------------------------------------------------------

Q_WIDTHS = [10, 64, 64, 4]


def layer_sum(widths: list[int], skip_first: bool = False) -> int:
    """Sum of in x out over the layers (optionally without the first)."""
    pairs = list(zip(widths[:-1], widths[1:], strict=True))
    return sum(i * o for i, o in pairs[1 if skip_first else 0 :])


def test_backward_products_give_every_weight_gradient_and_no_gradient_into_the_data() -> None:
    products = backward_products("Q", Q_WIDTHS, stack=5, rows=128, calls=1)
    shapes = [(p.m, p.k, p.n) for p in products]
    # (in, rows) x (rows, out) per layer, last layer first; inputs (rows, out) x (out, in) but the first's.
    assert shapes == [(64, 128, 4), (128, 4, 64), (64, 128, 64), (128, 64, 64), (10, 128, 64)]
    assert all(p.stack == 5 for p in products)


def test_job_products_count_every_flop_of_the_q_updates_and_the_acting() -> None:
    work = JobWork(q_updates={(5, 128): 7}, q_forwards={(5, 8): 3})
    products = job_products(TrainConfig(method="dqn"), work)
    b, full, inner = 128, layer_sum(Q_WIDTHS), layer_sum(Q_WIDTHS, skip_first=True)
    # Online pass over 2B rows (s and s'), target over B, weight and input gradients over B.
    update = 2 * 5 * (2 * b * full + b * full + b * full + b * inner)
    acting = 2 * 5 * 8 * full
    assert sum(p.flops for p in products) == 7 * update + 3 * acting


@pytest.mark.parametrize(("inputs", "heads"), [("state-action", 12), ("state", 3), ("constant", None)])
def test_w_products_use_the_mean_rows_and_the_heads_the_weight_inputs_give(inputs, heads) -> None:
    config = TrainConfig(learner=LearnerConfig(weight_inputs=inputs))
    work = JobWork(
        w_steps=4, w_rows=4 * 300 + 2, reward_calls=10, reward_rows=200, w_passes=2, w_pass_rows=900
    )
    products = [p for p in job_products(config, work) if p.name.startswith("W")]
    if heads is None:
        assert products == []  # one free vector: nothing to multiply
        return
    widths = [10, 64, 64, heads]
    fit = sum(p.flops for p in products if p.name.startswith("W fit"))
    reward = sum(p.flops for p in products if p.name.startswith("W reward"))
    other = sum(p.flops for p in products if p.name.startswith("W other"))
    assert fit == 4 * 2 * 300 * (2 * layer_sum(widths) + layer_sum(widths, skip_first=True))
    assert reward == 10 * 2 * 20 * layer_sum(widths)
    assert other == 2 * 2 * 450 * layer_sum(widths)


def test_a_job_without_w_work_multiplies_nothing_for_w() -> None:
    products = job_products(TrainConfig(), JobWork(q_updates={(1, 128): 2}))
    assert products and not [p for p in products if p.name.startswith("W")]


def test_counted_work_matches_what_the_run_did_and_leaves_its_numbers_alone() -> None:
    config = TrainConfig(total_steps=6_000, eval_every=6_000, eval_episodes=3, seed=4)
    configs = [config, dataclasses.replace(config, seed=5)]
    before = [vars(owner)[function.__name__] for owner, function, _ in COUNTED_CALLS]
    with counting_work() as work:
        counted = train_together(configs)
    plain = train_together(configs)
    for a, b in zip(counted, plain, strict=True):
        for name, frame in a.frames().items():
            pd.testing.assert_frame_equal(frame, b.frames()[name], check_exact=True)
    # Every gradient step of the ensemble is one call for both members; Adam counts them per member.
    (adam_steps,) = {int(s["step"]) for r in counted for s in r.agent.optimizer.state.values()}
    assert work.q_updates == {(2, 128): adam_steps}
    assert work.w_steps == sum(len(r.weight_updates) for r in counted) > 0
    # One pass of W over the buffer's event steps per round, for the round's mean weights.
    rounds = sum(len({u["env_step"] for u in r.weight_updates}) for r in counted)
    assert work.w_passes == rounds
    assert 0 < work.w_rows and 0 < work.reward_rows <= 128 * work.reward_calls
    assert (2, 8) in work.q_forwards  # acting: both members' 8 envs in one pass
    # The wrappers are gone after the block.
    assert [vars(owner)[function.__name__] for owner, function, _ in COUNTED_CALLS] == before
    assert train.numpy_weights is weights.numpy_weights


def test_timed_products_keep_the_calls_and_take_the_faster_kernel() -> None:
    products = [
        Product("a", 2, 16, 8, 4, calls=10),
        Product("b", 1, 16, 8, 4, calls=3),
        Product("c", 2, 16, 8, 4, 1),
    ]
    timed = time_products(products, budget=0.001)
    assert [(t.name, t.calls) for t in timed] == [("a", 10), ("b", 3), ("c", 1)]
    for t in timed:
        assert t.numpy_seconds > 0 and t.torch_seconds > 0
        assert t.seconds == t.calls * min(t.numpy_seconds, t.torch_seconds)
    # One shape is timed once.
    assert (timed[0].numpy_seconds, timed[0].torch_seconds) == (
        timed[2].numpy_seconds,
        timed[2].torch_seconds,
    )


# -- how the bench wraps the training code -------------------------------------------------------


def _tiny(**changes) -> TrainConfig:
    small = TrainConfig(
        total_steps=1_600, num_envs=4, eval_every=800, eval_episodes=2, checkpoint_every=400,
        dqn=DQNConfig(hidden=(8,), batch_size=16, learning_starts=400),
        learner=LearnerConfig(hidden=(8,), episodes_per_round=2, updates_per_round=1),
    )  # fmt: skip
    return dataclasses.replace(small, **changes)


def test_short_runs_make_every_call_the_bench_times_or_counts(tmp_path) -> None:
    """A call the training code stops making (or makes some other way) would be timed as zero."""
    from prefmorl_cli.bench import PHASE_CALLS, REWARD_FACTORIES, wrapped
    from prefmorl_cli.experiment.runner import train_and_store

    targets = [(owner, function) for owner, function, _ in (*PHASE_CALLS, *COUNTED_CALLS)]
    targets += list(REWARD_FACTORIES)
    made: set[str] = set()

    def spy(original):
        def call(*args, **kwargs):
            made.add(original.__qualname__)
            return original(*args, **kwargs)

        return call

    numpy_dqn = dataclasses.replace(_tiny().dqn, backend="numpy")
    torch_dqn = dataclasses.replace(_tiny().dqn, backend="torch")
    with wrapped([(owner, function, spy) for owner, function in dict.fromkeys(targets)]):
        for config in (
            _tiny(dqn=numpy_dqn),  # pmorl on the ensemble: W's rewards of all members together
            _tiny(dqn=dataclasses.replace(numpy_dqn, n_step=2)),  # n-step windows: the NumPy reward
            _tiny(dqn=torch_dqn),  # pmorl on the torch DQN: W's own reward
            _tiny(method="dqn", dqn=torch_dqn),  # fixed weights
        ):
            train_and_store(config, tmp_path)
    assert {function.__qualname__ for _, function in targets} - made == set()


def test_wrapping_refuses_an_owner_that_does_not_make_the_call() -> None:
    from prefmorl_cli.bench import wrapped

    # DQN holds no `evaluate_task`: wrapping the call there would time nothing.
    with pytest.raises(AttributeError, match="has no evaluate_task"):
        with wrapped([(train.DQN, train.evaluate_task, lambda f: f)]):
            pass
    assert "evaluate_task" not in vars(train.DQN)
    # A refused entry undoes the ones wrapped before it.
    before = vars(QEnsemble)["update"]
    with pytest.raises(AttributeError):
        with wrapped([(QEnsemble, QEnsemble.update, lambda f: f), (train, QEnsemble.act, lambda f: f)]):
            pass
    assert vars(QEnsemble)["update"] is before


def test_timed_rewards_keep_the_w_they_run_so_members_are_still_rewarded_together() -> None:
    """The bench times the rewards `numpy_reward` builds; its wrapper must keep their W, or
    `sample_together` would compute the members' rewards one by one under the bench only."""
    from prefmorl_cli.bench import _PhaseTimer, wrapped

    session = train.Session(_tiny(dqn=dataclasses.replace(_tiny().dqn, backend="numpy")))
    with wrapped(_PhaseTimer().calls()):
        reward = train.numpy_reward(session)
    assert reward.weight_network is session.learner.network


def test_the_lunar_lander_bench_trains_at_the_settings_of_the_sweep_file() -> None:
    sweep = Path(__file__).resolve().parent.parent / "sweeps" / "mo-lunar-lander.toml"
    designer = next(
        c for c in load_sweep(sweep).configs if c.method == "expert" and c.expert_weights == (1, 1, 0.3, 0.03)
    )
    ours = zoo_lunar_lander_config(designer.total_steps, designer.seed)
    # The bench evaluates once, on one episode, so that its wall time is training.
    assert (
        dataclasses.replace(ours, eval_every=designer.eval_every, eval_episodes=designer.eval_episodes)
        == designer
    )


def test_sb3_takes_the_zoo_config_as_the_zoo_gives_it(sb3) -> None:
    model = sb3.DQN("MlpPolicy", gym.make("LunarLander-v3"), seed=0, device="cpu", **ZOO_LUNAR_LANDER_DQN)
    assert (model.learning_rate, model.batch_size, model.buffer_size, model.gamma) == (
        6.3e-4,
        128,
        50_000,
        0.99,
    )
    assert (model.learning_starts, model.train_freq.frequency, model.gradient_steps) == (0, 4, -1)
    assert model.target_update_interval == 250 and model.max_grad_norm == 10 and model.tau == 1.0
    assert model.exploration_schedule(1.0) == 1.0 and model.exploration_schedule(0.88) == pytest.approx(0.1)
    linears = [m for m in model.q_net.q_net if hasattr(m, "out_features")]
    assert [m.out_features for m in linears] == [256, 256, 4]


@pytest.mark.long
def test_bench_lunar_lander_times_sb3_and_prefmorl_jobs_per_core(sb3) -> None:
    results = bench_lunar_lander(steps=1_000, members=2)
    assert [(r.seeds, r.steps) for r in results] == [(1, 1_000), (1, 1_000), (2, 1_000), (2, 1_000)]
    for result in results:
        assert isinstance(result, SpeedResult) and result.seconds > 0 and result.cpu_seconds > 0
        assert result.steps_per_cpu_second == pytest.approx(result.seeds * 1_000 / result.cpu_seconds)
