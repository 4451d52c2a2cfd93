"""Replay buffer: storage layout, ring eviction, sampling and checkpointing."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from prefmorl_cli.agents.replay_buffer import BATCH_FIELDS, ReplayBatch, ReplayBuffer

OBS_DIM = 10
N_OBJ = 3


def _transitions(start: int, n: int) -> dict[str, np.ndarray]:
    """N transitions whose every field encodes its global index, so that survivors are identifiable."""
    ids = np.arange(start, start + n)
    return {
        "obs": np.repeat(ids[:, None], OBS_DIM, axis=1).astype(np.float32),
        "actions": (ids % 4).astype(np.int64),
        "objectives": np.repeat(ids[:, None], N_OBJ, axis=1).astype(np.float32) * 0.5,
        "next_obs": np.repeat(ids[:, None] + 1, OBS_DIM, axis=1).astype(np.float32),
        "terminated": ids % 3 == 0,
        "truncated": ids % 5 == 0,
    }


def _stored_ids(buffer: ReplayBuffer) -> set[int]:
    return {int(i) for i in buffer.obs[: len(buffer), 0]}


def test_add_and_sample_give_documented_shapes_and_dtypes() -> None:
    buffer = ReplayBuffer(capacity=50, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    buffer.add(**_transitions(0, 8))
    batch = buffer.sample(32, np.random.default_rng(0))

    assert isinstance(batch, ReplayBatch)
    assert len(buffer) == 8
    assert len(batch) == 32
    assert batch.obs.shape == (32, OBS_DIM) and batch.obs.dtype == np.float32
    assert batch.actions.shape == (32,) and batch.actions.dtype == np.int64
    assert batch.objectives.shape == (32, N_OBJ) and batch.objectives.dtype == np.float32
    assert batch.next_obs.shape == (32, OBS_DIM) and batch.next_obs.dtype == np.float32
    assert batch.terminated.shape == (32,) and batch.terminated.dtype == np.bool_
    assert batch.truncated.shape == (32,) and batch.truncated.dtype == np.bool_
    # Every sampled row is one stored transition, its fields kept together.
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.obs[:, 0] + 1)
    np.testing.assert_array_equal(batch.objectives[:, 0], batch.obs[:, 0] * 0.5)
    assert set(batch.obs[:, 0].astype(int)) <= set(range(8))


def test_sample_only_draws_filled_slots() -> None:
    buffer = ReplayBuffer(capacity=1000, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    buffer.add(**_transitions(1, 3))  # ids 1..3; an unfilled slot would read as id 0
    batch = buffer.sample(500, np.random.default_rng(1))
    assert set(batch.obs[:, 0].astype(int)) == {1, 2, 3}


def test_wrap_around_keeps_the_newest_capacity_transitions() -> None:
    buffer = ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    buffer.add(**_transitions(0, 8))
    buffer.add(**_transitions(8, 8))  # wraps: slots 8, 9 then 0..5

    assert len(buffer) == 10
    assert _stored_ids(buffer) == set(range(6, 16))
    # Fields of a wrapped transition stay aligned.
    row = int(np.flatnonzero(buffer.obs[:, 0] == 12)[0])
    assert buffer.actions[row] == 12 % 4
    assert buffer.next_obs[row, 0] == 13
    assert buffer.objectives[row, 0] == 6.0


def test_a_batch_larger_than_capacity_keeps_its_newest_rows() -> None:
    buffer = ReplayBuffer(capacity=4, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    buffer.add(**_transitions(0, 3))
    buffer.add(**_transitions(3, 9))
    assert len(buffer) == 4
    assert _stored_ids(buffer) == {8, 9, 10, 11}
    buffer.add(**_transitions(12, 1))  # must overwrite the oldest survivor, 8
    assert _stored_ids(buffer) == {9, 10, 11, 12}


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 12),
    sizes=st.lists(st.integers(1, 15), min_size=1, max_size=8),
)
def test_ring_matches_a_keep_last_capacity_model(capacity: int, sizes: list[int]) -> None:
    buffer = ReplayBuffer(capacity=capacity, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    added = 0
    for n in sizes:
        buffer.add(**_transitions(added, n))
        added += n
        assert len(buffer) == min(added, capacity)
        assert _stored_ids(buffer) == set(range(max(0, added - capacity), added))


def test_terminated_and_truncated_are_stored_separately() -> None:
    buffer = ReplayBuffer(capacity=4, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    data = _transitions(0, 4)
    data["terminated"] = np.array([True, False, False, True])
    data["truncated"] = np.array([False, True, False, True])
    buffer.add(**data)
    np.testing.assert_array_equal(buffer.terminated, [True, False, False, True])
    np.testing.assert_array_equal(buffer.truncated, [False, True, False, True])

    batch = buffer.sample(200, np.random.default_rng(2))
    ids = batch.obs[:, 0].astype(int)
    np.testing.assert_array_equal(batch.terminated, data["terminated"][ids])
    np.testing.assert_array_equal(batch.truncated, data["truncated"][ids])


def test_add_rejects_arrays_that_would_broadcast() -> None:
    buffer = ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    data = _transitions(0, 4)
    data["objectives"] = data["objectives"][:, :1]  # (N, 1) would silently fill all objectives
    with pytest.raises(ValueError, match="objectives"):
        buffer.add(**data)
    assert len(buffer) == 0


def test_sampling_is_reproducible_for_the_same_seed() -> None:
    buffer = ReplayBuffer(capacity=100, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    buffer.add(**_transitions(0, 100))
    a = buffer.sample(64, np.random.default_rng(7))
    b = buffer.sample(64, np.random.default_rng(7))
    c = buffer.sample(64, np.random.default_rng(8))
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert not np.array_equal(a.obs, c.obs)


def _empty_batch(buffer: ReplayBuffer, rows: int) -> ReplayBatch:
    """Rows of the stored arrays' shapes and dtypes, filled with a value no transition holds."""
    return ReplayBatch(
        **{
            name: np.full((rows, *getattr(buffer, name).shape[1:]), -7, getattr(buffer, name).dtype)
            for name in BATCH_FIELDS
        }
    )


