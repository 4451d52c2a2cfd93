"""Efficient Delivery (`prefmorl/EfficientDelivery-v0`) and MiniGrid DoorKey with a vector reward.

The DoorKey ids (`prefmorl/DoorKeyVector-5x5-v0`, ...) are registered by name only: MiniGrid, an optional
extra, is imported when one is made.
"""

import gymnasium as gym

from prefmorl_cli.envs.delivery import DeliveryVectorEnv, EfficientDelivery
from prefmorl_cli.envs.minigrid_doorkey import (
    DoorKeyVector,
    ScalarDoorKey,
    doorkey_env_id,
    register_doorkey_envs,
)
from prefmorl_cli.envs.wrappers import LinearScalarization, ScalarDelivery, SelectObjectives, make_delivery

ENV_ID = "prefmorl/EfficientDelivery-v0"
SCALAR_ENV_ID = "prefmorl/EfficientDeliveryScalar-v0"

if ENV_ID not in gym.registry:
    # The vector reward would make Gymnasium's passive checker warn on every make; the scalarised
    # wrapper is the form that is checked (see tests/test_wrappers.py), as MO-Gymnasium does.
    gym.register(
        id=ENV_ID, entry_point="prefmorl_cli.envs.delivery:EfficientDelivery", disable_env_checker=True
    )
if SCALAR_ENV_ID not in gym.registry:
    gym.register(id=SCALAR_ENV_ID, entry_point="prefmorl_cli.envs.wrappers:ScalarDelivery")
register_doorkey_envs()

__all__ = [
    "ENV_ID",
    "DeliveryVectorEnv",
    "DoorKeyVector",
    "EfficientDelivery",
    "LinearScalarization",
    "SCALAR_ENV_ID",
    "ScalarDelivery",
    "ScalarDoorKey",
    "SelectObjectives",
    "doorkey_env_id",
    "make_delivery",
]
