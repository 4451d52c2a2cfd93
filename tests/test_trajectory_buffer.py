import io

import numpy as np
import pytest
import torch

from prefmorl_cli.config import LearnerConfig, TrainConfig, validate
from prefmorl_cli.preference import tpd
from prefmorl_cli.preference.trajectory_buffer import Trajectory, TrajectoryBuffer
from prefmorl_cli.training.loop import Session


def make(*evaluation: float, events: int = 1, obs_dim: int = 2, tag: float = 0.0) -> Trajectory:
    """A trajectory with the given returns; `tag` marks its observations so copies can be told apart."""
    n = len(evaluation)
    objectives = np.tile(np.asarray(evaluation, dtype=np.float32) / events, (events, 1))
    return Trajectory(
        evaluation=np.asarray(evaluation, dtype=np.float64),
        obs=np.full((events, obs_dim), tag, dtype=np.float32),
        actions=np.arange(events, dtype=np.int64),
        objectives=objectives.reshape(events, n),
    )


def tags(buffer: TrajectoryBuffer) -> set[float]:
    return {float(t.obs[0, 0]) for t in buffer.trajectories}


def test_from_episode_keeps_only_event_steps() -> None:
    obs = np.arange(12, dtype=np.float64).reshape(6, 2)
    actions = np.array([4, 3, 2, 1, 0, 5])
    objectives = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, -0.5, 0.25], [0, 0, 0], [1, 0, 0]])
    trajectory = Trajectory.from_episode(obs, actions, objectives)
    assert trajectory.num_events == 3
    np.testing.assert_array_equal(trajectory.obs, obs[[1, 3, 5]])
    np.testing.assert_array_equal(trajectory.actions, [3, 1, 5])
    np.testing.assert_array_equal(trajectory.objectives, objectives[[1, 3, 5]])
    np.testing.assert_array_equal(trajectory.evaluation, [2.0, -0.5, 0.25])
    np.testing.assert_array_equal(trajectory.times, [1, 3, 5])
    assert trajectory.obs.dtype == np.float32
    assert trajectory.actions.dtype == np.int64
    assert trajectory.objectives.dtype == np.float32
    assert trajectory.evaluation.dtype == np.float64


def test_from_episode_without_events_keeps_the_observation_shape() -> None:
    trajectory = Trajectory.from_episode(np.ones((5, 7)), np.zeros(5, dtype=int), np.zeros((5, 3)))
    assert trajectory.num_events == 0
    assert trajectory.obs.shape == (0, 7)
    assert trajectory.objectives.shape == (0, 3)
    np.testing.assert_array_equal(trajectory.evaluation, [0.0, 0.0, 0.0])


def test_from_episode_rejects_mismatched_lengths() -> None:
    with pytest.raises(ValueError):
        Trajectory.from_episode(np.ones((5, 2)), np.zeros(4, dtype=int), np.zeros((5, 3)))


def test_trajectory_is_an_immutable_copy() -> None:
    evaluation = np.array([1.0, 2.0])
    trajectory = make(1.0, 2.0)
    trajectory = Trajectory(evaluation, trajectory.obs, trajectory.actions, trajectory.objectives)
    evaluation[0] = 99.0
    assert trajectory.evaluation[0] == 1.0
    with pytest.raises(ValueError):
        trajectory.evaluation[0] = 5.0


def test_trajectory_rejects_event_times_that_do_not_match_its_event_steps() -> None:
    with pytest.raises(ValueError, match="times"):
        Trajectory(np.zeros(2), np.zeros((2, 4)), np.zeros(2, dtype=np.int64), np.zeros((2, 2)), np.zeros(3))