@pytest.mark.parametrize("prioritized", [False, True])
def test_sampling_into_given_arrays_draws_what_a_fresh_sample_draws(prioritized: bool) -> None:
    buffer = ReplayBuffer(capacity=100, obs_dim=OBS_DIM, n_objectives=N_OBJ, prioritized=prioritized)
    buffer.add(**_transitions(0, 80))
    if prioritized:
        buffer.update_priorities(np.arange(80), np.linspace(0.1, 3.0, 80))
        fresh, fresh_slots, fresh_weights = buffer.sample_prioritized(64, np.random.default_rng(3), 0.6, 0.4)
        out = _empty_batch(buffer, 64)
        into, slots, weights = buffer.sample_prioritized(64, np.random.default_rng(3), 0.6, 0.4, out=out)
        np.testing.assert_array_equal(slots, fresh_slots)
        np.testing.assert_array_equal(weights, fresh_weights)
    else:
        fresh = buffer.sample(64, np.random.default_rng(3))
        out = _empty_batch(buffer, 64)
        into = buffer.sample(64, np.random.default_rng(3), out=out)
    assert into is out
    for name in BATCH_FIELDS:
        np.testing.assert_array_equal(getattr(into, name), getattr(fresh, name))


def test_sampling_an_empty_buffer_is_an_error() -> None:
    buffer = ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(1, np.random.default_rng(0))


def test_state_dict_round_trips_through_a_weights_only_checkpoint() -> None:
    buffer = ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    buffer.add(**_transitions(0, 13))  # wrapped, write position mid-ring
    file = io.BytesIO()
    torch.save({"buffer": buffer.state_dict()}, file)
    file.seek(0)
    state = torch.load(file, weights_only=True)["buffer"]

    restored = ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    restored.load_state_dict(state)
    assert len(restored) == len(buffer)
    for name in ("obs", "actions", "objectives", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(restored, name), getattr(buffer, name))
    # Same future: the next add overwrites the same slot and sampling matches.
    buffer.add(**_transitions(13, 1))
    restored.add(**_transitions(13, 1))
    np.testing.assert_array_equal(restored.obs, buffer.obs)
    np.testing.assert_array_equal(
        restored.sample(16, np.random.default_rng(3)).obs, buffer.sample(16, np.random.default_rng(3)).obs
    )


def test_state_dict_of_a_partly_filled_buffer_round_trips() -> None:
    buffer = ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    buffer.add(**_transitions(0, 4))
    state = buffer.state_dict()
    assert state["obs"].shape == (4, OBS_DIM)  # only the filled part is saved
    restored = ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    restored.load_state_dict(state)
    assert len(restored) == 4
    assert _stored_ids(restored) == {0, 1, 2, 3}


