"""Gymnasium environments of the servo-driven inverted pendulum.

Importing this package registers ``ServoPendulum-v0`` and ``ServoPendulumSurrogate-v0`` (a
trained NARX model in place of the plant)::

    import gymnasium as gym
    import servo_pendulum.envs

    env = gym.make("ServoPendulum-v0")
    surrogate = gym.make("ServoPendulumSurrogate-v0", model="runs/train/model.npz")
    # or, without the import: gym.make("servo_pendulum.envs:ServoPendulum-v0")
"""

import gymnasium as _gym

from servo_pendulum import _native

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
from .surrogate import ServoPendulumSurrogateEnv
from .vector import ServoPendulumSurrogateVectorEnv, ServoPendulumVectorEnv

if "ServoPendulum-v0" not in _gym.registry:
    _gym.register(
        id="ServoPendulum-v0",
        entry_point="servo_pendulum.envs.servo_pendulum:ServoPendulumEnv",
        # gym.make_vec(..., vectorization_mode="vector_entry_point"): all sub-envs in one Rust call.
        vector_entry_point="servo_pendulum.envs.vector:ServoPendulumVectorEnv",
        max_episode_steps=_native.DEFAULT_MAX_EPISODE_STEPS,
        # The native core enforces reset-before-step itself; the checkers run in the test suite.
        order_enforce=False,
        disable_env_checker=True,
    )

if "ServoPendulumSurrogate-v0" not in _gym.registry:
    _gym.register(
        id="ServoPendulumSurrogate-v0",
        entry_point="servo_pendulum.envs.surrogate:ServoPendulumSurrogateEnv",
        vector_entry_point="servo_pendulum.envs.vector:ServoPendulumSurrogateVectorEnv",
        max_episode_steps=_native.DEFAULT_MAX_EPISODE_STEPS,
        # As ServoPendulum-v0: the native core enforces reset-before-step; the checkers run in the tests.
        order_enforce=False,
        disable_env_checker=True,
    )

# The same envs with actions in [-1, 1] (times max_voltage in volts), for clients that cannot pass
# env kwargs and whose Gaussian policies start with std 1 (CleanRL, rl-zoo3): see the README.
for _id, _entry, _vector in (
    ("ServoPendulumScaled-v0", "servo_pendulum:ServoPendulumEnv", "vector:ServoPendulumVectorEnv"),
    (
        "ServoPendulumSurrogateScaled-v0",
        "surrogate:ServoPendulumSurrogateEnv",
        "vector:ServoPendulumSurrogateVectorEnv",
    ),
):
    if _id not in _gym.registry:
        _gym.register(
            id=_id,
            entry_point=f"servo_pendulum.envs.{_entry}",
            vector_entry_point=f"servo_pendulum.envs.{_vector}",
            max_episode_steps=_native.DEFAULT_MAX_EPISODE_STEPS,
            order_enforce=False,
            disable_env_checker=True,
            kwargs={"normalize_actions": True},
        )


def register_surrogate(env_id: str, model: str, **kwargs) -> None:
    """Register ``env_id`` as ``ServoPendulumSurrogate-v0`` on ``model`` (a saved model's path)
    with ``kwargs`` baked in (e.g. ``normalize_actions=True``), for clients that take an env id
    only: ``register_surrogate("MyRig-v0", "runs/train/model.npz")``, then ``gym.make("MyRig-v0")``.
    The environment variable ``SERVO_PENDULUM_SURROGATE_MODEL`` does the same for the registered ids."""
    import os

    _gym.register(
        id=env_id,
        entry_point="servo_pendulum.envs.surrogate:ServoPendulumSurrogateEnv",
        vector_entry_point="servo_pendulum.envs.vector:ServoPendulumSurrogateVectorEnv",
        max_episode_steps=_native.DEFAULT_MAX_EPISODE_STEPS,
        order_enforce=False,
        disable_env_checker=True,
        kwargs={"model": os.fspath(model), **kwargs},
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
    "ServoPendulumSurrogateEnv",
    "ServoPendulumSurrogateVectorEnv",
    "ServoPendulumVectorEnv",
    "linearize",
    "lqr_gain",
    "lsvf_gain",
    "register_surrogate",
    "resolve_params",
]


def __getattr__(name: str):
    # The stable-baselines3 adapter imports SB3 (and torch): only when asked for.
    if name == "ServoPendulumSB3VecEnv":
        from .sb3 import ServoPendulumSB3VecEnv

        return ServoPendulumSB3VecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
