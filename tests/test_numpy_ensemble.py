"""QEnsemble: the torch DQN's learner in NumPy for K members, checked against `DQN` itself."""

from __future__ import annotations

import dataclasses
import io
from typing import Any

import numpy as np
import pytest
import torch

from prefmorl_cli.agents.dqn import DQN
from prefmorl_cli.agents.numpy_ensemble import EnsembleBatch, QEnsemble
from prefmorl_cli.agents.replay_buffer import ReplayBatch
from prefmorl_cli.config import DQNConfig

OBS_DIM = 10
N_ACTIONS = 4
BATCH = 128
BASE = DQNConfig(hidden=(64, 64), target_update_interval=20)


def _agent(config: DQNConfig, seed: int) -> DQN:
    torch.manual_seed(seed)
    return DQN(OBS_DIM, N_ACTIONS, config)


def _batches(seed: int, n: int, lead: tuple[int, ...]) -> list[dict[str, np.ndarray]]:
    """Random transitions with leading dims `lead`; rewards large enough for Huber's linear part."""
    rng = np.random.default_rng(seed)
    return [
        {
            "obs": rng.random((*lead, OBS_DIM), dtype=np.float32),
            "actions": rng.integers(0, N_ACTIONS, size=lead),
            "rewards": (3 * rng.normal(size=lead)).astype(np.float32),
            "next_obs": rng.random((*lead, OBS_DIM), dtype=np.float32),
            "terminated": rng.random(lead) < 0.1,
            "truncated": rng.random(lead) < 0.1,
        }
        for _ in range(n)
    ]


def _torch_update(agent: DQN, batch: dict[str, np.ndarray]) -> dict[str, float]:
    objectives = np.zeros((len(batch["actions"]), 3), dtype=np.float32)
    replay = ReplayBatch(
        batch["obs"], batch["actions"], objectives, batch["next_obs"], batch["terminated"], batch["truncated"]
    )
    return agent.update(replay, batch["rewards"])


def _member(batch: dict[str, np.ndarray], k: int) -> dict[str, np.ndarray]:
    return {name: value[k : k + 1] for name, value in batch.items()}


def _update(ensemble: QEnsemble, batch: dict[str, np.ndarray], **extra: np.ndarray) -> None:
    ensemble.update(EnsembleBatch(**batch, **extra))


def _trained_pair(
    config: DQNConfig, updates: int = 60, max_grad_norm: float | None = None
) -> tuple[DQN, QEnsemble]:
    """A torch agent and a one-member ensemble from the same seed, trained on the same batches."""
    agent = _agent(config, 0)
    ensemble_config = (
        config if max_grad_norm is None else dataclasses.replace(config, max_grad_norm=max_grad_norm)
    )
    ensemble = QEnsemble.from_agents([_agent(ensemble_config, 0)])
    for batch in _batches(1, updates, (BATCH,)):
        info = _torch_update(agent, batch)
        _update(ensemble, {name: value[None] for name, value in batch.items()})
    if max_grad_norm is None:
        assert ensemble.last_losses()[0] == pytest.approx(info["loss"], rel=1e-4)
        assert ensemble.last_q_means()[0] == pytest.approx(info["q_mean"], rel=1e-4, abs=1e-6)
    return agent, ensemble


def _max_difference(agent: DQN, ensemble: QEnsemble) -> float:
    state = ensemble.member_state_dict(0)
    return max(
        float((tensor - state[net][key]).abs().max())
        for net in ("online", "target")
        for key, tensor in getattr(agent, net).state_dict().items()
    )