def test_state_dict_is_a_snapshot_and_rejects_a_different_shape() -> None:
    buffer = ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=N_OBJ)
    buffer.add(**_transitions(0, 10))
    state = buffer.state_dict()
    buffer.add(**_transitions(10, 5))
    assert int(state["obs"][0, 0]) == 0  # later adds do not leak into the snapshot
    with pytest.raises(ValueError, match="n_objectives"):
        ReplayBuffer(capacity=10, obs_dim=OBS_DIM, n_objectives=2).load_state_dict(state)


def _two_env_buffer(capacity: int, steps: int, ends: dict[tuple[int, int], str]) -> ReplayBuffer:
    """Two envs stepped `steps` times; row (t, e) has obs[0] = 10 t + e; `ends` marks episode ends."""
    buffer = ReplayBuffer(capacity, OBS_DIM, N_OBJ)
    for t in range(steps):
        ids = np.array([10 * t, 10 * t + 1], dtype=np.float32)
        terminated = np.array([ends.get((t, e)) == "terminated" for e in (0, 1)])
        truncated = np.array([ends.get((t, e)) == "truncated" for e in (0, 1)])
        buffer.add(
            obs=np.repeat(ids[:, None], OBS_DIM, axis=1),
            actions=np.array([t % 4, (t + 1) % 4]),
            objectives=np.repeat(ids[:, None], N_OBJ, axis=1),
            next_obs=np.repeat(ids[:, None] + 100, OBS_DIM, axis=1),
            terminated=terminated,
            truncated=truncated,
        )
    return buffer


def _windows(buffer: ReplayBuffer, n: int, seed: int = 0, batch: int = 200):
    window = buffer.sample_n_step(batch, np.random.default_rng(seed), n, stride=2)
    starts = window.batch.obs[:, 0].astype(int)
    return window, starts


def test_n_step_windows_follow_one_env_until_its_episode_ends() -> None:
    buffer = _two_env_buffer(100, 10, {(3, 0): "terminated", (5, 1): "truncated"})
    window, starts = _windows(buffer, n=3)
    for i, start in enumerate(starts):
        t, env = divmod(int(start), 10)
        end = 3 if env == 0 and t <= 3 else 5 if env == 1 and t <= 5 else 9
        length = min(3, end - t + 1)
        assert window.steps[i] == length
        expected = [10 * (t + k) + env for k in range(length)]
        assert window.obs[i, :length, 0].astype(int).tolist() == expected
        assert not window.valid[i, length:].any()
        last = 10 * (t + length - 1) + env
        assert window.batch.next_obs[i, 0] == last + 100  # bootstrap from the window's last step
        assert window.batch.terminated[i] == (env == 0 and t + length - 1 == 3)
        assert window.batch.truncated[i] == (env == 1 and t + length - 1 == 5)


def test_n_step_sampling_draws_the_same_transitions_as_sample() -> None:
    buffer = _two_env_buffer(100, 10, {})
    one = buffer.sample(64, np.random.default_rng(7))
    window = buffer.sample_n_step(64, np.random.default_rng(7), 4, stride=2)
    np.testing.assert_array_equal(one.obs, window.batch.obs)
    np.testing.assert_array_equal(one.actions, window.batch.actions)


def test_n_step_windows_cross_the_ring_boundary_but_never_reach_overwritten_rows() -> None:
    buffer = _two_env_buffer(8, 7, {})  # steps 3..6 survive; the newest (step 6) sits mid-ring
    window, starts = _windows(buffer, n=3)
    for i, start in enumerate(starts):
        t, env = divmod(int(start), 10)
        length = min(3, 6 - t + 1)
        assert window.steps[i] == length
        assert window.obs[i, :length, 0].astype(int).tolist() == [10 * (t + k) + env for k in range(length)]


# --- prioritised replay ------------------------------------------------------------------------


def _prioritized(n: int, capacity: int = 100) -> ReplayBuffer:
    buffer = ReplayBuffer(capacity, OBS_DIM, N_OBJ, prioritized=True)
    buffer.add(**_transitions(0, n))
    return buffer


