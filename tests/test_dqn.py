"""DQN: learning a known MDP, TD targets at episode ends, target updates, acting, checkpoints."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch

from prefmorl_cli.agents.dqn import DQN, QNetwork, linear_epsilon
from prefmorl_cli.agents.replay_buffer import ReplayBatch, ReplayBuffer
from prefmorl_cli.config import DQNConfig

OBS_DIM = 10
N_ACTIONS = 4
SMALL = DQNConfig(hidden=(16, 16), batch_size=8, target_update_interval=1_000)


def _dqn(config: DQNConfig = SMALL, seed: int = 0, obs_dim: int = OBS_DIM, n_actions: int = N_ACTIONS) -> DQN:
    torch.manual_seed(seed)
    return DQN(obs_dim, n_actions, config)


def _batch(
    terminated: list[bool], truncated: list[bool], seed: int = 0, obs_dim: int = OBS_DIM
) -> ReplayBatch:
    rng = np.random.default_rng(seed)
    b = len(terminated)
    return ReplayBatch(
        obs=rng.random((b, obs_dim), dtype=np.float32),
        actions=rng.integers(0, N_ACTIONS, size=b),
        objectives=rng.random((b, 3), dtype=np.float32),
        next_obs=rng.random((b, obs_dim), dtype=np.float32),
        terminated=np.array(terminated, dtype=bool),
        truncated=np.array(truncated, dtype=bool),
    )


def _set_constant_output(net: QNetwork, values: list[float]) -> None:
    """Make `net` output `values` for every observation."""
    last = net.linears()[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(values))


def _params(net: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in net.parameters()]


def _same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


# --- learning a known MDP -------------------------------------------------------------------

CHAIN = 6  # states 0..5; 0 and 5 are terminal
LURE = 1.0  # entering state 0
PRIZE = 1.5  # entering state 5
STEP_COST = -0.1  # every other move
GAMMA = 0.9


def _chain_step(states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Action 0 moves left, 1 moves right; deterministic."""
    nxt = states + np.where(actions == 1, 1, -1)
    rewards = np.where(nxt == 0, LURE, np.where(nxt == CHAIN - 1, PRIZE, STEP_COST))
    return nxt, rewards.astype(np.float32), (nxt == 0) | (nxt == CHAIN - 1)


def _chain_optimal_q() -> np.ndarray:
    """Q* by value iteration, shape (CHAIN, 2); rows of terminal states stay 0."""
    q = np.zeros((CHAIN, 2))
    states = np.repeat(np.arange(1, CHAIN - 1), 2)
    actions = np.tile([0, 1], CHAIN - 2)
    nxt, rewards, terminal = _chain_step(states, actions)
    for _ in range(500):
        v = q.max(axis=1)
        q[states, actions] = rewards + GAMMA * np.where(terminal, 0.0, v[nxt])
    return q


def _one_hot(states: np.ndarray) -> np.ndarray:
    return np.eye(CHAIN, dtype=np.float32)[states]


def test_optimal_q_of_the_chain_mixes_lure_and_delayed_prize() -> None:
    # Guards the learning test below against a degenerate MDP: next to the lure taking it is
    # optimal, one step further the delayed prize wins, with margins the learner must resolve.
    q = _chain_optimal_q()
    np.testing.assert_array_equal(q[1:-1].argmax(axis=1), [0, 1, 1, 1])
    assert np.min(np.abs(q[1:-1, 0] - q[1:-1, 1])) > 0.15


