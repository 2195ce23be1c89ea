"""Gymnasium environments of the servo-driven inverted pendulum.

Importing this package registers ``ServoPendulum-v0``::

    import gymnasium as gym
    import servo_pendulum.envs

    env = gym.make("ServoPendulum-v0")
    # or, without the import: gym.make("servo_pendulum.envs:ServoPendulum-v0")
"""

import gymnasium as _gym

from .design import (
    DEFAULT_POLES,
    PARAMETERS,
    PRESETS,
    ControlDesignError,
    Parameter,
    ParameterError,
    Preset,
    linearize,
    lqr_gain,
    lsvf_gain,
    resolve_params,
)
from .servo_pendulum import ServoPendulumEnv

if "ServoPendulum-v0" not in _gym.registry:
    _gym.register(
        id="ServoPendulum-v0",
        entry_point="servo_pendulum.envs.servo_pendulum:ServoPendulumEnv",
        max_episode_steps=1000,
        # The native core enforces reset-before-step itself; the checkers run in the test suite.
        order_enforce=False,
        disable_env_checker=True,
    )

__all__ = [
    "DEFAULT_POLES",
    "PARAMETERS",
    "PRESETS",
    "ControlDesignError",
    "Parameter",
    "ParameterError",
    "Preset",
    "ServoPendulumEnv",
    "linearize",
    "lqr_gain",
    "lsvf_gain",
    "resolve_params",
]