def test_prioritized_sampling_frequencies_follow_priorities_to_the_alpha() -> None:
    buffer = _prioritized(4)
    td = np.array([1.0, 2.0, 4.0, 8.0])
    buffer.update_priorities(np.arange(4), td)
    alpha = 0.5
    _, idx, _ = buffer.sample_prioritized(200_000, np.random.default_rng(0), alpha, beta=0.4)
    frequencies = np.bincount(idx, minlength=4) / len(idx)
    expected = (td + 1e-6) ** alpha / ((td + 1e-6) ** alpha).sum()  # 0.14, 0.20, 0.28, 0.39
    # Uniform sampling (0.25 each) misses every expected share by at least 0.025, 5x the tolerance.
    np.testing.assert_allclose(frequencies, expected, atol=0.005)
    _, flat, _ = buffer.sample_prioritized(200_000, np.random.default_rng(0), alpha=0.0, beta=0.4)
    np.testing.assert_allclose(np.bincount(flat, minlength=4) / len(flat), 0.25, atol=0.005)


def test_prioritized_sampling_returns_the_rows_of_its_slots_and_only_filled_slots() -> None:
    buffer = _prioritized(3, capacity=1000)
    batch, idx, _ = buffer.sample_prioritized(500, np.random.default_rng(1), alpha=0.6, beta=0.4)
    assert set(idx.tolist()) == {0, 1, 2}
    np.testing.assert_array_equal(batch.obs[:, 0], idx)  # slot i holds transition i
    np.testing.assert_array_equal(batch.next_obs[:, 0], idx + 1)


def test_prioritized_sampling_uses_one_uniform_draw_per_transition() -> None:
    buffer = _prioritized(10)
    rng = np.random.default_rng(2)
    buffer.sample_prioritized(32, rng, alpha=0.6, beta=0.4)
    reference = np.random.default_rng(2)
    reference.random(32)
    assert rng.random() == reference.random()


class _TopDraw:
    """A generator stand-in whose draws are all 1.0, the value `random` excludes but rounding can reach."""

    def random(self, size: int) -> np.ndarray:
        return np.ones(size)


def test_a_draw_at_the_top_of_the_range_stays_in_the_filled_slots() -> None:
    buffer = _prioritized(5)
    _, idx, _ = buffer.sample_prioritized(3, _TopDraw(), alpha=0.6, beta=0.4)  # type: ignore[arg-type]
    assert idx.tolist() == [4, 4, 4]


def test_new_transitions_get_the_largest_priority_seen_so_far() -> None:
    buffer = _prioritized(4, capacity=8)
    np.testing.assert_array_equal(buffer.priorities[:4], 1.0)  # before any TD error: 1
    buffer.update_priorities(np.array([0, 1]), np.array([3.0, -0.5], dtype=np.float32))
    np.testing.assert_allclose(buffer.priorities[:4], [3.0 + 1e-6, 0.5 + 1e-6, 1.0, 1.0])
    buffer.add(**_transitions(4, 2))
    np.testing.assert_allclose(buffer.priorities[4:6], 3.0 + 1e-6)
    buffer.update_priorities(np.array([0]), np.array([0.1]))  # the max seen so far stays
    buffer.add(**_transitions(6, 4))  # wraps into slots 6, 7, 0, 1
    np.testing.assert_allclose(buffer.priorities[[6, 7, 0, 1]], 3.0 + 1e-6)
    np.testing.assert_allclose(buffer.priorities[[2, 3]], 1.0)


def test_importance_weights_are_n_p_to_the_minus_beta_over_the_batch_max() -> None:
    buffer = _prioritized(6)
    priorities = np.array([0.5, 1.0, 2.0, 3.0, 0.1, 5.0])
    buffer.update_priorities(np.arange(6), priorities)
    alpha, beta = 0.7, 0.5
    _, idx, weights = buffer.sample_prioritized(64, np.random.default_rng(3), alpha, beta)
    p = (priorities + 1e-6) ** alpha
    w = (6 * p[idx] / p.sum()) ** -beta
    assert weights.dtype == np.float32
    np.testing.assert_allclose(weights, w / w.max(), rtol=1e-6)
    assert weights.max() == 1.0 and len(set(weights.tolist())) > 1
    _, _, ones = buffer.sample_prioritized(64, np.random.default_rng(3), alpha, beta=0.0)
    np.testing.assert_array_equal(ones, 1.0)


