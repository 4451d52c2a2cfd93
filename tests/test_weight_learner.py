"""Tests of the weight network W(s, a) and its Bradley-Terry fit on TPD pairs."""

from __future__ import annotations

import dataclasses
import io
import itertools
from collections.abc import Iterator

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from prefmorl_cli.cli.options import build_config, flags
from prefmorl_cli.config import LearnerConfig, TrainConfig, validate
from prefmorl_cli.preference import tpd
from prefmorl_cli.preference import weight_learner as weights_module
from prefmorl_cli.preference.trajectory_buffer import Trajectory
from prefmorl_cli.preference.weight_learner import (
    WEIGHT_INPUTS,
    WeightLearner,
    WeightNetwork,
    _draw_pairs,
    numpy_weights,
    pearson,
)

OBS_DIM = 4
N_ACTIONS = 3
N_OBJECTIVES = 3


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> Iterator[None]:
    # Intra-op threads on batches this small are pure overhead; on a busy 2-core machine they made
    # the fits here tens of times slower.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


#: The paper's W (the sigmoid output, the Pareto tie-break everywhere), which most tests here are about.
PAPER = LearnerConfig(hidden=(32, 32), weight_output="sigmoid", tie_break="everywhere")


def make_learner(seed: int = 0, **overrides: object) -> WeightLearner:
    config = dataclasses.replace(PAPER, **overrides)
    torch.manual_seed(seed)
    return WeightLearner(OBS_DIM, N_ACTIONS, N_OBJECTIVES, config)


