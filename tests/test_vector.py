"""DeliveryVectorEnv is step for step identical to N single envs seeded alike."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv
from hypothesis import given, settings
from hypothesis import strategies as st

from prefmorl_cli.envs import DeliveryVectorEnv, EfficientDelivery
from prefmorl_cli.envs.delivery import draw_spawn


def mixed_policy(info: dict, rng: np.random.Generator) -> int:
    """Mostly heading for the delivery (or home when the battery runs low), a fifth random.

    Random play alone rarely delivers, boosts or lives to the time limit; this policy does all three,
    so the comparison covers every branch of the step.
    """
    if rng.random() < 0.2:
        return int(rng.integers(4))
    (r, c), battery = info["uav"], info["battery"]
    goal = (0, 0) if battery <= r + c + 5 else info["target"]
    if goal[0] != r:
        return 2 if goal[0] > r else 0
    if goal[1] != c:
        return 1 if goal[1] > c else 3
    return int(rng.integers(4))


def single_info(vinfo: dict, i: int) -> dict:
    return {
        "uav": tuple(int(x) for x in vinfo["uav"][i]),
        "target": tuple(int(x) for x in vinfo["target"][i]),
        "accel": tuple(int(x) for x in vinfo["accel"][i]) if vinfo["_accel"][i] else None,
        "battery": int(vinfo["battery"][i]),
        "boost_left": int(vinfo["boost_left"][i]),
        "t": int(vinfo["t"][i]),
        "objectives": vinfo["objectives"][i].tolist(),
        "crashed": bool(vinfo["crashed"][i]),
    }


def as_plain(info: dict) -> dict:
    return {**info, "objectives": info["objectives"].tolist()}


def side_by_side(
    mode: AutoresetMode, n: int, steps: int, seed: int, policy, constants: dict | None = None
) -> dict[str, int]:
    """Step a batched env and n single envs alike, asserting equal outputs; counts of what happened."""
    constants = constants or {}
    venv = DeliveryVectorEnv(n, autoreset_mode=mode, **constants)
    envs = [EfficientDelivery(**constants) for _ in range(n)]
    vobs, vinfo = venv.reset(seed=seed)
    infos = []
    for i, env in enumerate(envs):
        obs, info = env.reset(seed=seed + i)
        assert np.array_equal(obs, vobs[i]) and as_plain(info) == single_info(vinfo, i)
        infos.append(info)
    rng = np.random.default_rng(0)
    pending_reset = [False] * n
    seen = {"crash": 0, "truncation": 0, "delivery": 0, "pickup": 0, "boosted": 0, "charge": 0}
    for _ in range(steps):
        actions = np.array([policy(info, rng) for info in infos])
        vobs, vreward, vterm, vtrunc, vinfo = venv.step(actions)
        for i, env in enumerate(envs):
            if pending_reset[i]:  # NEXT_STEP: this step only resets
                obs, info = env.reset()
                reward, term, trunc = np.zeros(3, dtype=np.float32), False, False
                pending_reset[i] = False
            else:
                seen["boosted"] += env.boost_left > 0
                obs, reward, term, trunc, info = env.step(int(actions[i]))
                seen["crash"] += term
                seen["truncation"] += trunc
                seen["delivery"] += int(reward[0])
                seen["charge"] += int(reward[1])
                seen["pickup"] += int(reward[2])
                if term or trunc:
                    if mode == AutoresetMode.SAME_STEP:
                        assert np.array_equal(vinfo["final_obs"][i], obs)
                        assert single_info(vinfo["final_info"], i) == as_plain(info)
                        obs, info = env.reset()
                        info["objectives"] = np.zeros(3, dtype=np.float32)
                    else:
                        pending_reset[i] = True
            assert np.array_equal(obs, vobs[i])
            assert np.array_equal(reward, vreward[i])
            assert (term, trunc) == (bool(vterm[i]), bool(vtrunc[i]))
            assert as_plain(info) == single_info(vinfo, i)
            infos[i] = info
    return seen


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_matches_single_envs_step_for_step(mode):
    seen = side_by_side(mode, n=48, steps=1500, seed=123, policy=mixed_policy)
    # The comparison is only as good as what it exercised.
    assert all(count >= 20 for count in seen.values()), seen


def test_vector_env_is_a_gymnasium_vector_env_with_batched_spaces():
    venv = DeliveryVectorEnv(5)
    assert isinstance(venv, VectorEnv)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (5, 10) and obs.dtype == np.float32 and obs.flags["C_CONTIGUOUS"]
    assert venv.single_observation_space.contains(obs[0]) and venv.observation_space.contains(obs)
    assert venv.action_space.shape == (5,) and venv.single_action_space.n == 4
    _, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
    assert reward.shape == (5, 3) and terminated.dtype == bool and truncated.dtype == bool
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP


def test_vector_env_returns_fresh_arrays_on_every_call():
    venv = DeliveryVectorEnv(3)
    obs1, info1 = venv.reset(seed=0)
    obs2, _, _, _, info2 = venv.step(np.zeros(3, dtype=np.int64))
    obs3, _, _, _, info3 = venv.step(np.zeros(3, dtype=np.int64))
    assert obs2 is not obs3 and info2 is not info3
    assert not np.shares_memory(info2["battery"], info3["battery"])
    obs2[:] = -1.0  # a caller scribbling on a returned array must not change the env
    assert venv.step(np.zeros(3, dtype=np.int64))[0].min() >= 0.0


def test_vector_env_rejects_bad_actions_and_sizes():
    venv = DeliveryVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        venv.step(np.array([0, 4]))
    with pytest.raises(ValueError, match="num_envs"):
        DeliveryVectorEnv(0)
    with pytest.raises(ValueError, match="seeds"):
        venv.reset(seed=[1, 2, 3])


@settings(max_examples=40, deadline=None)
@given(
    uavs=st.lists(st.integers(0, 99), min_size=9, max_size=40),
    seed=st.integers(0, 2**31 - 1),
)
def test_batched_spawn_draws_the_same_cells_as_the_scalar_spawn(uavs, seed):
    n = len(uavs)  # more than 8 at once: the table path
    venv = DeliveryVectorEnv(n)
    venv.reset(seed=seed)
    venv.cell[:] = uavs
    uniforms = venv._uniforms.copy()
    positions = venv._next_uniform.copy()
    venv._spawn(np.arange(n))
    for i, uav in enumerate(uavs):
        u_target, u_accel = uniforms[i, positions[i] : positions[i] + 2]
        assert (venv.target[i], venv.accel[i]) == draw_spawn(u_target, u_accel, 10, 0, uav)


def test_spawn_draws_are_uniform_over_the_allowed_cells():
    rng = np.random.default_rng(0)
    draws = np.array([draw_spawn(*rng.random(2), 10, 0, 45) for _ in range(49_000)])
    counts = np.bincount(draws[:, 0], minlength=100)
    assert counts[0] == 0 and counts[45] == 0
    allowed = np.delete(counts, [0, 45])
    assert allowed.min() > 400 and allowed.max() < 600  # expected 500 each
    assert np.all(draws[:, 0] != draws[:, 1]) and not np.isin(draws[:, 1], [0, 45]).any()


def test_ansi_and_rgb_render_show_the_sub_envs():
    venv = DeliveryVectorEnv(2, render_mode="ansi")
    venv.reset(seed=0)
    assert "battery=30/30" in venv.render()
    frames = DeliveryVectorEnv(2, render_mode="rgb_array")
    frames.reset(seed=0)
    images = frames.render()
    assert len(images) == 2 and images[0].dtype == np.uint8


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_state_dict_restores_the_steps_that_follow(mode: AutoresetMode) -> None:
    rng = np.random.default_rng(5)
    source = DeliveryVectorEnv(16, autoreset_mode=mode)
    source.reset(seed=11)
    for _ in range(250):  # far enough that spawn blocks have been refilled and episodes ended
        source.step(rng.integers(4, size=16))
    snapshot = source.state_dict()
    restored = DeliveryVectorEnv(16, autoreset_mode=mode)
    restored.reset(seed=999)  # a different stream, overwritten by the snapshot
    restored.load_state_dict(snapshot)
    for _ in range(400):
        actions = rng.integers(4, size=16)
        a, b = source.step(actions), restored.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        assert a[4].keys() == b[4].keys()
        for key in ("uav", "target", "accel", "battery", "t", "objectives", "crashed"):
            np.testing.assert_array_equal(a[4][key], b[4][key])


def test_state_dict_of_another_size_is_refused() -> None:
    snapshot = DeliveryVectorEnv(4).state_dict()
    with pytest.raises(ValueError, match="4 envs"):
        DeliveryVectorEnv(5).load_state_dict(snapshot)


def _towards(info: dict, rng: np.random.Generator) -> int:
    """Mostly straight at the accelerator or the delivery, so that boosts and deliveries happen."""
    if rng.random() < 0.3:
        return int(rng.integers(4))
    (r, c) = info["uav"]
    tr, tc = info["accel"] if info["accel"] is not None and rng.random() < 0.5 else info["target"]
    return 2 if tr > r else 0 if tr < r else 1 if tc > c else 3


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    "constants",
    [
        {"boost_speed": 3},
        {"boost_speed": 1},
        {"boost_speed": 4, "boost_steps": 0},
        {"size": 6, "station": (5, 5), "episode_length": 20, "battery_capacity": 7, "boost_steps": 3},
        {"size": 3, "station": (1, 1), "battery_capacity": 5},
        {"size": 7, "station": (3, 0), "boost_steps": 1, "boost_speed": 5},
    ],
)
def test_other_constants_match_single_envs_step_for_step(constants: dict, mode: AutoresetMode) -> None:
    seen = side_by_side(mode, n=12, steps=400, seed=7, policy=_towards, constants=constants)
    assert seen["delivery"] > 0 and seen["crash"] + seen["truncation"] > 0, seen