def test_dqn_learns_the_optimal_policy_and_q_values_of_a_chain_mdp() -> None:
    seed, n_envs, updates, horizon = 0, 4, 800, 20
    config = DQNConfig(
        gamma=GAMMA,
        hidden=(32,),
        learning_rate=3e-3,
        batch_size=32,
        target_update_interval=50,
        epsilon_end=0.1,
        exploration_fraction=0.5,
        # The chain's observation has no clock, so hitting the horizon is not an end of the task.
        bootstrap_on_truncation=True,
    )
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    agent = DQN(CHAIN, 2, config)
    buffer = ReplayBuffer(capacity=5_000, obs_dim=CHAIN, n_objectives=1)

    # Starts spread over every non-terminal state so that all of them are visited.
    states = rng.integers(1, CHAIN - 1, size=n_envs)
    clock = np.zeros(n_envs, dtype=np.int64)
    for step in range(updates):
        actions = agent.act(_one_hot(states), linear_epsilon(step, updates, config), rng)
        nxt, rewards, terminated = _chain_step(states, actions)
        clock += 1
        truncated = (clock >= horizon) & ~terminated
        buffer.add(
            obs=_one_hot(states),
            actions=actions,
            objectives=rewards[:, None],
            next_obs=_one_hot(nxt),
            terminated=terminated,
            truncated=truncated,
        )
        done = terminated | truncated
        states = np.where(done, rng.integers(1, CHAIN - 1, size=n_envs), nxt)
        clock[done] = 0
        if len(buffer) >= config.batch_size:
            batch = buffer.sample(config.batch_size, rng)
            agent.update(batch, batch.objectives[:, 0])

    optimal = _chain_optimal_q()[1:-1]
    inner = _one_hot(np.arange(1, CHAIN - 1))
    np.testing.assert_array_equal(agent.greedy(inner), optimal.argmax(axis=1))
    with torch.no_grad():
        learned = agent.online(torch.from_numpy(inner)).numpy()
    np.testing.assert_allclose(learned, optimal, atol=0.1)


# --- TD targets at episode ends --------------------------------------------------------------


def test_terminal_transition_target_is_the_reward_alone() -> None:
    agent = _dqn()
    _set_constant_output(agent.target, [100.0] * N_ACTIONS)
    batch = _batch(terminated=[True, False, True, False], truncated=[False, False, False, False])
    rewards = np.array([0.5, 0.5, -1.0, 2.0], dtype=np.float32)

    targets = agent.td_targets(batch, rewards).numpy()

    np.testing.assert_allclose(targets, [0.5, 0.5 + 0.9 * 100, -1.0, 2.0 + 0.9 * 100], rtol=1e-6)


def test_update_trains_on_the_unbootstrapped_target_of_terminal_transitions() -> None:
    # With the target net at 100 a bootstrapped target would give a loss near 90.
    terminal, ongoing = _dqn(), _dqn()
    for agent in (terminal, ongoing):
        _set_constant_output(agent.target, [100.0] * N_ACTIONS)
    rewards = np.zeros(8, dtype=np.float32)
    loss_terminal = terminal.update(_batch([True] * 8, [False] * 8), rewards)["loss"]
    loss_ongoing = ongoing.update(_batch([False] * 8, [False] * 8), rewards)["loss"]
    assert loss_terminal < 1.0
    assert loss_ongoing > 80.0


def test_truncation_is_not_bootstrapped_by_default() -> None:
    agent = _dqn()
    assert agent.config.bootstrap_on_truncation is False
    _set_constant_output(agent.target, [100.0] * N_ACTIONS)
    batch = _batch(terminated=[False, False], truncated=[True, False])
    targets = agent.td_targets(batch, np.ones(2, dtype=np.float32)).numpy()
    np.testing.assert_allclose(targets, [1.0, 1.0 + 0.9 * 100], rtol=1e-6)


def test_truncation_is_bootstrapped_when_configured_but_termination_never_is() -> None:
    agent = _dqn(dataclasses.replace(SMALL, bootstrap_on_truncation=True))
    _set_constant_output(agent.target, [100.0] * N_ACTIONS)
    batch = _batch(terminated=[False, True, True], truncated=[True, True, False])
    targets = agent.td_targets(batch, np.ones(3, dtype=np.float32)).numpy()
    np.testing.assert_allclose(targets, [1.0 + 0.9 * 100, 1.0, 1.0], rtol=1e-6)


