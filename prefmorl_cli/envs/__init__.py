"""The Efficient Delivery benchmark, registered with Gymnasium as `prefmorl/EfficientDelivery-v0`."""

import gymnasium as gym

from prefmorl_cli.envs.delivery import DeliveryVectorEnv, EfficientDelivery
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

__all__ = [
    "ENV_ID",
    "DeliveryVectorEnv",
    "EfficientDelivery",
    "LinearScalarization",
    "SCALAR_ENV_ID",
    "ScalarDelivery",
    "SelectObjectives",
    "make_delivery",
]