def test_the_uniform_sample_of_a_prioritized_buffer_draws_what_a_uniform_buffer_draws() -> None:
    uniform = ReplayBuffer(100, OBS_DIM, N_OBJ)
    uniform.add(**_transitions(0, 100))
    prioritized = _prioritized(100)
    prioritized.update_priorities(np.arange(10), np.arange(10.0))
    a = uniform.sample(64, np.random.default_rng(7))
    b = prioritized.sample(64, np.random.default_rng(7))
    np.testing.assert_array_equal(a.obs, b.obs)


def test_priority_methods_of_a_uniform_buffer_are_an_error() -> None:
    buffer = ReplayBuffer(10, OBS_DIM, N_OBJ)
    buffer.add(**_transitions(0, 4))
    with pytest.raises(ValueError, match="prioritized=True"):
        buffer.sample_prioritized(4, np.random.default_rng(0), 0.6, 0.4)
    with pytest.raises(ValueError, match="prioritized=True"):
        buffer.update_priorities(np.arange(2), np.ones(2))
    assert "priorities" not in buffer.state_dict()  # a uniform buffer's state is what it always was


def test_prioritized_state_round_trips_through_a_weights_only_checkpoint() -> None:
    buffer = _prioritized(13, capacity=10)  # wrapped, write position mid-ring
    buffer.update_priorities(np.array([0, 4, 9]), np.array([7.0, 0.25, 2.0]))
    file = io.BytesIO()
    torch.save({"buffer": buffer.state_dict()}, file)
    file.seek(0)
    state = torch.load(file, weights_only=True)["buffer"]

    restored = ReplayBuffer(10, OBS_DIM, N_OBJ, prioritized=True)
    restored.load_state_dict(state)
    np.testing.assert_array_equal(restored.priorities, buffer.priorities)
    # Same future: new transitions get the same (max) priority and the draws match.
    buffer.add(**_transitions(13, 1))
    restored.add(**_transitions(13, 1))
    np.testing.assert_array_equal(restored.priorities, buffer.priorities)
    assert buffer.priorities[3] == 7.0 + 1e-6
    a = buffer.sample_prioritized(16, np.random.default_rng(3), 0.6, 0.4)
    b = restored.sample_prioritized(16, np.random.default_rng(3), 0.6, 0.4)
    for x, y in zip(a[1:], b[1:], strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a[0].obs, b[0].obs)


def test_an_old_state_without_priorities_loads_into_a_uniform_buffer_only() -> None:
    old = ReplayBuffer(10, OBS_DIM, N_OBJ)
    old.add(**_transitions(0, 6))
    state = old.state_dict()
    assert "priorities" not in state
    uniform = ReplayBuffer(10, OBS_DIM, N_OBJ)
    uniform.load_state_dict(state)
    assert _stored_ids(uniform) == set(range(6))
    # Made-up priorities would give a resumed prioritised run other draws: refused both ways.
    with pytest.raises(ValueError, match="priorities"):
        ReplayBuffer(10, OBS_DIM, N_OBJ, prioritized=True).load_state_dict(state)
    with pytest.raises(ValueError, match="priorities"):
        ReplayBuffer(10, OBS_DIM, N_OBJ).load_state_dict(_prioritized(6, capacity=10).state_dict())


def test_sampling_draws_what_powers_of_the_current_priorities_give_after_adds_and_updates() -> None:
    # The buffer keeps priorities ** alpha up to date slot by slot; a buffer restored from its state
    # raises every priority afresh, and both must draw the same slots with the same weights.
    rng = np.random.default_rng(5)
    buffer = _prioritized(7, capacity=12)
    for step in range(6):
        alpha = 0.6 if step != 3 else 0.3  # a change of alpha in between as well
        buffer.sample_prioritized(8, rng, alpha, 0.4)
        buffer.update_priorities(rng.integers(0, len(buffer), 5), rng.normal(size=5))
        buffer.add(**_transitions(7 + step, 2))
        fresh = ReplayBuffer(12, OBS_DIM, N_OBJ, prioritized=True)
        fresh.load_state_dict(buffer.state_dict())
        a = buffer.sample_prioritized(32, np.random.default_rng(step), 0.6, 0.4)
        b = fresh.sample_prioritized(32, np.random.default_rng(step), 0.6, 0.4)
        np.testing.assert_array_equal(a[1], b[1])
        np.testing.assert_array_equal(a[2], b[2])