def test_double_dqn_evaluates_the_online_argmax_with_the_target_net() -> None:
    batch = _batch(terminated=[False], truncated=[False])
    rewards = np.zeros(1, dtype=np.float32)
    results = {}
    for double in (True, False):
        agent = _dqn(dataclasses.replace(SMALL, double_dqn=double))
        _set_constant_output(agent.online, [5.0, 0.0, 0.0, 0.0])  # online prefers action 0
        _set_constant_output(agent.target, [10.0, 20.0, 30.0, 40.0])
        results[double] = float(agent.td_targets(batch, rewards)[0])
    assert results[True] == pytest.approx(0.9 * 10.0)
    assert results[False] == pytest.approx(0.9 * 40.0)


def test_update_rejects_rewards_that_would_broadcast() -> None:
    agent = _dqn()
    with pytest.raises(ValueError, match="rewards"):
        agent.update(_batch([False] * 8, [False] * 8), np.zeros((8, 1), dtype=np.float32))


def test_update_reports_finite_loss_and_mean_q_and_counts_steps() -> None:
    agent = _dqn()
    before = _params(agent.online)
    info = agent.update(_batch([False] * 8, [False] * 8), np.ones(8, dtype=np.float32))
    assert set(info) == {"loss", "q_mean"}
    assert all(np.isfinite(v) for v in info.values())
    assert agent.last_td().shape == (8,) and agent.last_td().dtype == np.float32
    assert agent.steps == 1
    assert not _same(before, _params(agent.online))


def test_update_returns_the_td_errors_of_the_batch_before_the_step() -> None:
    agent = _dqn()
    batch, rewards = _batch([False, True] * 4, [False] * 8), np.ones(8, dtype=np.float32)
    with torch.no_grad():
        q = agent.online(torch.from_numpy(batch.obs)).gather(1, torch.from_numpy(batch.actions)[:, None])
        expected = (q.squeeze(1) - agent.td_targets(batch, rewards)).numpy()
    with pytest.raises(ValueError, match="no update"):
        agent.last_td()
    agent.update(batch, rewards)
    np.testing.assert_array_equal(agent.last_td(), expected)


# --- importance weights (prioritised replay) ------------------------------------------------