def _assert_states_equal(a: Any, b: Any) -> None:
    """Bit-for-bit equality of nested state dicts (tensors compared with torch.equal, dtype included)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b)
        for key in a:
            _assert_states_equal(a[key], b[key])
    else:
        assert a == b


# --- one member against torch ----------------------------------------------------------------

CONFIGS = {
    "hard-target-copies": BASE,
    "polyak-low-tau": dataclasses.replace(BASE, tau=0.3),
    "polyak-high-tau": dataclasses.replace(BASE, tau=0.7),
    "max-bootstrap": dataclasses.replace(BASE, double_dqn=False),
    "clipped-gradients": dataclasses.replace(BASE, max_grad_norm=0.01),
    "bootstrap-on-truncation": dataclasses.replace(BASE, hidden=(32,), bootstrap_on_truncation=True),
}


@pytest.mark.parametrize("config", CONFIGS.values(), ids=CONFIGS.keys())
def test_one_member_matches_the_torch_dqn_after_60_updates(config: DQNConfig) -> None:
    # Observed max abs difference of any online or target parameter: 5e-8 to 9e-8 (float32
    # summation order of BLAS against torch); the tolerance is ~20x that.
    agent, ensemble = _trained_pair(config)
    state = ensemble.member_state_dict(0)
    assert state["steps"] == agent.steps == 60
    for net in ("online", "target"):
        for key, tensor in getattr(agent, net).state_dict().items():
            np.testing.assert_allclose(
                state[net][key].numpy(), tensor.numpy(), rtol=1e-4, atol=1e-6, err_msg=key
            )
    torch_adam = agent.optimizer.state_dict()["state"]
    for index, moments in state["optimizer"]["state"].items():
        assert float(moments["step"]) == float(torch_adam[index]["step"]) == 60
        np.testing.assert_allclose(moments["exp_avg"], torch_adam[index]["exp_avg"], rtol=1e-3, atol=1e-8)


def test_the_torch_comparison_would_notice_unclipped_gradients() -> None:
    # Guards the clipped case above: with clipping switched off in the ensemble only, the same
    # comparison fails by far more than its tolerance, so clipping really is exercised.
    config = CONFIGS["clipped-gradients"]
    agent, ensemble = _trained_pair(config, max_grad_norm=1e9)
    assert _max_difference(agent, ensemble) > 1e-4


def test_the_torch_comparison_would_notice_a_missed_target_update() -> None:
    agent, ensemble = _trained_pair(dataclasses.replace(BASE, target_update_interval=61))
    moved, _ = _trained_pair(BASE)
    assert _max_difference(moved, ensemble) > 1e-3
    assert _max_difference(agent, ensemble) < 1e-6


# --- members together against members alone --------------------------------------------------

BIT_CASES = {
    "default-sizes": (BASE, BATCH),
    "odd-sizes-clipped-polyak": (
        DQNConfig(hidden=(33, 17), target_update_interval=7, tau=0.4, max_grad_norm=0.5),
        37,
    ),
    "wide-clipped": (DQNConfig(hidden=(128, 128), target_update_interval=7, max_grad_norm=0.5), 37),
}


@pytest.mark.parametrize(("config", "batch_size"), BIT_CASES.values(), ids=BIT_CASES.keys())
def test_members_updated_together_are_bit_identical_to_members_updated_alone(
    config: DQNConfig, batch_size: int
) -> None:
    members = 4
    together = QEnsemble.from_agents([_agent(config, seed) for seed in range(members)])
    alone = [QEnsemble.from_agents([_agent(config, seed)]) for seed in range(members)]
    for batch in _batches(2, 25, (members, batch_size)):
        _update(together, batch)
        for k, solo in enumerate(alone):
            _update(solo, _member(batch, k))
    for k, solo in enumerate(alone):
        _assert_states_equal(together.member_state_dict(k), solo.member_state_dict(0))
    # The members did learn different things, so the comparison above is not vacuous.
    first, second = (together.member_state_dict(k)["online"]["net.0.weight"] for k in (0, 1))
    assert not torch.equal(first, second)


# --- acting ----------------------------------------------------------------------------------


@pytest.mark.parametrize("epsilon", [0.0, 0.3, 1.0])
def test_act_draws_the_same_actions_and_random_numbers_as_dqn_act(epsilon: float) -> None:
    members = 3
    agents = [_agent(BASE, seed) for seed in range(members)]
    ensemble = QEnsemble.from_agents(agents)
    obs = np.random.default_rng(0).random((members, 200, OBS_DIM), dtype=np.float32)
    ours = [np.random.default_rng(10 + k) for k in range(members)]
    theirs = [np.random.default_rng(10 + k) for k in range(members)]
    for _ in range(3):
        actions = ensemble.act(obs, epsilon, ours)
        assert actions.dtype == np.int64 and actions.shape == (members, 200)
        for k, agent in enumerate(agents):
            np.testing.assert_array_equal(actions[k], agent.act(obs[k], epsilon, theirs[k]))
    for mine, reference in zip(ours, theirs, strict=True):
        assert mine.random() == reference.random()


def test_greedy_equals_the_torch_argmax_and_ties_go_to_the_first_action() -> None:
    agents = [_agent(BASE, seed) for seed in range(2)]
    ensemble = QEnsemble.from_agents(agents)
    obs = np.random.default_rng(3).random((2, 256, OBS_DIM), dtype=np.float32)
    for k, agent in enumerate(agents):
        with torch.no_grad():
            expected = agent.online(torch.from_numpy(obs[k])).numpy()
        np.testing.assert_allclose(ensemble.q_values(obs)[k], expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(ensemble.greedy(obs)[k], expected.argmax(axis=1))
    state = agents[1].state_dict()
    state["online"]["net.4.weight"].zero_()
    state["online"]["net.4.bias"].copy_(torch.tensor([1.0, 3.0, 3.0, 3.0]))
    ensemble.load_member_state_dict(1, state)
    np.testing.assert_array_equal(ensemble.greedy(obs)[1], np.ones(256, dtype=np.int64))


# --- checkpoints -----------------------------------------------------------------------------


def test_a_fresh_ensemble_exports_exactly_the_agents_state_dicts() -> None:
    agents = [_agent(BASE, seed) for seed in range(2)]
    ensemble = QEnsemble.from_agents(agents)
    for k, agent in enumerate(agents):
        exported = ensemble.member_state_dict(k)
        _assert_states_equal(exported, agent.state_dict())
        assert exported["online"]._metadata == agent.online.state_dict()._metadata


def test_member_state_dict_round_trips_a_trained_dqn_bit_for_bit() -> None:
    config = dataclasses.replace(BASE, target_update_interval=3)
    agent = _agent(config, 0)
    for batch in _batches(4, 5, (BATCH,)):
        _torch_update(agent, batch)
    ensemble = QEnsemble.from_agents([_agent(config, 1), _agent(config, 2)])
    ensemble.load_member_state_dict(1, agent.state_dict())
    _assert_states_equal(ensemble.member_state_dict(1), agent.state_dict())
    as_numpy = {
        "online": {key: t.numpy() for key, t in agent.online.state_dict().items()},
        "target": {key: t.numpy() for key, t in agent.target.state_dict().items()},
        "optimizer": agent.optimizer.state_dict(),
        "steps": agent.steps,
    }
    ensemble.load_member_state_dict(0, as_numpy)
    _assert_states_equal(ensemble.member_state_dict(0), agent.state_dict())


def test_member_state_dict_loads_into_dqn_reproducing_greedy_actions_and_training() -> None:
    config = dataclasses.replace(BASE, target_update_interval=4)
    ensemble = QEnsemble.from_agents([_agent(config, seed) for seed in range(3)])
    for batch in _batches(5, 6, (3, BATCH)):
        _update(ensemble, batch)
    file = io.BytesIO()
    torch.save(ensemble.member_state_dict(2), file)
    file.seek(0)
    restored = _agent(config, 99)
    restored.load_state_dict(torch.load(file, weights_only=True))

    obs = np.random.default_rng(6).random((3, 512, OBS_DIM), dtype=np.float32)
    assert restored.steps == 6
    np.testing.assert_array_equal(restored.greedy(obs[2]), ensemble.greedy(obs)[2])
    # Adam's moments and the step counter came along: the next steps (one with a target copy)
    # keep torch and the ensemble together.
    for batch in _batches(7, 2, (3, BATCH)):
        _update(ensemble, batch)
        _torch_update(restored, {name: value[2] for name, value in batch.items()})
    state = ensemble.member_state_dict(2)
    for net in ("online", "target"):
        for key, tensor in getattr(restored, net).state_dict().items():
            np.testing.assert_allclose(state[net][key].numpy(), tensor.numpy(), rtol=1e-4, atol=1e-6)


def test_a_rejected_state_leaves_the_member_unchanged() -> None:
    ensemble = QEnsemble.from_agents([_agent(BASE, 0)])
    before = ensemble.member_state_dict(0)
    bad = _agent(BASE, 1).state_dict()
    bad["target"]["net.2.weight"] = torch.zeros(3, 3)
    with pytest.raises(ValueError, match="target"):
        ensemble.load_member_state_dict(0, bad)
    _assert_states_equal(ensemble.member_state_dict(0), before)


def test_a_state_with_other_adam_settings_is_refused() -> None:
    ensemble = QEnsemble.from_agents([_agent(BASE, 0)])
    other = _agent(dataclasses.replace(BASE, learning_rate=1e-2), 0).state_dict()
    with pytest.raises(ValueError, match="lr"):
        ensemble.load_member_state_dict(0, other)


# --- input errors ----------------------------------------------------------------------------


def _good_batch() -> dict[str, np.ndarray]:
    return _batches(0, 1, (2, 8))[0]


BAD_UPDATES = {
    "obs-missing-member-axis": ("obs", lambda b: b["obs"][0], "obs: expected shape"),
    "obs-wrong-width": ("obs", lambda b: b["obs"][..., :5], "obs: expected shape"),
    "next-obs-other-batch": ("next_obs", lambda b: b["next_obs"][:, :4], "next_obs: expected shape"),
    "obs-strings": ("obs", lambda b: b["obs"].astype(str), "obs: expected real numbers"),
    "actions-float": ("actions", lambda b: b["actions"].astype(np.float32), "actions: expected integer"),
    "actions-out-of-range": ("actions", lambda b: b["actions"] + N_ACTIONS, r"actions: expected values in"),
    "actions-negative": ("actions", lambda b: b["actions"] - N_ACTIONS, r"actions: expected values in"),
    "rewards-would-broadcast": ("rewards", lambda b: b["rewards"][..., None], "rewards: expected shape"),
    "terminated-int": ("terminated", lambda b: b["terminated"].astype(np.int64), "terminated: expected bool"),
    "truncated-transposed": ("truncated", lambda b: b["truncated"].T, "truncated: expected shape"),
}


@pytest.mark.parametrize(("field", "corrupt", "message"), BAD_UPDATES.values(), ids=BAD_UPDATES.keys())
def test_update_rejects_bad_shapes_and_dtypes_with_a_clear_value_error(
    field: str, corrupt: Any, message: str
) -> None:
    ensemble = QEnsemble.from_agents([_agent(SMALL_CONFIG, seed) for seed in range(2)])
    batch = _good_batch()
    batch[field] = corrupt(batch)
    with pytest.raises(ValueError, match=message):
        _update(ensemble, batch)
    assert list(ensemble.steps) == [0, 0]


SMALL_CONFIG = DQNConfig(hidden=(8,))


def test_acting_and_construction_reject_bad_inputs_with_clear_value_errors() -> None:
    ensemble = QEnsemble.from_agents([_agent(SMALL_CONFIG, seed) for seed in range(2)])
    obs = np.zeros((2, 5, OBS_DIM), dtype=np.float32)
    with pytest.raises(ValueError, match="obs: expected shape"):
        ensemble.greedy(obs[0])
    with pytest.raises(ValueError, match="rngs: expected 2 generators"):
        ensemble.act(obs, 0.1, [np.random.default_rng(0)])
    with pytest.raises(ValueError, match="member must be in"):
        ensemble.member_state_dict(2)
    with pytest.raises(ValueError, match="at least one agent"):
        QEnsemble.from_agents([])
    with pytest.raises(ValueError, match="agent 1 differs"):
        QEnsemble.from_agents([_agent(SMALL_CONFIG, 0), _agent(BASE, 0)])
    with pytest.raises(ValueError, match="no update"):
        ensemble.last_losses()


def test_per_transition_discounts_match_the_torch_dqn_and_replace_gamma() -> None:
    """n-step targets pass gamma ** m per transition; both learners must use it the same way."""
    agent, ensemble, plain = _agent(BASE, 0), QEnsemble.from_agents([_agent(BASE, 0)]), _agent(BASE, 0)
    rng = np.random.default_rng(3)
    for batch in _batches(1, 60, (BATCH,)):
        discounts = (BASE.gamma ** rng.integers(1, 4, size=BATCH)).astype(np.float32)
        replay = ReplayBatch(batch["obs"], batch["actions"], np.zeros((BATCH, 3), np.float32),
                             batch["next_obs"], batch["terminated"], batch["truncated"])  # fmt: skip
        agent.update(replay, batch["rewards"], discounts=discounts)
        plain.update(replay, batch["rewards"])
        _update(ensemble, {name: value[None] for name, value in batch.items()}, discounts=discounts[None])
    assert _max_difference(agent, ensemble) < 2e-6
    pairs = zip(agent.online.parameters(), plain.online.parameters(), strict=True)
    assert max(float((a - b).detach().abs().max()) for a, b in pairs) > 1e-3


# --- importance weights (prioritised replay) --------------------------------------------------


def test_all_ones_sample_weights_give_bit_identical_updates_to_no_weights() -> None:
    config, batch_size = BIT_CASES["odd-sizes-clipped-polyak"]
    plain = QEnsemble.from_agents([_agent(config, seed) for seed in range(2)])
    weighted = QEnsemble.from_agents([_agent(config, seed) for seed in range(2)])
    ones = np.ones((2, batch_size), dtype=np.float32)
    for batch in _batches(2, 25, (2, batch_size)):
        _update(plain, batch)
        _update(weighted, batch, sample_weights=ones)
        np.testing.assert_array_equal(plain.last_td(), weighted.last_td())
        np.testing.assert_array_equal(plain.last_losses(), weighted.last_losses())
    for k in range(2):
        _assert_states_equal(plain.member_state_dict(k), weighted.member_state_dict(k))


def test_weighted_updates_match_the_torch_dqn_and_change_the_step() -> None:
    """Prioritised replay weights each sample's loss; both learners must weight it the same way."""
    agent, ensemble, plain = _agent(BASE, 0), QEnsemble.from_agents([_agent(BASE, 0)]), _agent(BASE, 0)
    rng = np.random.default_rng(4)
    for batch in _batches(1, 60, (BATCH,)):
        weights = rng.uniform(0.05, 1.0, size=BATCH).astype(np.float32)
        replay = ReplayBatch(batch["obs"], batch["actions"], np.zeros((BATCH, 3), np.float32),
                             batch["next_obs"], batch["terminated"], batch["truncated"])  # fmt: skip
        info = agent.update(replay, batch["rewards"], weights=weights)
        plain.update(replay, batch["rewards"])
        _update(ensemble, {name: value[None] for name, value in batch.items()}, sample_weights=weights[None])
        np.testing.assert_allclose(ensemble.last_td()[0], agent.last_td(), rtol=1e-5, atol=1e-5)
    assert ensemble.last_losses()[0] == pytest.approx(info["loss"], rel=1e-5)
    state = ensemble.member_state_dict(0)
    for net in ("online", "target"):
        for key, tensor in getattr(agent, net).state_dict().items():
            np.testing.assert_allclose(
                state[net][key].numpy(), tensor.numpy(), rtol=1e-5, atol=2e-6, err_msg=key
            )
    pairs = zip(agent.online.parameters(), plain.online.parameters(), strict=True)
    assert max(float((a - b).detach().abs().max()) for a, b in pairs) > 1e-3


def test_last_td_is_each_members_q_minus_target_before_the_step() -> None:
    agents = [_agent(BASE, seed) for seed in range(2)]
    ensemble = QEnsemble.from_agents(agents)
    batch = _batches(3, 1, (2, 16))[0]
    _update(ensemble, batch)
    for k, agent in enumerate(agents):
        _torch_update(agent, {name: value[k] for name, value in batch.items()})
        np.testing.assert_allclose(ensemble.last_td()[k], agent.last_td(), rtol=1e-5, atol=1e-6)


def test_update_rejects_sample_weights_that_would_broadcast() -> None:
    ensemble = QEnsemble.from_agents([_agent(SMALL_CONFIG, seed) for seed in range(2)])
    batch = _good_batch()
    with pytest.raises(ValueError, match="sample_weights: expected shape"):
        _update(ensemble, batch, sample_weights=np.ones((2, 8, 1), np.float32))
    assert list(ensemble.steps) == [0, 0]