def test_buffer_state_keeps_event_times_and_loads_a_state_written_without_them() -> None:
    buffer = TrajectoryBuffer(capacity=4, top_k=1)
    buffer.add(Trajectory.from_episode(np.ones((4, 2)), np.zeros(4, dtype=int), np.eye(4, 3)))
    buffer.add(Trajectory.from_episode(np.ones((5, 2)), np.zeros(5, dtype=int), np.eye(5, 3)[::-1]))
    state = buffer.state_dict()
    restored = TrajectoryBuffer.from_state_dict(state)
    assert [t.times.tolist() for t in restored.trajectories] == [[0, 1, 2], [2, 3, 4]]
    # Checkpoints from before event times were kept still resume; their trajectories have none.
    old = {key: value for key, value in state.items() if key != "times"}
    assert all(t.times is None for t in TrajectoryBuffer.from_state_dict(old).trajectories)


def test_trajectory_rejects_objectives_that_do_not_match_the_evaluation() -> None:
    with pytest.raises(ValueError):
        Trajectory(np.zeros(3), np.zeros((2, 4)), np.zeros(2, dtype=np.int64), np.zeros((2, 2)))


def test_buffer_never_exceeds_capacity() -> None:
    rng = np.random.default_rng(0)
    buffer = TrajectoryBuffer(capacity=10, top_k=4)
    for step in range(60):
        buffer.add(make(*rng.integers(0, 4, size=3).astype(float), tag=step))
        assert len(buffer) == min(step + 1, 10)
        assert len(buffer.trajectories) == len(buffer)
        assert buffer.evaluations().shape == (len(buffer), 3)


def test_buffer_keeps_top_k_best_forever() -> None:
    rng = np.random.default_rng(1)
    buffer = TrajectoryBuffer(capacity=12, top_k=4)
    seen: list[tuple[float, int]] = []
    # Distinct primary returns make the best K of everything ever added well defined.
    primaries = rng.permutation(200).astype(float)
    for step, primary in enumerate(primaries):
        buffer.add(make(primary, *rng.integers(0, 3, size=2).astype(float), tag=step))
        seen.append((primary, step))
        best = {tag for _, tag in sorted(seen, reverse=True)[:4]}
        assert best <= tags(buffer)


def test_early_best_trajectory_survives_a_flood_of_worse_ones() -> None:
    buffer = TrajectoryBuffer(capacity=5, top_k=1)
    buffer.add(make(10.0, 0.0, tag=-1))
    buffer.extend(make(1.0, 5.0, tag=step) for step in range(100))
    assert -1.0 in tags(buffer)
    assert buffer.top(1)[0].obs[0, 0] == -1.0


def test_unprotected_slots_are_fifo() -> None:
    buffer = TrajectoryBuffer(capacity=5, top_k=2)
    buffer.add(make(9.0, tag=100))
    buffer.add(make(8.0, tag=101))
    # Every later trajectory ranks below the two protected ones, so the other three slots cycle.
    for step in range(20):
        buffer.add(make(float(step % 3), tag=step))
        if step >= 2:
            assert tags(buffer) == {100.0, 101.0, float(step - 2), float(step - 1), float(step)}


def test_displaced_top_k_member_becomes_unprotected_and_ages_out() -> None:
    buffer = TrajectoryBuffer(capacity=4, top_k=1)
    buffer.add(make(5.0, tag=0))
    buffer.extend([make(0.0, tag=1), make(0.0, tag=2), make(0.0, tag=3)])
    buffer.add(make(10.0, tag=4))
    # The new best takes the protected slot; the old best is now the oldest unprotected one.
    assert tags(buffer) == {1.0, 2.0, 3.0, 4.0}


def test_newcomer_outside_top_k_is_dropped_when_every_slot_is_protected() -> None:
    buffer = TrajectoryBuffer(capacity=3, top_k=3)
    buffer.extend([make(5.0, tag=0), make(6.0, tag=1), make(7.0, tag=2)])
    buffer.add(make(1.0, tag=3))
    assert tags(buffer) == {0.0, 1.0, 2.0}
    buffer.add(make(6.5, tag=4))
    assert tags(buffer) == {1.0, 2.0, 4.0}