def _weighted_batches(n: int, seed: int = 5) -> list[tuple[ReplayBatch, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        batch = _batch(list(rng.random(32) < 0.1), list(rng.random(32) < 0.1), seed=seed + i)
        out.append((batch, (3 * rng.normal(size=32)).astype(np.float32)))
    return out


def test_all_ones_weights_give_bit_identical_updates_to_no_weights() -> None:
    plain, weighted = _dqn(), _dqn()
    for batch, rewards in _weighted_batches(30):
        a = plain.update(batch, rewards)
        b = weighted.update(batch, rewards, weights=np.ones(len(batch), dtype=np.float32))
        assert a["loss"] == b["loss"] and a["q_mean"] == b["q_mean"]
        np.testing.assert_array_equal(plain.last_td(), weighted.last_td())
    assert _same(_params(plain.online), _params(weighted.online))
    assert _same(_params(plain.target), _params(weighted.target))


def test_weighted_loss_is_the_mean_of_weights_times_elementwise_huber() -> None:
    agent = _dqn()
    (batch, rewards), *_ = _weighted_batches(1)
    weights = np.random.default_rng(0).random(len(batch)).astype(np.float32)
    info = agent.update(batch, rewards, weights=weights)
    td = np.abs(agent.last_td().astype(np.float64))
    huber = np.where(td < 1.0, 0.5 * td * td, td - 0.5)
    assert info["loss"] == pytest.approx(float((weights * huber).mean()), rel=1e-6)
    assert info["loss"] != pytest.approx(float(huber.mean()), rel=1e-3)


def test_a_zero_weight_removes_a_transition_from_the_gradient() -> None:
    # Whatever transition 3's target is, with weight 0 the step is the same.
    (batch, rewards), *_ = _weighted_batches(1)
    weights = np.ones(len(batch), dtype=np.float32)
    weights[3] = 0.0
    changed = rewards.copy()
    changed[3] += 100.0  # what transition 3 would pull toward, had it any weight
    a, b = _dqn(), _dqn()
    a.update(batch, rewards, weights=weights)
    b.update(batch, changed, weights=weights)
    assert _same(_params(a.online), _params(b.online))


def test_update_rejects_weights_that_would_broadcast() -> None:
    with pytest.raises(ValueError, match="weights"):
        _dqn().update(
            _batch([False] * 8, [False] * 8), np.ones(8, np.float32), weights=np.ones((8, 1), np.float32)
        )


# --- target network updates ----------------------------------------------------------------


def test_target_starts_as_a_copy_of_the_online_network() -> None:
    agent = _dqn()
    assert _same(_params(agent.online), _params(agent.target))
    assert all(not p.requires_grad for p in agent.target.parameters())


def test_hard_target_update_happens_exactly_every_interval() -> None:
    agent = _dqn(dataclasses.replace(SMALL, target_update_interval=3, tau=1.0))
    batch, rewards = _batch([False] * 8, [False] * 8), np.ones(8, dtype=np.float32)
    last_copy = _params(agent.target)
    for step in range(1, 10):
        agent.update(batch, rewards)
        if step % 3 == 0:
            assert _same(_params(agent.target), _params(agent.online)), step
            last_copy = _params(agent.target)
        else:
            assert _same(_params(agent.target), last_copy), step
            assert not _same(_params(agent.target), _params(agent.online)), step


def test_polyak_update_moves_the_target_partially_toward_the_online_network() -> None:
    tau = 0.25
    agent = _dqn(dataclasses.replace(SMALL, target_update_interval=2, tau=tau))
    batch, rewards = _batch([False] * 8, [False] * 8), np.ones(8, dtype=np.float32)
    agent.update(batch, rewards)
    old_target = _params(agent.target)
    agent.update(batch, rewards)  # second step: the interval is reached
    online, target = _params(agent.online), _params(agent.target)
    for t_old, o, t in zip(old_target, online, target, strict=True):
        torch.testing.assert_close(t, (1 - tau) * t_old + tau * o)
    assert not _same(target, online)
    assert not _same(target, old_target)


# --- exploration schedule --------------------------------------------------------------------


def test_linear_epsilon_runs_from_start_to_end_then_stays_flat() -> None:
    config = DQNConfig(epsilon_start=1.0, epsilon_end=0.05, exploration_fraction=0.4)
    total = 1_000
    assert linear_epsilon(0, total, config) == pytest.approx(1.0)
    assert linear_epsilon(200, total, config) == pytest.approx(0.525)
    assert linear_epsilon(400, total, config) == pytest.approx(0.05)
    assert linear_epsilon(999, total, config) == pytest.approx(0.05)
    assert linear_epsilon(5_000, total, config) == pytest.approx(0.05)
    values = [linear_epsilon(s, total, config) for s in range(0, 401, 50)]
    assert all(a > b for a, b in zip(values, values[1:], strict=False))


def test_linear_epsilon_without_a_decay_phase_is_the_end_value() -> None:
    config = DQNConfig(epsilon_start=1.0, epsilon_end=0.1, exploration_fraction=0.0)
    assert linear_epsilon(0, 1_000, config) == pytest.approx(0.1)


# --- acting ---------------------------------------------------------------------------------


def test_greedy_acting_equals_the_argmax_of_the_torch_network() -> None:
    agent = _dqn(DQNConfig())  # the default network the training loop uses
    obs = np.random.default_rng(0).random((256, OBS_DIM), dtype=np.float32)
    with torch.no_grad():
        expected = agent.online(torch.from_numpy(obs)).argmax(dim=1).numpy()
    actions = agent.act(obs, epsilon=0.0, rng=np.random.default_rng(1))
    assert actions.dtype == np.int64
    np.testing.assert_array_equal(actions, expected)
    np.testing.assert_array_equal(agent.greedy(obs), expected)
    with torch.no_grad():
        np.testing.assert_allclose(
            agent.q_values_numpy(obs), agent.online(torch.from_numpy(obs)).numpy(), rtol=1e-5, atol=1e-6
        )


def test_greedy_acting_follows_the_online_network_after_updates() -> None:
    agent = _dqn()
    obs = np.random.default_rng(0).random((64, OBS_DIM), dtype=np.float32)
    for seed in range(5):
        agent.update(_batch([False] * 8, [False] * 8, seed=seed), np.full(8, 3.0, dtype=np.float32))
    with torch.no_grad():
        expected_q = agent.online(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(agent.q_values_numpy(obs), expected_q, rtol=1e-5, atol=1e-6)


def test_greedy_ties_go_to_the_first_action() -> None:
    agent = _dqn()
    _set_constant_output(agent.online, [1.0, 3.0, 3.0, 3.0])
    obs = np.random.default_rng(0).random((16, OBS_DIM), dtype=np.float32)
    np.testing.assert_array_equal(agent.greedy(obs), np.ones(16, dtype=np.int64))


def test_acting_is_reproducible_for_the_same_rng_seed() -> None:
    agent = _dqn()
    obs = np.random.default_rng(0).random((500, OBS_DIM), dtype=np.float32)
    a = agent.act(obs, 0.5, np.random.default_rng(3))
    b = agent.act(obs, 0.5, np.random.default_rng(3))
    c = agent.act(obs, 0.5, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_exploration_rate_and_random_actions_follow_epsilon() -> None:
    agent = _dqn()
    _set_constant_output(agent.online, [0.0, 0.0, 9.0, 0.0])  # greedy action is 2
    obs = np.zeros((20_000, OBS_DIM), dtype=np.float32)
    rng = np.random.default_rng(5)

    uniform = agent.act(obs, 1.0, rng)
    counts = np.bincount(uniform, minlength=N_ACTIONS)
    assert counts.shape == (N_ACTIONS,)  # no action outside the range
    np.testing.assert_allclose(counts / len(obs), 0.25, atol=0.02)

    mixed = agent.act(obs, 0.2, rng)
    # A random row picks the greedy action a quarter of the time.
    assert np.mean(mixed != 2) == pytest.approx(0.2 * 0.75, abs=0.015)
    np.testing.assert_array_equal(agent.act(obs, 0.0, rng), np.full(len(obs), 2))


# --- checkpoints -----------------------------------------------------------------------------


def test_state_dict_round_trip_restores_identical_outputs_and_training() -> None:
    config = dataclasses.replace(SMALL, target_update_interval=3)
    agent = _dqn(config, seed=0)
    rewards = np.ones(8, dtype=np.float32)
    for seed in range(4):
        agent.update(_batch([False] * 8, [False] * 8, seed=seed), rewards)

    file = io.BytesIO()
    torch.save(agent.state_dict(), file)
    file.seek(0)
    restored = _dqn(config, seed=123)  # different initial weights
    restored.load_state_dict(torch.load(file, weights_only=True))

    obs = np.random.default_rng(9).random((32, OBS_DIM), dtype=np.float32)
    x = torch.from_numpy(obs)
    assert restored.steps == agent.steps == 4
    with torch.no_grad():
        assert torch.equal(restored.online(x), agent.online(x))
        assert torch.equal(restored.target(x), agent.target(x))
    np.testing.assert_array_equal(restored.q_values_numpy(obs), agent.q_values_numpy(obs))

    # Adam's moments came along: the next steps (including a target update) match exactly.
    for seed in (10, 11):
        batch = _batch([False] * 8, [False] * 8, seed=seed)
        assert restored.update(batch, rewards) == agent.update(batch, rewards)
    with torch.no_grad():
        assert torch.equal(restored.online(x), agent.online(x))
        assert torch.equal(restored.target(x), agent.target(x))
