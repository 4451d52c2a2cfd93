"""Every rule of the Efficient Delivery card, each set up and checked on the single env."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prefmorl_cli.envs import EfficientDelivery
from prefmorl_cli.envs.delivery import ACCELERATION, CHARGING, DELIVERY

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
FAR = (9, 9)  # a corner far from everything the tests place


def placed(
    uav=(5, 5), target=FAR, accel=(9, 0), battery=30, boost_left=0, t=0, **constants
) -> EfficientDelivery:
    """A reset env with its state overwritten, so that one rule can be set up exactly."""
    env = EfficientDelivery(**constants)
    env.reset(seed=0)
    env.uav, env.target, env.accel = uav, target, accel
    env.battery, env.boost_left, env.t = battery, boost_left, t
    return env


def test_reset_starts_at_the_station_with_full_battery_and_no_boost():
    env = EfficientDelivery()
    obs, info = env.reset(seed=3)
    assert info["uav"] == (0, 0) and info["battery"] == 30 and info["boost_left"] == 0 and info["t"] == 0
    assert info["target"] != (0, 0)
    assert info["accel"] not in (None, (0, 0), info["target"])
    assert np.array_equal(info["objectives"], np.zeros(3))
    assert obs[7] == 1.0 and obs[8] == 0.0 and obs[9] == 1.0 and obs[4] == 1.0


def test_move_into_the_border_stays_put_and_still_costs_battery():
    env = placed(uav=(0, 5))
    _, reward, terminated, truncated, info = env.step(UP)
    assert info["uav"] == (0, 5)
    assert info["battery"] == 29
    assert not reward.any() and not terminated and not truncated


@pytest.mark.parametrize("action, expected", [(UP, (4, 5)), (RIGHT, (5, 6)), (DOWN, (6, 5)), (LEFT, (5, 4))])
def test_each_action_moves_one_cell_in_its_direction(action, expected):
    env = placed()
    env.step(action)
    assert env.uav == expected


def test_every_step_costs_one_battery_unit_whatever_the_speed():
    env = placed(battery=20, boost_left=3)
    env.step(DOWN)
    assert env.battery == 19 and env.uav == (7, 5)  # boosted: two cells, one unit
    env.boost_left = 0
    env.step(DOWN)
    assert env.battery == 18 and env.uav == (8, 5)


def test_empty_battery_off_station_crashes_and_terminates_without_reward():
    env = placed(battery=1)
    obs, reward, terminated, truncated, info = env.step(RIGHT)
    assert terminated and not truncated
    assert info["crashed"] and info["battery"] == 0
    assert not reward.any()


def test_last_battery_unit_landing_on_the_station_refills_instead_of_crashing():
    env = placed(uav=(0, 1), battery=1)
    _, reward, terminated, _, info = env.step(LEFT)
    assert not terminated and not info["crashed"]
    assert info["battery"] == 30
    assert reward[CHARGING] == 1.0


def test_staying_on_the_station_refills_but_earns_no_charging_reward():
    env = placed(uav=(0, 0), battery=30)
    _, reward, _, _, info = env.step(UP)  # blocked by the border: the UAV stays on the station
    assert info["uav"] == (0, 0) and info["battery"] == 30
    assert reward[CHARGING] == 0.0


def test_shuttling_onto_the_station_earns_charging_on_every_arrival():
    env = placed(uav=(0, 1), battery=10)
    rewards = [env.step(a)[1][CHARGING] for a in (LEFT, RIGHT, LEFT, RIGHT, LEFT)]
    assert rewards == [1.0, 0.0, 1.0, 0.0, 1.0]


def test_passing_over_the_station_mid_boost_does_not_charge():
    env = placed(uav=(1, 0), battery=5, boost_left=2, station=(2, 0))
    _, reward, _, _, info = env.step(DOWN)  # boosted: over the station at (2, 0), ends on (3, 0)
    assert info["uav"] == (3, 0) and info["battery"] == 4 and reward[CHARGING] == 0.0


def test_delivery_scores_and_respawns_delivery_and_accelerator():
    env = placed(uav=(5, 5), target=(5, 6), accel=(2, 2))
    _, reward, _, _, info = env.step(RIGHT)
    assert reward[DELIVERY] == 1.0
    assert info["uav"] == (5, 6)
    assert info["target"] not in ((5, 6), (0, 0))
    assert info["accel"] is not None and info["accel"] not in ((5, 6), (0, 0), info["target"])


def test_respawns_always_land_on_valid_distinct_cells():
    env = EfficientDelivery()
    targets = set()
    for seed in range(300):
        env.reset(seed=seed)
        env.target = (env.uav[0], env.uav[1] + 1)
        _, reward, _, _, info = env.step(RIGHT)
        assert reward[DELIVERY] == 1.0
        forbidden = {(0, 0), info["uav"]}
        assert info["target"] not in forbidden
        assert info["accel"] not in forbidden | {info["target"]}
        targets.add(info["target"])
    assert len(targets) > 60  # uniform over 98 cells: 300 draws reach most of them


def test_a_delivery_made_in_the_crash_step_still_counts():
    env = placed(uav=(5, 5), target=(5, 6), battery=1)
    _, reward, terminated, _, info = env.step(RIGHT)
    assert terminated and info["crashed"]
    assert reward[DELIVERY] == 1.0


def test_pickup_removes_the_accelerator_until_the_next_delivery():
    env = placed(uav=(5, 5), accel=(5, 6), target=FAR)
    obs, reward, _, _, info = env.step(RIGHT)
    assert reward[ACCELERATION] == 1.0
    assert info["accel"] is None
    assert obs[4] == 0.0 and obs[5] == 0.0 and obs[6] == 0.0
    env.step(LEFT)
    _, reward, _, _, info = env.step(RIGHT)  # back on the old accelerator cell: nothing there
    assert reward[ACCELERATION] == 0.0 and info["accel"] is None


def test_pickup_step_is_not_boosted_and_the_next_eight_are():
    env = placed(uav=(1, 0), accel=(1, 1), target=FAR, battery=30)
    env.step(RIGHT)  # picks up at (1, 1), moving one cell
    assert env.uav == (1, 1) and env.boost_left == 8
    path = []
    for action in [RIGHT] * 4 + [LEFT] * 4:
        env.step(action)
        path.append(env.uav)
    assert path == [(1, 3), (1, 5), (1, 7), (1, 9), (1, 7), (1, 5), (1, 3), (1, 1)]
    assert env.boost_left == 0
    env.step(DOWN)
    assert env.uav == (2, 1)  # the ninth step is back to one cell


def test_second_pickup_while_boosted_restarts_the_count_at_eight():
    env = placed(uav=(3, 3), accel=(3, 5), target=FAR, boost_left=3)
    _, reward, _, _, _ = env.step(RIGHT)  # boosted two cells onto the accelerator
    assert reward[ACCELERATION] == 1.0 and env.uav == (3, 5)
    assert env.boost_left == 8


def test_boosted_move_crosses_two_cells_and_picks_up_on_the_first():
    env = placed(uav=(4, 4), accel=(4, 5), target=FAR, boost_left=2)
    _, reward, _, _, info = env.step(RIGHT)
    assert info["uav"] == (4, 6)
    assert reward[ACCELERATION] == 1.0 and info["boost_left"] == 8


def test_boosted_pickup_then_delivery_raises_both_objectives_in_one_step():
    env = placed(uav=(4, 4), accel=(4, 5), target=(4, 6), boost_left=1)
    _, reward, _, _, info = env.step(RIGHT)
    assert reward[ACCELERATION] == 1.0 and reward[DELIVERY] == 1.0
    assert info["uav"] == (4, 6)


def test_delivery_ends_the_move_even_mid_boost():
    env = placed(uav=(4, 4), target=(4, 5), accel=(9, 0), boost_left=4)
    _, reward, _, _, info = env.step(RIGHT)
    assert reward[DELIVERY] == 1.0
    assert info["uav"] == (4, 5)  # landed on the delivery cell, not two cells on


def test_boosted_move_blocked_on_its_second_cell_stops_on_the_first():
    env = placed(uav=(0, 8), boost_left=2, target=FAR)
    env.step(RIGHT)
    assert env.uav == (0, 9) and env.battery == 29


def test_crash_on_step_100_is_terminated_not_truncated():
    env = placed(uav=(5, 5), battery=1, t=99)
    _, _, terminated, truncated, info = env.step(RIGHT)
    assert info["t"] == 100
    assert terminated and not truncated


def test_episode_is_truncated_after_step_100():
    env = placed(uav=(5, 5), battery=30, t=98)
    _, _, terminated, truncated, _ = env.step(RIGHT)
    assert not terminated and not truncated
    obs, _, terminated, truncated, info = env.step(RIGHT)
    assert info["t"] == 100 and not terminated and truncated
    assert obs[9] == 0.0


def test_episode_of_staying_home_lasts_exactly_100_steps():
    env = EfficientDelivery()
    env.reset(seed=1)
    for t in range(1, 101):
        _, reward, terminated, truncated, _ = env.step(UP)  # the station is in a corner: stay forever
        assert not terminated and reward.sum() == 0.0
        assert truncated == (t == 100)


def test_observation_encodes_the_state_as_the_card_says():
    env = placed(uav=(3, 6), target=(9, 0), accel=(2, 7), battery=15, boost_left=4, t=40)
    obs, *_ = env.step(DOWN)  # boosted: (5, 6)
    expected = [5 / 9, 6 / 9, 1.0, 0.0, 1.0, 2 / 9, 7 / 9, 14 / 30, 3 / 8, 59 / 100]
    np.testing.assert_allclose(obs, np.array(expected, dtype=np.float32), rtol=0, atol=0)
    assert obs.dtype == np.float32 and obs.shape == (10,)


def test_constants_are_constructor_arguments():
    env = EfficientDelivery(
        size=6, station=(5, 5), episode_length=20, battery_capacity=7, boost_steps=3, boost_speed=3
    )
    obs, info = env.reset(seed=0)
    assert info["uav"] == (5, 5) and info["battery"] == 7
    env.accel, env.target = (5, 4), (0, 0)
    env.step(LEFT)
    assert env.boost_left == 3
    env.step(LEFT)
    assert env.uav == (5, 1)  # three cells per boosted step
    for _ in range(40):
        *_, terminated, truncated, info = env.step(UP if env.t % 2 else DOWN)
        if terminated or truncated:
            break
    assert info["t"] <= 20


@pytest.mark.parametrize(
    "kwargs",
    [{"size": 2}, {"station": (10, 0)}, {"battery_capacity": 0}, {"episode_length": 0}, {"boost_speed": 0}],
)
def test_bad_constants_are_refused_with_a_clear_error(kwargs):
    with pytest.raises(ValueError, match="must"):
        EfficientDelivery(**kwargs)


def test_same_seed_gives_the_same_episode():
    def play(seed: int) -> list:
        env = EfficientDelivery()
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(7)
        out = [obs.tolist(), info["target"], info["accel"]]
        for _ in range(300):
            obs, reward, terminated, truncated, info = env.step(int(rng.integers(4)))
            out.append((obs.tolist(), reward.tolist(), terminated, truncated))
            if terminated or truncated:
                env.reset()
        return out

    assert play(11) == play(11)
    assert play(11) != play(12)


def test_every_call_returns_fresh_observation_and_info_objects():
    env = EfficientDelivery()
    obs1, info1 = env.reset(seed=0)
    obs2, info2 = env.reset(seed=0)
    assert obs1 is not obs2 and info1 is not info2 and info1["objectives"] is not info2["objectives"]
    step1 = env.step(RIGHT)
    step2 = env.step(LEFT)
    assert step1[0] is not step2[0] and step1[4] is not step2[4] and step1[1] is not step2[1]


def test_ansi_render_shows_the_grid_and_the_gauges():
    env = EfficientDelivery(render_mode="ansi")
    env.reset(seed=0)
    env.uav, env.target, env.accel, env.battery, env.boost_left, env.t = (2, 3), (7, 7), (4, 1), 17, 5, 12
    text = env.render()
    rows = text.splitlines()
    assert rows[0].split()[0] == "S" and rows[2].split()[3] == "U"
    assert rows[7].split()[7] == "D" and rows[4].split()[1] == "A"
    assert "battery=17/30" in text and "boost=5" in text and "t=12/100" in text


def test_rgb_render_is_a_small_uint8_image_with_each_object_drawn():
    env = EfficientDelivery(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[1] == 160 and frame.shape[0] > 160
    centre = lambda rc: frame[rc[0] * 16 + 8, rc[1] * 16 + 8]  # noqa: E731
    assert tuple(centre(env.uav)) == (40, 90, 210)
    assert tuple(centre(env.target)) == (220, 60, 50)
    assert tuple(centre(env.accel)) == (240, 190, 30)


def test_render_without_a_mode_returns_none_and_a_bad_mode_is_refused():
    env = EfficientDelivery()
    env.reset(seed=0)
    assert env.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        EfficientDelivery(render_mode="human")


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), actions=st.lists(st.integers(0, 3), min_size=1, max_size=250))
def test_invariants_hold_on_any_action_sequence(seed, actions):
    env = EfficientDelivery()
    obs, info = env.reset(seed=seed)
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        assert env.observation_space.contains(obs)
        assert 0 <= info["battery"] <= 30 and 0 <= info["boost_left"] <= 8
        assert all(0 <= c < 10 for c in info["uav"] + info["target"])
        assert set(np.unique(reward)) <= {0.0, 1.0} and reward.shape == (3,)
        assert info["target"] not in ((0, 0), info["uav"])
        assert not (terminated and truncated)
        if terminated or truncated:
            obs, info = env.reset()