def test_fifo_retention_evicts_oldest_even_if_best() -> None:
    buffer = TrajectoryBuffer(capacity=3, top_k=1, retention="fifo")
    buffer.add(make(100.0, tag=0))
    buffer.extend([make(0.0, tag=1), make(0.0, tag=2)])
    buffer.add(make(0.0, tag=3))
    assert tags(buffer) == {1.0, 2.0, 3.0}


def test_top_returns_best_in_rank_order() -> None:
    buffer = TrajectoryBuffer(capacity=10, top_k=3)
    buffer.extend(
        [make(1.0, 0.0, tag=0), make(3.0, 0.0, tag=1), make(1.0, 2.0, tag=2), make(2.0, 0.0, tag=3)]
    )
    assert [t.obs[0, 0] for t in buffer.top(3)] == [1.0, 3.0, 2.0]
    assert len(buffer.top(10)) == 4
    expected = tpd.rank(buffer.evaluations(), buffer.ages())
    assert [buffer.trajectories[i].obs[0, 0] for i in expected] == [t.obs[0, 0] for t in buffer.top(4)]


def test_primary_setting_decides_which_trajectories_are_protected() -> None:
    buffer = TrajectoryBuffer(capacity=2, top_k=1, primary=1)
    buffer.add(make(0.0, 9.0, tag=0))
    buffer.add(make(9.0, 0.0, tag=1))
    buffer.add(make(9.0, 0.0, tag=2))
    assert tags(buffer) == {0.0, 2.0}


def test_buffer_rejects_a_trajectory_with_another_objective_count() -> None:
    buffer = TrajectoryBuffer(capacity=5, top_k=2)
    buffer.add(make(1.0, 2.0))
    with pytest.raises(ValueError):
        buffer.add(make(1.0, 2.0, 3.0))


def test_buffer_rejects_invalid_settings() -> None:
    with pytest.raises(ValueError):
        TrajectoryBuffer(capacity=5, top_k=6)
    with pytest.raises(ValueError):
        TrajectoryBuffer(capacity=0, top_k=0)
    with pytest.raises(ValueError):
        TrajectoryBuffer(retention="lifo")  # type: ignore[arg-type]


@pytest.mark.parametrize("retention", ["topk", "fifo"])
def test_state_dict_round_trip(retention: str) -> None:
    rng = np.random.default_rng(3)
    buffer = TrajectoryBuffer(capacity=8, top_k=3, retention=retention)  # type: ignore[arg-type]
    for step in range(20):
        events = int(rng.integers(0, 4))
        evaluation = rng.integers(0, 3, size=3).astype(float)
        buffer.add(make(*evaluation, events=max(events, 1), obs_dim=4, tag=step))
    buffer.add(Trajectory.from_episode(np.ones((3, 4)), np.zeros(3, dtype=int), np.zeros((3, 3))))

    file = io.BytesIO()
    torch.save({"buffer": buffer.state_dict()}, file)
    file.seek(0)
    state = torch.load(file, weights_only=True)["buffer"]
    restored = TrajectoryBuffer(capacity=8, top_k=3, retention=retention)  # type: ignore[arg-type]
    restored.load_state_dict(state)

    assert len(restored) == len(buffer)
    assert restored.num_added == buffer.num_added
    np.testing.assert_array_equal(restored.ages(), buffer.ages())
    np.testing.assert_array_equal(restored.evaluations(), buffer.evaluations())
    for original, copy in zip(buffer.trajectories, restored.trajectories, strict=True):
        for field in ("evaluation", "obs", "actions", "objectives"):
            np.testing.assert_array_equal(getattr(copy, field), getattr(original, field))
            assert getattr(copy, field).dtype == getattr(original, field).dtype
    # The restored buffer goes on evicting exactly as the original would.
    for step in range(30, 40):
        for target in (buffer, restored):
            target.add(make(float(step % 4), 1.0, 0.0, obs_dim=4, tag=step))
        # Ages are unique insertion ids, so equal ages mean the same trajectories were kept.
        np.testing.assert_array_equal(restored.ages(), buffer.ages())
        np.testing.assert_array_equal(restored.evaluations(), buffer.evaluations())