def randomise_head(learner: WeightLearner, seed: int = 1) -> None:
    """Move the head off its zero init so that weights differ across states, objectives and actions."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        head = learner.network.head
        head.weight.copy_(torch.randn(head.weight.shape, generator=generator) * 3.0)
        head.bias.copy_(torch.randn(head.bias.shape, generator=generator) * 3.0)


def trajectory(
    evaluation: np.ndarray,
    obs: np.ndarray,
    actions: np.ndarray,
    objectives: np.ndarray,
    times: np.ndarray | None = None,
) -> Trajectory:
    actions = np.asarray(actions, dtype=np.int64)
    return Trajectory(
        evaluation=np.asarray(evaluation, dtype=np.float64),
        obs=np.asarray(obs, dtype=np.float32).reshape(-1, OBS_DIM),
        actions=actions,
        objectives=np.asarray(objectives, dtype=np.float32).reshape(-1, N_OBJECTIVES),
        # Events three steps apart unless given: only window pairs read them.
        times=3 * np.arange(len(actions)) if times is None else times,
    )


def random_trajectories(rng: np.random.Generator, count: int, evaluations: np.ndarray | None = None) -> list:
    """Trajectories with random event steps; evaluations random integers unless given."""
    out = []
    for index in range(count):
        k = int(rng.integers(0, 6))
        objectives = rng.integers(0, 2, size=(k, N_OBJECTIVES)).astype(np.float32)
        evaluation = rng.integers(0, 4, size=N_OBJECTIVES) if evaluations is None else evaluations[index]
        out.append(
            trajectory(evaluation, rng.random((k, OBS_DIM)), rng.integers(0, N_ACTIONS, k), objectives)
        )
    return out


def parameters(learner: WeightLearner) -> list[torch.Tensor]:
    return [p.detach().clone() for p in learner.network.parameters()]


# -- the network -------------------------------------------------------------------------------------


def test_weights_start_at_one_half_for_every_objective_action_and_state() -> None:
    learner = make_learner()
    obs = np.random.default_rng(0).normal(size=(50, OBS_DIM)).astype(np.float32) * 10.0
    full = learner.network(torch.as_tensor(obs))
    assert torch.equal(full, torch.full((50, N_OBJECTIVES, N_ACTIONS), 0.5))
    w = learner.weights(obs, np.arange(50) % N_ACTIONS)
    assert np.array_equal(w, np.full((50, N_OBJECTIVES), 0.5, dtype=np.float32))


def test_weights_have_batch_by_objective_shape_float32_dtype_and_lie_in_unit_interval() -> None:
    learner = make_learner()
    randomise_head(learner)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(40, OBS_DIM)).astype(np.float32) * 5.0
    w = learner.weights(obs, rng.integers(0, N_ACTIONS, 40))
    assert w.shape == (40, N_OBJECTIVES)
    assert w.dtype == np.float32
    assert np.all((w >= 0.0) & (w <= 1.0))
    assert learner.network(torch.as_tensor(obs)).shape == (40, N_OBJECTIVES, N_ACTIONS)


def test_select_returns_the_taken_actions_column_of_the_full_output() -> None:
    network = WeightNetwork(OBS_DIM, N_ACTIONS, N_OBJECTIVES, hidden=(16,))
    torch.nn.init.normal_(network.head.weight)
    obs = torch.randn(30, OBS_DIM)
    actions = torch.arange(30) % N_ACTIONS
    full = network(obs)
    expected = torch.stack([full[row, :, actions[row]] for row in range(30)])
    torch.testing.assert_close(network.select(obs, actions), expected)


def test_network_without_hidden_layers_is_a_linear_head() -> None:
    network = WeightNetwork(OBS_DIM, N_ACTIONS, N_OBJECTIVES, hidden=())
    assert network(torch.randn(5, OBS_DIM)).shape == (5, N_OBJECTIVES, N_ACTIONS)


# -- the scalarised reward -----------------------------------------------------------------------------


def test_reward_equals_weighted_sum_of_objectives_and_is_exactly_zero_on_rows_without_events() -> None:
    learner = make_learner()
    randomise_head(learner)
    rng = np.random.default_rng(2)
    obs = rng.random((64, OBS_DIM)).astype(np.float32)
    actions = rng.integers(0, N_ACTIONS, 64)
    objectives = (rng.random((64, N_OBJECTIVES)) < 0.2).astype(np.float32) * rng.normal(size=(64, 1))
    objectives = objectives.astype(np.float32)
    quiet = ~np.any(objectives != 0, axis=1)
    assert quiet.any() and (~quiet).any()

    reward = learner.reward(obs, actions, objectives)

    assert reward.shape == (64,) and reward.dtype == np.float32
    expected = np.sum(learner.weights(obs, actions) * objectives, axis=1)
    np.testing.assert_allclose(reward, expected, rtol=1e-6, atol=1e-7)
    assert np.all(reward[quiet] == 0.0)


def count_network_rows(learner: WeightLearner, monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Rows each call of W's forward pass sees, whichever backend the learner computes with."""
    seen: list[int] = []
    if learner.config.backend == "torch":
        select = learner.network.select

        def counting(obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            seen.append(len(obs))
            return select(obs, actions)

        monkeypatch.setattr(learner.network, "select", counting)
    else:
        forward = weights_module.numpy_weights

        def counting_numpy(network: WeightNetwork, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
            seen.append(len(obs))
            return forward(network, obs, actions)

        monkeypatch.setattr(weights_module, "numpy_weights", counting_numpy)
    return seen


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_reward_makes_no_network_call_when_no_row_has_an_event(
    monkeypatch: pytest.MonkeyPatch, backend
) -> None:
    learner = make_learner(backend=backend)
    seen = count_network_rows(learner, monkeypatch)
    reward = learner.reward(np.ones((32, OBS_DIM), np.float32), np.zeros(32, np.int64), np.zeros((32, 3)))
    assert reward.dtype == np.float32
    assert np.array_equal(reward, np.zeros(32, dtype=np.float32))
    assert seen == []


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_reward_runs_the_network_only_on_rows_with_events(monkeypatch: pytest.MonkeyPatch, backend) -> None:
    learner = make_learner(backend=backend)
    seen = count_network_rows(learner, monkeypatch)
    objectives = np.zeros((100, N_OBJECTIVES), np.float32)
    objectives[[3, 50, 97], 1] = 1.0
    learner.reward(np.zeros((100, OBS_DIM), np.float32), np.zeros(100, np.int64), objectives)
    assert seen == [3]


def test_predicted_returns_sum_the_weighted_event_rewards_of_each_trajectory() -> None:
    learner = make_learner()
    randomise_head(learner)
    trajs = random_trajectories(np.random.default_rng(3), 12)
    trajs.append(trajectory(np.zeros(3), np.zeros((0, OBS_DIM)), np.zeros(0), np.zeros((0, 3))))

    returns = learner.predicted_returns(trajs)

    expected = [float(learner.reward(t.obs, t.actions, t.objectives).sum()) for t in trajs]
    np.testing.assert_allclose(returns, expected, rtol=1e-5, atol=1e-6)
    assert returns[-1] == 0.0
    assert learner.predicted_returns([]).shape == (0,)


# -- pair sampling -----------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 60), seed=st.integers(0, 2**32 - 1))
def test_draw_pairs_yields_distinct_pairs_of_distinct_indices_and_can_cover_all(n: int, seed: int) -> None:
    total = n * (n - 1) // 2
    a, b = _draw_pairs(n, total, np.random.default_rng(seed))
    assert np.all((a >= 0) & (a < n) & (b >= 0) & (b < n) & (a != b))
    pairs = {(min(x, y), max(x, y)) for x, y in zip(a.tolist(), b.tolist(), strict=True)}
    assert pairs == set(itertools.combinations(range(n), 2))


def test_draw_pairs_decodes_large_pair_numbers_exactly() -> None:
    n = 100_000
    a, b = _draw_pairs(n, 2_000, np.random.default_rng(0))
    assert np.all((a != b) & (a < n) & (b < n))
    assert len({(int(x), int(y)) for x, y in zip(a, b, strict=True)}) == 2_000


# -- fitting -----------------------------------------------------------------------------------------


def test_fit_returns_no_records_and_leaves_weights_unchanged_with_fewer_than_two_trajectories() -> None:
    learner = make_learner()
    before = parameters(learner)
    rng = np.random.default_rng(0)
    assert learner.fit([], rng) == []
    assert learner.fit(random_trajectories(rng, 1), rng) == []
    for old, new in zip(before, parameters(learner), strict=True):
        assert torch.equal(old, new)


def test_fit_returns_no_records_and_leaves_weights_unchanged_when_no_pair_is_comparable() -> None:
    learner = make_learner()
    before = parameters(learner)
    # Equal primary returns and opposite helper returns: no pair dominates the other.
    evaluations = np.array([[1.0, float(i), float(-i)] for i in range(6)])
    trajs = random_trajectories(np.random.default_rng(4), 6, evaluations)
    assert learner.fit(trajs, np.random.default_rng(0)) == []
    for old, new in zip(before, parameters(learner), strict=True):
        assert torch.equal(old, new)


def test_fit_on_tied_pairs_without_event_steps_reports_records_but_leaves_weights_unchanged() -> None:
    learner = make_learner(updates_per_round=3, incomparable_label=0.5)
    before = parameters(learner)
    empty = [trajectory(np.zeros(3), np.zeros((0, OBS_DIM)), np.zeros(0), np.zeros((0, 3))) for _ in range(3)]
    records = learner.fit(empty, np.random.default_rng(0))
    assert len(records) == 3
    assert all(r["loss"] == pytest.approx(np.log(2.0)) and np.isnan(r["holdout_accuracy"]) for r in records)
    for old, new in zip(before, parameters(learner), strict=True):
        assert torch.equal(old, new)


def test_fit_reports_one_record_per_update_with_loss_accuracy_and_pair_counts() -> None:
    learner = make_learner(updates_per_round=7, pairs_per_update=40, holdout_fraction=0.25)
    trajs = random_trajectories(np.random.default_rng(5), 30)
    records = learner.fit(trajs, np.random.default_rng(0))
    assert len(records) == 7
    for record in records:
        assert set(record) == {
            "loss",
            "holdout_accuracy",
            "holdout_return_correlation",
            "holdout_pairs",
            "train_pairs",
        }
        assert isinstance(record["holdout_pairs"], int) and isinstance(record["train_pairs"], int)
        labelled = record["holdout_pairs"] + record["train_pairs"]
        assert 0 < labelled <= 40
        assert record["holdout_pairs"] == int(0.25 * labelled)
        assert np.isfinite(record["loss"]) and record["loss"] > 0.0
        assert 0.0 <= record["holdout_accuracy"] <= 1.0
        assert -1.0 <= record["holdout_return_correlation"] <= 1.0


def test_fit_caps_pairs_at_the_number_of_distinct_pairs() -> None:
    learner = make_learner(updates_per_round=2, pairs_per_update=64, holdout_fraction=0.0)
    # Strictly increasing primary returns: every one of the 10 distinct pairs is comparable.
    evaluations = np.array([[float(i), 0.0, 0.0] for i in range(5)])
    records = learner.fit(
        random_trajectories(np.random.default_rng(6), 5, evaluations), np.random.default_rng(0)
    )
    assert [r["train_pairs"] for r in records] == [10, 10]
    assert all(r["holdout_pairs"] == 0 and np.isnan(r["holdout_accuracy"]) for r in records)


def test_fit_skips_incomparable_pairs_by_default_and_keeps_them_as_ties_when_label_is_one_half() -> None:
    rng = np.random.default_rng(7)
    # Two primary levels and anti-correlated helpers: roughly half of all pairs are incomparable.
    evaluations = np.array([[float(i % 2), float(i), float(-i)] for i in range(40)])
    trajs = random_trajectories(rng, 40, evaluations)

    skipping = make_learner(updates_per_round=5, pairs_per_update=50).fit(trajs, np.random.default_rng(1))
    keeping = make_learner(updates_per_round=5, pairs_per_update=50, incomparable_label=0.5).fit(
        trajs, np.random.default_rng(1)
    )

    used_skipping = [r["train_pairs"] + r["holdout_pairs"] for r in skipping]
    used_keeping = [r["train_pairs"] + r["holdout_pairs"] for r in keeping]
    assert used_keeping == [50] * 5
    assert all(0 < used < 50 for used in used_skipping)
    # The same generator draws the same pairs, so the difference is exactly the incomparable ones.
    draw_rng = np.random.default_rng(1)
    expected = []
    for _ in range(5):
        a, b = _draw_pairs(40, 50, draw_rng)
        expected.append(int(np.sum(~np.isnan(tpd.label_pairs(evaluations[a], evaluations[b])))))
    assert used_skipping == expected
    assert [r["train_pairs"] for r in skipping] != [r["train_pairs"] for r in keeping]


def test_fit_is_reproducible_for_the_same_torch_seed_and_generator_seed() -> None:
    trajs = random_trajectories(np.random.default_rng(8), 50)
    runs = []
    for _ in range(2):
        learner = make_learner(seed=3, updates_per_round=10, pairs_per_update=32)
        records = learner.fit(trajs, np.random.default_rng(11))
        runs.append((records, parameters(learner)))
    assert runs[0][0] == runs[1][0]
    for a, b in zip(runs[0][1], runs[1][1], strict=True):
        assert torch.equal(a, b)
    other = make_learner(seed=3, updates_per_round=10, pairs_per_update=32).fit(
        trajs, np.random.default_rng(12)
    )
    assert other != runs[0][0]


def test_fit_draws_randomness_only_from_the_given_generator() -> None:
    trajs = random_trajectories(np.random.default_rng(9), 20)
    np.random.seed(123)
    legacy = np.random.get_state()[1].copy()
    make_learner(updates_per_round=3, pairs_per_update=16).fit(trajs, np.random.default_rng(0))
    assert np.array_equal(np.random.get_state()[1], legacy)


def test_state_dict_round_trips_through_torch_load_with_weights_only() -> None:
    trajs = random_trajectories(np.random.default_rng(10), 40)
    source = make_learner(seed=0, updates_per_round=5, pairs_per_update=32)
    source.fit(trajs, np.random.default_rng(0))
    buffer = io.BytesIO()
    torch.save(source.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)

    target = make_learner(seed=99, updates_per_round=5, pairs_per_update=32)
    target.load_state_dict(state)

    obs = np.random.default_rng(1).random((20, OBS_DIM)).astype(np.float32)
    actions = np.arange(20) % N_ACTIONS
    assert np.array_equal(source.weights(obs, actions), target.weights(obs, actions))
    # Identical continued training shows the Adam moments came along too.
    assert source.fit(trajs, np.random.default_rng(5)) == target.fit(trajs, np.random.default_rng(5))
    for a, b in zip(parameters(source), parameters(target), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("weight_decay", [0.0, 0.01])
def test_fit_steps_exactly_as_single_tensor_adam_also_after_loading_its_state(weight_decay: float) -> None:
    # Every stored pmorl run was fitted with torch's single-tensor Adam; the multi-tensor form the
    # learner uses must take the same steps bit for bit, also when resumed from such a checkpoint.
    trajs = random_trajectories(np.random.default_rng(12), 40)
    fast = make_learner(seed=4, updates_per_round=6, pairs_per_update=32, weight_decay=weight_decay)
    single = make_learner(seed=4, updates_per_round=6, pairs_per_update=32, weight_decay=weight_decay)
    single.optimizer = torch.optim.Adam(
        single.network.parameters(), lr=single.config.learning_rate, weight_decay=weight_decay, foreach=False
    )
    records = fast.fit(trajs, np.random.default_rng(1))
    assert len(records) == 6 and records == single.fit(trajs, np.random.default_rng(1))
    for a, b in zip(parameters(fast), parameters(single), strict=True):
        assert torch.equal(a, b)
    resumed = make_learner(seed=9, updates_per_round=6, pairs_per_update=32, weight_decay=weight_decay)
    buffer = io.BytesIO()
    torch.save(single.state_dict(), buffer)  # a copy, as a checkpoint is: the moments are not shared
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    state["optimizer"]["param_groups"][0]["foreach"] = None  # as checkpoints before it say
    resumed.load_state_dict(state)
    assert resumed.optimizer.param_groups[0]["foreach"] is True
    assert resumed.fit(trajs, np.random.default_rng(2)) == single.fit(trajs, np.random.default_rng(2))
    for b, c in zip(parameters(single), parameters(resumed), strict=True):
        assert torch.equal(b, c)


# -- a synthetic problem with a known answer -----------------------------------------------------------
#
# Observations are (battery, x, y, noise), uniform in [0, 1]. Each event step fires exactly one
# objective: the primary (0) with probability 0.15, charging (1) with 0.6, a distractor (2) with 0.25.
# The hidden weights are w0 = 1, w1 = 1 when battery < 0.3 else 0, w2 = 0, whatever the action.
# A trajectory's evaluation is (hidden weighted return, charging events, distractor events), so TPD
# prefers the higher hidden return and breaks its ties by Pareto dominance of the raw counts.
# Event counts are Poisson, so the counts of the four event kinds (primary, low- and high-battery
# charging, distractor) are independent: high-battery charging and distractor events say nothing
# about the hidden return, and no state-independent weighting recovers the order (see the baseline
# test), so the learner has to find the battery threshold.

LOW_BATTERY = 0.3
EVENT_PROBABILITIES = (0.15, 0.6, 0.25)
MEAN_EVENTS = 8.0


def synthetic_trajectories(rng: np.random.Generator, count: int) -> tuple[list, np.ndarray]:
    """Trajectories and their per-kind event counts (primary, low charge, high charge, distractor)."""
    trajs, counts = [], []
    for _ in range(count):
        k = int(rng.poisson(MEAN_EVENTS))
        kinds = rng.choice(N_OBJECTIVES, size=k, p=EVENT_PROBABILITIES)
        obs = rng.random((k, OBS_DIM))
        objectives = np.eye(N_OBJECTIVES)[kinds]
        low = obs[:, 0] < LOW_BATTERY
        kind_counts = [
            np.sum(kinds == 0),
            np.sum((kinds == 1) & low),
            np.sum((kinds == 1) & ~low),
            np.sum(kinds == 2),
        ]
        hidden_return = kind_counts[0] + kind_counts[1]
        evaluation = np.array([hidden_return, kind_counts[1] + kind_counts[2], kind_counts[3]], float)
        trajs.append(trajectory(evaluation, obs, rng.integers(0, N_ACTIONS, k), objectives))
        counts.append(kind_counts)
    return trajs, np.array(counts, dtype=np.float64)


def strict_pairs(trajs: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a, b = np.triu_indices(len(trajs), 1)
    evaluations = np.stack([t.evaluation for t in trajs])
    labels = tpd.label_pairs(evaluations[a], evaluations[b])
    keep = ~np.isnan(labels)
    return a[keep], b[keep], labels[keep]


def pair_accuracy(returns: np.ndarray, a: np.ndarray, b: np.ndarray, labels: np.ndarray) -> float:
    return float(np.mean(np.sign(returns[a] - returns[b]) == np.where(labels == 1.0, 1.0, -1.0)))


@pytest.fixture(scope="module")
def synthetic() -> dict:
    rng = np.random.default_rng(2024)
    train, _ = synthetic_trajectories(rng, 300)
    test, test_counts = synthetic_trajectories(rng, 200)
    torch.manual_seed(0)
    # Default hyperparameters; 600 updates is 30 default rounds.
    config = LearnerConfig(updates_per_round=600)
    learner = WeightLearner(OBS_DIM, N_ACTIONS, N_OBJECTIVES, config)
    records = learner.fit(train, np.random.default_rng(0))
    return {"learner": learner, "records": records, "test": test, "test_counts": test_counts}


def test_synthetic_problem_cannot_be_solved_by_state_independent_weights(synthetic: dict) -> None:
    counts = synthetic["test_counts"]
    a, b, labels = strict_pairs(synthetic["test"])
    best = 0.0
    for w0, w1, w2 in itertools.product(np.linspace(0, 1, 11), np.linspace(0, 1, 21), np.linspace(0, 1, 11)):
        # A state-independent helper weight has to treat low- and high-battery charging alike.
        returns = counts @ np.array([w0, w1, w1, w2])
        best = max(best, pair_accuracy(returns, a, b, labels))
    # The hidden weights, with a small positive weight so that Pareto tie-breaks can be matched too.
    oracle = pair_accuracy(counts @ np.array([1.0, 1.0, 0.0, 0.01]), a, b, labels)
    assert best < 0.86
    assert oracle > 0.95


def test_learner_orders_held_out_trajectories_like_tpd_on_the_synthetic_problem(synthetic: dict) -> None:
    a, b, labels = strict_pairs(synthetic["test"])
    returns = synthetic["learner"].predicted_returns(synthetic["test"])
    assert pair_accuracy(returns, a, b, labels) >= 0.9
    # The fit's own holdout tracks the same progress.
    late = [r["holdout_accuracy"] for r in synthetic["records"][-50:]]
    early = [r["holdout_accuracy"] for r in synthetic["records"][:10]]
    assert np.mean(late) > np.mean(early)
    assert np.mean(late) >= 0.9


def test_held_out_return_correlation_rises_as_the_learner_fits_the_synthetic_problem(synthetic: dict) -> None:
    # The toy's "primary" return (evaluation[0]) is the hidden weighted return that TPD orders by.
    correlation = np.array([r["holdout_return_correlation"] for r in synthetic["records"]])
    assert not np.isnan(correlation).any()
    assert np.mean(correlation[-50:]) > 0.9
    assert np.mean(correlation[-50:]) > np.mean(correlation[:10]) + 0.2


def grid_weights(
    learner: WeightLearner, battery_low: float, battery_high: float, size: int = 300
) -> np.ndarray:
    rng = np.random.default_rng(0)
    obs = rng.random((size, OBS_DIM)).astype(np.float32)
    obs[:, 0] = rng.uniform(battery_low, battery_high, size)
    full = learner.network(torch.as_tensor(obs)).detach().numpy()
    return full.mean(axis=(0, 2))  # (n_objectives,), averaged over states and actions


def test_learned_helper_weight_rises_at_low_battery_and_stays_lower_at_high_battery(synthetic: dict) -> None:
    low = grid_weights(synthetic["learner"], 0.0, LOW_BATTERY - 0.05)
    high = grid_weights(synthetic["learner"], LOW_BATTERY + 0.05, 1.0)
    assert low[1] > 0.5
    assert low[1] > high[1] + 0.3


def test_learned_distractor_weight_falls_below_one_half(synthetic: dict) -> None:
    weights = grid_weights(synthetic["learner"], 0.0, 1.0)
    assert weights[2] < 0.5


# -- ablations: what W sees and how pairs are labelled ---------------------------------------------------


def randomise(learner: WeightLearner, seed: int = 1) -> None:
    """Move every parameter off its init so that any dependence on state or action would show."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in learner.network.parameters():
            # Unit scale keeps the sigmoids off their flat tails, where distinct inputs look alike.
            parameter.copy_(torch.randn(parameter.shape, generator=generator) * 0.5)


def test_state_inputs_give_every_action_of_a_state_the_same_weights_but_vary_with_the_state() -> None:
    learner = make_learner(weight_inputs="state")
    randomise(learner)
    obs = np.random.default_rng(20).normal(size=(40, OBS_DIM)).astype(np.float32)
    full = learner.network(torch.as_tensor(obs)).detach().numpy()
    assert full.shape == (40, N_OBJECTIVES, N_ACTIONS)
    first = learner.weights(obs, np.zeros(40))
    for action in range(N_ACTIONS):
        np.testing.assert_array_equal(full[:, :, action], full[:, :, 0])
        np.testing.assert_array_equal(learner.weights(obs, np.full(40, action)), first)
    # NumPy's forward pass against torch's: equal up to float32 rounding.
    np.testing.assert_allclose(first, full[:, :, 0], rtol=1e-5, atol=1e-6)
    assert np.ptp(full[:, :, 0], axis=0).min() > 1e-3
    assert learner.network.head.out_features == N_OBJECTIVES


def test_constant_inputs_give_every_state_and_action_the_same_weights() -> None:
    learner = make_learner(weight_inputs="constant")
    randomise(learner)
    rng = np.random.default_rng(21)
    obs = rng.normal(size=(40, OBS_DIM)).astype(np.float32) * 10.0
    expected = torch.sigmoid(learner.network.constant).detach().numpy()
    assert np.ptp(expected) > 1e-3
    full = learner.network(torch.as_tensor(obs)).detach().numpy()
    np.testing.assert_allclose(full, np.broadcast_to(expected[None, :, None], full.shape), rtol=1e-6)
    assert np.all(full == full[:1, :, :1])
    w = learner.weights(obs, rng.integers(0, N_ACTIONS, 40))
    assert np.all(w == w[:1])
    np.testing.assert_allclose(w[0], expected, rtol=1e-6)
    assert [name for name, _ in learner.network.named_parameters()] == ["constant"]


@pytest.mark.parametrize("inputs", ["state", "constant"])
def test_action_blind_variants_also_start_at_one_half(inputs: str) -> None:
    learner = make_learner(weight_inputs=inputs)
    obs = np.random.default_rng(22).normal(size=(10, OBS_DIM)).astype(np.float32)
    assert np.array_equal(learner.weights(obs, np.arange(10) % N_ACTIONS), np.full((10, 3), 0.5, np.float32))


def separable_trajectories(rng: np.random.Generator, count: int) -> list[Trajectory]:
    """Primary events decide the order; distractor events (objective 2) are noise that W must mute."""
    out = []
    for _ in range(count):
        primary, distractor = int(rng.integers(0, 6)), int(rng.integers(0, 8))
        objectives = np.zeros((primary + distractor, N_OBJECTIVES))
        objectives[:primary, 0] = 1.0
        objectives[primary:, 2] = 1.0
        evaluation = [primary, 0.0, 0.0]  # the distractor never counts in the evaluation
        obs = rng.random((primary + distractor, OBS_DIM))
        out.append(trajectory(evaluation, obs, rng.integers(0, N_ACTIONS, len(objectives)), objectives))
    return out


def pair_loss(learner: WeightLearner, trajs: list) -> float:
    a, b, labels = strict_pairs(trajs)
    returns = torch.as_tensor(learner.predicted_returns(trajs))
    target = torch.as_tensor(labels)
    return float(torch.nn.functional.binary_cross_entropy_with_logits(returns[a] - returns[b], target))


@pytest.mark.parametrize("inputs", ["state-action", "state", "constant"])
def test_every_weight_input_variant_fits_a_separable_set_of_pairs(inputs: str) -> None:
    rng = np.random.default_rng(23)
    train, test = separable_trajectories(rng, 80), separable_trajectories(rng, 60)
    # A step size 10x the default: one free logit per objective moves by about the step size per update.
    learner = make_learner(weight_inputs=inputs, updates_per_round=150, learning_rate=1e-2)
    before = pair_loss(learner, test)
    records = learner.fit(train, np.random.default_rng(0))
    after = pair_loss(learner, test)
    assert len(records) == 150
    assert after < 0.5 * before
    mean = learner.weights(np.concatenate([t.obs for t in test]), np.concatenate([t.actions for t in test]))
    assert mean.mean(axis=0)[0] > 0.7 and mean.mean(axis=0)[2] < 0.3
    assert np.mean([r["loss"] for r in records[-20:]]) < np.mean([r["loss"] for r in records[:5]])


@pytest.mark.parametrize("inputs", ["state-action", "state", "constant"])
def test_every_weight_input_variant_round_trips_through_torch_load_with_weights_only(inputs: str) -> None:
    trajs = separable_trajectories(np.random.default_rng(24), 30)
    source = make_learner(weight_inputs=inputs, updates_per_round=5, pairs_per_update=32)
    source.fit(trajs, np.random.default_rng(0))
    file = io.BytesIO()
    torch.save(source.state_dict(), file)
    file.seek(0)
    target = make_learner(seed=7, weight_inputs=inputs, updates_per_round=5, pairs_per_update=32)
    target.load_state_dict(torch.load(file, weights_only=True))
    obs = np.random.default_rng(1).random((20, OBS_DIM)).astype(np.float32)
    actions = np.arange(20) % N_ACTIONS
    assert np.array_equal(source.weights(obs, actions), target.weights(obs, actions))
    assert source.fit(trajs, np.random.default_rng(5)) == target.fit(trajs, np.random.default_rng(5))


def test_a_checkpoint_of_one_weight_input_variant_does_not_load_into_another() -> None:
    state = make_learner(weight_inputs="state-action").state_dict()
    for inputs in ("state", "constant"):
        with pytest.raises(RuntimeError):
            make_learner(weight_inputs=inputs).load_state_dict(state)


def test_an_unknown_weight_input_is_refused_by_the_network_and_the_config() -> None:
    with pytest.raises(ValueError, match="inputs"):
        WeightNetwork(OBS_DIM, N_ACTIONS, N_OBJECTIVES, (8,), inputs="action")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^learner\.weight_inputs must be one of state-action, state"):
        validate(TrainConfig(learner=LearnerConfig(weight_inputs="action")))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^learner\.comparison must be one of tpd, primary, got 'pareto'$"):
        validate(TrainConfig(learner=LearnerConfig(comparison="pareto")))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="output"):
        WeightNetwork(OBS_DIM, N_ACTIONS, N_OBJECTIVES, (8,), output="relu")  # type: ignore[arg-type]
    with pytest.raises(
        ValueError, match=r"^learner\.weight_output must be one of sigmoid, clipped, got 'relu'$"
    ):
        validate(TrainConfig(learner=LearnerConfig(weight_output="relu")))  # type: ignore[arg-type]


def tied_pareto_trajectories(count: int) -> list[Trajectory]:
    """Equal primary returns, helpers strictly increasing: TPD orders every pair, the primary none."""
    rng = np.random.default_rng(25)
    evaluations = np.array([[2.0, float(i), float(i)] for i in range(count)])
    return random_trajectories(rng, count, evaluations)


def test_primary_comparison_fits_on_no_pair_that_only_pareto_dominance_decides() -> None:
    trajs = tied_pareto_trajectories(8)
    tpd_records = make_learner(updates_per_round=3).fit(trajs, np.random.default_rng(0))
    assert [r["train_pairs"] + r["holdout_pairs"] for r in tpd_records] == [28, 28, 28]
    learner = make_learner(updates_per_round=3, comparison="primary")
    before = parameters(learner)
    assert learner.fit(trajs, np.random.default_rng(0)) == []
    assert all(torch.equal(a, b) for a, b in zip(before, parameters(learner), strict=True))
    # With ties kept at 0.5, the primary comparison uses the same pairs but labels all of them a tie.
    kept = make_learner(
        updates_per_round=1, comparison="primary", incomparable_label=0.5, holdout_fraction=0.0
    )
    records = kept.fit(trajs, np.random.default_rng(0))
    assert records[0]["train_pairs"] == 28 and np.isnan(records[0]["holdout_accuracy"])


def test_primary_comparison_labels_pairs_with_different_primary_returns_as_tpd_does() -> None:
    evaluations = np.array([[float(i), float(-i), 0.0] for i in range(10)])
    trajs = random_trajectories(np.random.default_rng(26), 10, evaluations)
    runs = [
        make_learner(updates_per_round=4, pairs_per_update=20, comparison=comparison).fit(
            trajs, np.random.default_rng(3)
        )
        for comparison in ("tpd", "primary")
    ]
    assert runs[0] == runs[1]


def test_ablation_flags_reach_the_learner_config_from_the_command_line() -> None:
    all_flags = flags()
    values = {flag.param: flag.default for flag in all_flags}
    values.update(w_weight_inputs="state", w_retention="fifo", w_comparison="primary")
    learner = build_config(all_flags, values).learner
    assert (learner.weight_inputs, learner.retention, learner.comparison) == ("state", "fifo", "primary")
    defaults = build_config(all_flags, {flag.param: flag.default for flag in all_flags}).learner
    assert defaults == LearnerConfig()


# -- the held-out return correlation -------------------------------------------------------------------


def test_pearson_is_one_for_equal_samples_minus_one_for_reversed_and_nan_when_undefined() -> None:
    x = np.array([0.0, 3.0, 1.0, 7.0, 2.0])
    assert pearson(x, x.copy()) == 1.0
    assert pearson(x, 2.5 * x + 4.0) == pytest.approx(1.0, abs=1e-12)
    assert pearson(x, -x) == pytest.approx(-1.0, abs=1e-12)
    assert pearson(x, np.array([1.0, 0.0, 0.0, 0.0, 1.0])) == pytest.approx(
        np.corrcoef(x, [1, 0, 0, 0, 1])[0, 1]
    )
    assert np.isnan(pearson(x[:2], x[:2]))
    assert np.isnan(pearson(x, np.full(5, 3.0)))
    assert np.isnan(pearson(np.full(5, 3.0), x))


def primary_only_learner(primary_weight_logit: float, **overrides: object) -> WeightLearner:
    """A constant W with every helper weight exactly 0 (sigmoid(-200) underflows to 0 in float32)."""
    learner = make_learner(weight_inputs="constant", **overrides)
    with torch.no_grad():
        learner.network.constant.copy_(torch.tensor([primary_weight_logit, -200.0, -200.0]))
    return learner


def varied_trajectories(count: int, helper_events: bool) -> list[Trajectory]:
    """Primary returns 0..5 with, if asked, helper events that the evaluation also counts."""
    rng = np.random.default_rng(30)
    out = []
    for _ in range(count):
        primary = int(rng.integers(0, 6))
        helpers = int(rng.integers(0, 5)) if helper_events else 0
        objectives = np.zeros((primary + helpers, N_OBJECTIVES))
        objectives[:primary, 0] = 1.0
        objectives[primary:, 1 + rng.integers(0, 2, helpers)] = 1.0
        evaluation = objectives.sum(axis=0)
        out.append(
            trajectory(
                evaluation, rng.random((len(objectives), OBS_DIM)), np.zeros(len(objectives)), objectives
            )
        )
    return out


def test_correlation_is_exactly_one_when_w_weights_only_the_primary_objective() -> None:
    learner = primary_only_learner(200.0, updates_per_round=5, holdout_fraction=0.5)
    assert learner.weights(np.zeros((1, OBS_DIM)), np.zeros(1)).tolist() == [[1.0, 0.0, 0.0]]
    records = learner.fit(varied_trajectories(40, helper_events=True), np.random.default_rng(0))
    assert len(records) == 5
    assert all(r["holdout_return_correlation"] == 1.0 for r in records)


def test_correlation_is_one_when_the_scalarised_return_is_a_positive_multiple_of_the_primary() -> None:
    # Logit 0 weights the primary by 0.5: R_hat = primary / 2 on trajectories without helper events.
    learner = primary_only_learner(0.0, updates_per_round=1, holdout_fraction=0.5)
    trajs = varied_trajectories(40, helper_events=False)
    np.testing.assert_array_equal(learner.predicted_returns(trajs), [0.5 * t.evaluation[0] for t in trajs])
    records = learner.fit(trajs, np.random.default_rng(0))
    assert records[0]["holdout_return_correlation"] == pytest.approx(1.0, abs=1e-12)


def test_correlation_falls_when_w_weights_a_helper_that_is_unrelated_to_the_primary() -> None:
    learner = primary_only_learner(-200.0, updates_per_round=1, holdout_fraction=0.5)
    with torch.no_grad():
        learner.network.constant.copy_(torch.tensor([-200.0, 200.0, 200.0]))  # helpers only
    records = learner.fit(varied_trajectories(60, helper_events=True), np.random.default_rng(0))
    assert abs(records[0]["holdout_return_correlation"]) < 0.5


def test_correlation_is_nan_without_three_held_out_trajectories() -> None:
    learner = make_learner(updates_per_round=2, holdout_fraction=0.0)
    records = learner.fit(varied_trajectories(20, helper_events=True), np.random.default_rng(0))
    assert len(records) == 2 and all(np.isnan(r["holdout_return_correlation"]) for r in records)


@pytest.mark.parametrize("inputs", ["state-action", "state", "constant"])
def test_numpy_weights_are_the_networks_weights_of_the_taken_actions(inputs):
    torch.manual_seed(0)
    network = WeightNetwork(10, 4, 3, (16, 16), inputs=inputs)
    with torch.no_grad():  # away from the zero-initialised heads, so the actions matter
        for p in network.parameters():
            p.add_(torch.randn_like(p))
    rng = np.random.default_rng(0)
    obs = rng.random((50, 10), dtype=np.float32)
    actions = rng.integers(0, 4, 50)
    expected = network.select(torch.from_numpy(obs), torch.from_numpy(actions)).detach().numpy()
    np.testing.assert_allclose(numpy_weights(network, obs, actions), expected, rtol=1e-5, atol=1e-6)


def test_label_smoothing_changes_the_training_loss_but_not_the_held_out_accuracy() -> None:
    trajs = random_trajectories(np.random.default_rng(5), 30)
    plain = make_learner(updates_per_round=1).fit(trajs, np.random.default_rng(0))[0]
    smooth = make_learner(updates_per_round=1, label_smoothing=0.2).fit(trajs, np.random.default_rng(0))[0]
    # The first step scores the same initial network on the same pairs: only the targets differ.
    assert smooth["holdout_accuracy"] == plain["holdout_accuracy"]
    assert smooth["train_pairs"] == plain["train_pairs"]
    assert smooth["loss"] != pytest.approx(plain["loss"])


def test_weight_decay_reaches_the_optimiser_and_shrinks_the_weights_it_trains() -> None:
    trajs = random_trajectories(np.random.default_rng(5), 30)
    plain, decayed = make_learner(updates_per_round=30), make_learner(updates_per_round=30, weight_decay=0.5)
    assert decayed.optimizer.param_groups[0]["weight_decay"] == 0.5
    plain.fit(trajs, np.random.default_rng(0))
    decayed.fit(trajs, np.random.default_rng(0))
    norms = [sum(float(p.detach().norm()) for p in x.network.body.parameters()) for x in (decayed, plain)]
    assert norms[0] < norms[1]


@pytest.mark.parametrize("inputs", WEIGHT_INPUTS)
def test_helper_weight_max_scales_the_helpers_only_in_torch_and_numpy_alike(inputs) -> None:
    torch.manual_seed(0)
    plain = WeightNetwork(OBS_DIM, N_ACTIONS, 3, (16,), inputs)
    torch.manual_seed(0)
    wide = WeightNetwork(OBS_DIM, N_ACTIONS, 3, (16,), inputs, helper_max=3.0)
    wide.load_state_dict(plain.state_dict())  # same keys: the scale is not a parameter
    obs = np.random.default_rng(0).random((50, OBS_DIM), dtype=np.float32)
    actions = np.random.default_rng(1).integers(0, N_ACTIONS, 50)
    with torch.no_grad():
        base = plain.select(torch.from_numpy(obs), torch.from_numpy(actions)).numpy()
        scaled = wide.select(torch.from_numpy(obs), torch.from_numpy(actions)).numpy()
        full = wide(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(scaled, base * np.array([1.0, 3.0, 3.0]), rtol=1e-6)
    np.testing.assert_allclose(numpy_weights(wide, obs, actions), scaled, rtol=1e-5)
    assert full[:, 0].max() <= 1.0 and full[:, 1:].max() > 1.0


# -- the NumPy fit against the torch reference ---------------------------------------------------------


def fitted_pair(inputs: str, **overrides: object) -> tuple[WeightLearner, WeightLearner, list, list]:
    """The same learner fitted for two rounds on the same pairs, once per backend."""
    trajs = random_trajectories(np.random.default_rng(5), 40)
    fitted = []
    for backend in ("numpy", "torch"):
        learner = make_learner(
            seed=2, weight_inputs=inputs, backend=backend, updates_per_round=15, **overrides
        )
        rng = np.random.default_rng(0)
        records = learner.fit(trajs, rng) + learner.fit(trajs, rng)
        fitted.append((learner, records))
    (numpy_learner, numpy_records), (torch_learner, torch_records) = fitted
    return numpy_learner, torch_learner, numpy_records, torch_records


@pytest.mark.parametrize("inputs", WEIGHT_INPUTS)
@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {
            "weight_decay": 0.05,
            "label_smoothing": 0.1,
            "helper_weight_max": 2.0,
            "incomparable_label": 0.5,
            "return_scale": 0.3,
        },
        {"segment_length": 5},
        {"weight_output": "clipped", "tie_break": "above-worst", "helper_weight_max": 2.0},
    ],
    ids=["paper", "switches", "windows", "unfarmable"],
)
def test_the_numpy_fit_takes_the_steps_of_the_torch_fit(inputs, overrides) -> None:
    numpy_learner, torch_learner, numpy_records, torch_records = fitted_pair(inputs, **overrides)
    assert len(numpy_records) == len(torch_records) == 30
    for ours, reference in zip(numpy_records, torch_records, strict=True):
        assert (
            ours["train_pairs"] == reference["train_pairs"]
            and ours["holdout_pairs"] == reference["holdout_pairs"]
        )
        assert ours["loss"] == pytest.approx(reference["loss"], rel=1e-4, abs=1e-6)
    moved = False
    for ours, reference, start in zip(
        parameters(numpy_learner),
        parameters(torch_learner),
        parameters(make_learner(seed=2, weight_inputs=inputs)),
        strict=True,
    ):
        # 30 Adam steps apart only by float32 summation order (BLAS against torch's kernels).
        np.testing.assert_allclose(ours.numpy(), reference.numpy(), rtol=1e-3, atol=2e-5)
        moved |= not torch.equal(ours, start)
    assert moved


def test_a_numpy_fit_leaves_the_optimiser_state_a_torch_fit_continues_from() -> None:
    numpy_learner, torch_learner, _, _ = fitted_pair("state-action")
    ours, reference = numpy_learner.optimizer.state_dict(), torch_learner.optimizer.state_dict()
    assert ours["param_groups"] == reference["param_groups"]
    assert set(ours["state"]) == set(reference["state"])
    for index, state in reference["state"].items():
        assert set(ours["state"][index]) == set(state)
        assert float(ours["state"][index]["step"]) == float(state["step"]) == 30.0
        for name in ("exp_avg", "exp_avg_sq"):
            np.testing.assert_allclose(ours["state"][index][name], state[name], rtol=1e-3, atol=1e-7)
    # A checkpoint of a NumPy fit loads into a torch learner, which steps on from it.
    buffer = io.BytesIO()
    torch.save(numpy_learner.state_dict(), buffer)
    buffer.seek(0)
    resumed = make_learner(seed=9, backend="torch", updates_per_round=5)
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    before = parameters(resumed)
    resumed.fit(random_trajectories(np.random.default_rng(5), 40), np.random.default_rng(1))
    assert float(resumed.optimizer.state_dict()["state"][0]["step"]) == 35.0
    assert any(not torch.equal(a, b) for a, b in zip(before, parameters(resumed), strict=True))


def test_the_numpy_fit_learns_the_synthetic_problem_as_the_torch_fit_does(synthetic: dict) -> None:
    assert synthetic["learner"].config.backend == "torch"
    rng = np.random.default_rng(2024)
    train, _ = synthetic_trajectories(rng, 300)
    torch.manual_seed(0)
    fast = WeightLearner(
        OBS_DIM, N_ACTIONS, N_OBJECTIVES, LearnerConfig(updates_per_round=600, backend="numpy")
    )
    fast.fit(train, np.random.default_rng(0))
    a, b, labels = strict_pairs(synthetic["test"])
    accuracies = [
        pair_accuracy(learner.predicted_returns(synthetic["test"]), a, b, labels)
        for learner in (fast, synthetic["learner"])
    ]
    assert accuracies[0] == pytest.approx(accuracies[1], abs=0.02)


def test_numpy_weights_follow_in_place_updates_loads_and_replaced_parameters() -> None:
    torch.manual_seed(0)
    network = WeightNetwork(OBS_DIM, N_ACTIONS, 3, (8,))
    obs = np.random.default_rng(0).random((20, OBS_DIM), dtype=np.float32)
    actions = np.random.default_rng(1).integers(0, N_ACTIONS, 20)

    def expected() -> np.ndarray:
        with torch.no_grad():
            return network.select(torch.from_numpy(obs), torch.from_numpy(actions)).numpy()

    numpy_weights(network, obs, actions)  # the views are now kept on the network
    with torch.no_grad():
        network.head.weight.add_(1.0)  # in place, as every optimiser step
    np.testing.assert_allclose(numpy_weights(network, obs, actions), expected(), rtol=1e-5, atol=1e-6)
    other = WeightNetwork(OBS_DIM, N_ACTIONS, 3, (8,))
    with torch.no_grad():
        for p in other.parameters():
            p.normal_()
    network.load_state_dict(other.state_dict())
    np.testing.assert_allclose(numpy_weights(network, obs, actions), expected(), rtol=1e-5, atol=1e-6)
    network.head.bias.data = torch.full_like(network.head.bias, 3.0)  # new storage
    np.testing.assert_allclose(numpy_weights(network, obs, actions), expected(), rtol=1e-5, atol=1e-6)


def test_a_smaller_return_scale_pushes_the_helper_weights_that_order_pairs_toward_their_cap(
    synthetic,
) -> None:
    # The synthetic problem: low-battery charges count toward the hidden primary return, so their
    # weight is what orders pairs of equal primary returns; a smaller scale needs larger gaps.
    rng = np.random.default_rng(2024)
    train, _ = synthetic_trajectories(rng, 300)
    obs = np.random.default_rng(3).random((400, OBS_DIM), dtype=np.float32)
    low = obs[:, 0] < LOW_BATTERY
    actions = np.random.default_rng(4).integers(0, N_ACTIONS, 400)
    charge_weight = {}
    for scale in (1.0, 0.25):
        torch.manual_seed(0)
        config = LearnerConfig(updates_per_round=600, helper_weight_max=4.0, return_scale=scale)
        learner = WeightLearner(OBS_DIM, N_ACTIONS, N_OBJECTIVES, config)
        learner.fit(train, np.random.default_rng(0))
        charge_weight[scale] = float(learner.weights(obs[low], actions[low])[:, 1].mean())
    assert charge_weight[0.25] > 1.5 * charge_weight[1.0]


# -- window pairs: events priced by what follows them ----------------------------------------------------
#
# Two kinds of episode with the same two deliveries. A "crasher" picks up an accelerator (step 1),
# delivers at step 2 and again at step 10 with the battery low (obs[0] = 0.1), and crashes. A "survivor"
# recharges at step 10 instead and delivers at steps 15 and 25. Over whole episodes the deliveries tie
# and the helpers are incomparable (1 charge against 1 pickup), so TPD gives no pair a label; windows
# from a step between 3 and 10 hold the recharge against the low-battery delivery, and their labels
# (the returns from the window's start) prefer the recharge.


def delayed_value_trajectories(rng: np.random.Generator, count: int) -> list:
    out = []
    for index in range(count):
        if index % 2 == 0:
            times, kinds = [10, 15, 25], [1, 0, 0]
        else:
            times, kinds = [1, 2, 10], [2, 0, 0]
        obs = rng.random((3, OBS_DIM))
        obs[:, 0] = 0.5 + 0.5 * obs[:, 0]
        obs[times.index(10), 0] = 0.1
        objectives = np.eye(N_OBJECTIVES)[kinds]
        out.append(trajectory(objectives.sum(axis=0), obs, rng.integers(0, N_ACTIONS, 3), objectives, times))
    return out


def low_battery_weights(learner: WeightLearner) -> np.ndarray:
    obs = np.random.default_rng(7).random((200, OBS_DIM), dtype=np.float32)
    obs[:, 0] = 0.1
    return learner.weights(obs, np.arange(200) % N_ACTIONS).mean(axis=0)


def test_windows_hold_the_events_of_their_steps_and_are_labelled_by_the_returns_from_their_start() -> None:
    trajs = delayed_value_trajectories(np.random.default_rng(0), 2)
    steps = weights_module.EventSteps(trajs, OBS_DIM, N_OBJECTIVES, times=True)
    rows, segment, evaluations = weights_module._windows(
        steps, np.array([0, 1, 0, 1]), np.array([8, 8, 11, 0]), 5
    )
    # Survivor from 8: its recharge at 10 (row 0); crasher from 8: its delivery at 10 (row 5); survivor
    # from 11: the delivery at 15 (row 1); crasher from 0: the pickup and the delivery at 2 (rows 3, 4).
    assert rows.tolist() == [0, 5, 1, 3, 4] and segment.tolist() == [0, 1, 2, 3, 3]
    np.testing.assert_array_equal(evaluations, [[2, 1, 0], [1, 0, 0], [2, 0, 0], [2, 0, 1]])
    assert tpd.label_pairs(evaluations[[0]], evaluations[[1]]).tolist() == [1.0]
    # The whole episodes carry no preference at all.
    assert np.isnan(tpd.label_pairs(steps.evaluations[[0]], steps.evaluations[[1]])).all()


def test_window_pairs_price_a_low_battery_recharge_above_a_low_battery_delivery() -> None:
    trajs = delayed_value_trajectories(np.random.default_rng(1), 60)
    whole = make_learner(seed=0, updates_per_round=300)
    assert whole.fit(trajs, np.random.default_rng(0)) == []  # no labelled pair: W stays at 1/2
    windows = make_learner(seed=0, segment_length=5, updates_per_round=300)
    assert len(windows.fit(trajs, np.random.default_rng(0))) == 300
    w = low_battery_weights(windows)
    assert w[1] - w[0] > 0.3


def test_window_pairs_refuse_trajectories_without_event_times() -> None:
    trajs = [
        Trajectory(t.evaluation, t.obs, t.actions, t.objectives)
        for t in random_trajectories(np.random.default_rng(0), 10)
    ]
    with pytest.raises(ValueError, match="event times"):
        make_learner(segment_length=5).fit(trajs, np.random.default_rng(0))
    assert make_learner().fit(trajs, np.random.default_rng(0))  # whole episodes do not need them


# -- a helper that can be farmed -----------------------------------------------------------------------

FARM_OBS = np.eye(OBS_DIM, dtype=np.float32)[:3]  # the states of the goal, key and farm events


def farmed_trajectory(goal: int, key: int, farms: int) -> Trajectory:
    """An episode of a small task (DoorKey's shape): the goal pays once, the key once, and the farm
    event (an opened door) every time it is repeated, each in a state of its own."""
    kinds = [1] * key + [2] * farms + [0] * goal
    objectives = np.zeros((len(kinds), N_OBJECTIVES), np.float32)
    objectives[np.arange(len(kinds)), kinds] = 1.0
    return trajectory(
        np.array([goal, key, farms], np.float64), FARM_OBS[kinds], np.array(kinds, np.int64), objectives
    )


def farmed_buffer(rng: np.random.Generator, count: int = 200) -> list[Trajectory]:
    """A third of the episodes reach the goal, taking the key and farming once or twice on the way;
    the failures farm anything from 0 to 29 times."""
    out = []
    for _ in range(count):
        if rng.random() < 0.3:
            out.append(farmed_trajectory(1, 1, int(rng.integers(1, 3))))
        else:
            out.append(farmed_trajectory(0, int(rng.random() < 0.7), int(rng.integers(0, 30))))
    return out


def fitted_weights(config: LearnerConfig, rounds: int = 30) -> np.ndarray:
    """W of the goal, the key and the farm event (each at its own state and action) after `rounds`."""
    torch.manual_seed(0)
    learner = WeightLearner(OBS_DIM, N_ACTIONS, N_OBJECTIVES, config)
    rng = np.random.default_rng(0)
    trajs = farmed_buffer(rng)
    for _ in range(rounds):
        learner.fit(trajs, rng)
    w = learner.weights(FARM_OBS, np.array([0, 1, 2]))
    return np.array([w[0, 0], w[1, 1], w[2, 2]])


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_the_defaults_w_drives_a_farmed_helpers_weight_to_0_where_the_papers_does_not(backend) -> None:
    from prefmorl_cli.config import PAPER_LEARNER, with_settings

    default = dataclasses.replace(LearnerConfig(hidden=(16, 16)), backend=backend)
    paper = with_settings(TrainConfig(learner=default), PAPER_LEARNER).learner
    (goal, key, farm), later = fitted_weights(default, 30), fitted_weights(default, 60)
    assert goal > 0.99 and key > 0.99  # what the successes needed keeps its weight
    # Only the pairs of a success and a failure speak of the farm, and the failures farmed more:
    # its weight keeps falling (about 8x per doubling of the rounds).
    assert farm < 0.005 and later[2] < farm / 4
    (paper_goal, _, paper_farm), paper_later = fitted_weights(paper, 30), fitted_weights(paper, 60)
    # The tie-break among failures prefers the one that farmed more and holds the weight up: 30
    # repeats at the paper's weight pay about as much as the goal, and more rounds do not change it.
    assert paper_farm > 0.02 and paper_later[2] > 0.02 and 30 * paper_later[2] > 0.5 * paper_goal


def test_a_clipped_output_alone_leaves_the_farmed_helper_paid() -> None:
    base = LearnerConfig(hidden=(16, 16))
    clipped_only = dataclasses.replace(base, weight_output="clipped", tie_break="everywhere")
    both = dataclasses.replace(base, weight_output="clipped")
    # The tie-break among failures pulls a clipped output off 0; without it the clip reaches 0.
    assert fitted_weights(clipped_only)[2] > 0.01
    assert fitted_weights(both)[2] == 0.0


def test_the_clipped_output_is_0_and_1_past_its_margins_with_the_sigmoids_gradient() -> None:
    network = WeightNetwork(OBS_DIM, N_ACTIONS, N_OBJECTIVES, (8,), inputs="constant", output="clipped")
    with torch.no_grad():
        network.constant.copy_(torch.tensor([4.0, 0.0, -4.0]))
    w = network.select(torch.zeros(1, OBS_DIM), torch.zeros(1, dtype=torch.long))
    np.testing.assert_allclose(w.detach().numpy(), [[1.0, 0.5, 0.0]], atol=1e-6)
    w.sum().backward()
    s = torch.sigmoid(torch.tensor([4.0, 0.0, -4.0]))
    np.testing.assert_allclose(network.constant.grad.numpy(), (1.2 * s * (1 - s)).numpy(), rtol=1e-6)
    assert (network.constant.grad > 0).all()  # a weight held at 0 (or 1) can still move
    np.testing.assert_allclose(
        numpy_weights(network, np.zeros((1, OBS_DIM), np.float32), np.zeros(1, np.int64)),
        [[1.0, 0.5, 0.0]],
        atol=1e-6,
    )


def repeat_flagged_trajectory(goal: int, key: int, farms: int) -> Trajectory:
    """`farmed_trajectory` as W sees it with the repeat flag: the farm event's first time is at its
    state, every repeat at the same state seen again (a state of its own: the fourth one-hot)."""
    kinds = [1] * key + [2] * farms + [0] * goal
    states = [1] * key + [2] * min(farms, 1) + [3] * max(farms - 1, 0) + [0] * goal
    objectives = np.zeros((len(kinds), N_OBJECTIVES), np.float32)
    objectives[np.arange(len(kinds)), kinds] = 1.0
    obs = np.eye(OBS_DIM, dtype=np.float32)[states]
    return trajectory(np.array([goal, key, farms], np.float64), obs, np.array(kinds, np.int64), objectives)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_with_the_repeat_flag_the_defaults_w_pays_a_first_event_and_prices_its_repeats_at_0(backend) -> None:
    from prefmorl_cli.config import PAPER_LEARNER, with_settings

    rng = np.random.default_rng(0)
    trajs = []
    for _ in range(200):  # farmed_buffer's episodes, as the repeat flag shows them
        if rng.random() < 0.3:
            trajs.append(repeat_flagged_trajectory(1, 1, int(rng.integers(1, 3))))
        else:
            trajs.append(repeat_flagged_trajectory(0, int(rng.random() < 0.7), int(rng.integers(0, 30))))

    def farm_weights(config: LearnerConfig) -> tuple[float, float]:
        torch.manual_seed(0)
        learner = WeightLearner(OBS_DIM, N_ACTIONS, N_OBJECTIVES, config)
        fit_rng = np.random.default_rng(0)
        for _ in range(30):
            learner.fit(trajs, fit_rng)
        w = learner.weights(np.eye(OBS_DIM, dtype=np.float32)[[2, 3]], np.array([2, 2]))
        return float(w[0, 2]), float(w[1, 2])

    default = dataclasses.replace(LearnerConfig(hidden=(16, 16)), backend=backend)
    paper = with_settings(TrainConfig(learner=default), PAPER_LEARNER).learner
    first, repeat = farm_weights(default)
    # Every success farmed once, at its first visit; only failures repeat: the repeats' weight falls
    # to 0, while the first time keeps a weight of its own.
    assert repeat < 0.005 and first > 10 * repeat
    _, paper_repeat = farm_weights(paper)
    # The paper's tie-break among failures prefers the one that repeated more: it holds the weight up.
    assert paper_repeat > 0.02