def test_state_dict_of_an_empty_buffer_round_trips() -> None:
    state = TrajectoryBuffer(capacity=4, top_k=2).state_dict()
    restored = TrajectoryBuffer.from_state_dict(state)
    assert len(restored) == 0
    assert (restored.capacity, restored.top_k, restored.retention) == (4, 2, "topk")
    restored.add(make(1.0, 2.0))
    assert len(restored) == 1


def test_state_dict_holds_only_checkpoint_safe_values() -> None:
    buffer = TrajectoryBuffer(capacity=4, top_k=2)
    buffer.extend([make(1.0, 2.0, events=2), make(0.0, 1.0, events=3)])
    state = buffer.state_dict()
    assert all(isinstance(value, int | str | torch.Tensor) for value in state.values())
    np.testing.assert_array_equal(state["offsets"].numpy(), [0, 2, 5])
    assert state["obs"].shape == (5, 2)


def test_load_state_dict_rejects_other_settings() -> None:
    state = TrajectoryBuffer(capacity=4, top_k=2).state_dict()
    with pytest.raises(ValueError, match="top_k"):
        TrajectoryBuffer(capacity=4, top_k=1).load_state_dict(state)
    with pytest.raises(ValueError, match="retention"):
        TrajectoryBuffer(capacity=4, top_k=2, retention="fifo").load_state_dict(state)


def session_buffer(**learner: object) -> TrajectoryBuffer:
    config = TrainConfig(num_envs=2, learner=LearnerConfig(**learner))  # type: ignore[arg-type]
    buffer = Session(config).trajectories
    assert buffer is not None
    return buffer


def test_the_run_config_decides_the_retention_of_the_sessions_trajectory_buffer() -> None:
    assert session_buffer().retention == "topk"
    fifo = session_buffer(retention="fifo", buffer_capacity=3, top_k=1)
    assert (fifo.retention, fifo.capacity, fifo.top_k) == ("fifo", 3, 1)
    # The setting is live, not just stored: the best trajectory is evicted first in, first out.
    fifo.extend([make(100.0, tag=0), make(0.0, tag=1), make(0.0, tag=2), make(0.0, tag=3)])
    assert tags(fifo) == {1.0, 2.0, 3.0}


def test_an_unknown_retention_is_refused_with_a_one_line_message() -> None:
    with pytest.raises(ValueError, match=r"^learner.retention must be one of topk, fifo, got 'lifo'$"):
        validate(TrainConfig(learner=LearnerConfig(retention="lifo")))  # type: ignore[arg-type]


def test_sample_pairs_are_distinct_and_seeded() -> None:
    buffer = TrajectoryBuffer(capacity=10, top_k=2)
    buffer.extend(make(float(i), tag=i) for i in range(4))
    first, second = buffer.sample_pairs(12_000, np.random.default_rng(7))
    assert first.shape == second.shape == (12_000,)
    assert np.all(first != second)
    assert first.min() >= 0 and max(first.max(), second.max()) < 4
    # All 12 ordered pairs appear about equally often (expected 1000 each, sd about 30).
    counts = np.bincount(first * 4 + second, minlength=16).reshape(4, 4)
    off_diagonal = counts[~np.eye(4, dtype=bool)]
    assert off_diagonal.min() > 850 and off_diagonal.max() < 1150

    again = buffer.sample_pairs(12_000, np.random.default_rng(7))
    np.testing.assert_array_equal(again[0], first)
    np.testing.assert_array_equal(again[1], second)
    other = buffer.sample_pairs(12_000, np.random.default_rng(8))
    assert not np.array_equal(other[0], first)


def test_sample_pairs_needs_two_trajectories() -> None:
    buffer = TrajectoryBuffer(capacity=10, top_k=2)
    buffer.add(make(1.0))
    with pytest.raises(ValueError):
        buffer.sample_pairs(4, np.random.default_rng(0))
