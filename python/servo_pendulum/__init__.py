"""servo-pendulum: a DC-servo-driven inverted pendulum simulator for RL and system identification.

Subpackages:

- :mod:`servo_pendulum.envs` -- the ``ServoPendulum-v0`` Gymnasium environment, the plant's
  parameters and presets, linearisation and LSVF gain design.
- :mod:`servo_pendulum.identify` -- closed-loop data collection and the :class:`Dataset` format.
- :mod:`servo_pendulum.errors` -- the exceptions: every one a :class:`ServoPendulumError` (a
  ``ValueError``) naming its ``field``.

The physics runs in Rust (:mod:`servo_pendulum._native`); these packages are thin Python fronts.
"""

from servo_pendulum._native import __version__
from servo_pendulum.errors import (
    ConfigError,
    ControlDesignError,
    DataError,
    DatasetFormatError,
    EnvStateError,
    ModelFormatError,
    ParameterError,
    ServoPendulumError,
    TrainingError,
)

__all__ = [
    "ConfigError",
    "ControlDesignError",
    "DataError",
    "DatasetFormatError",
    "EnvStateError",
    "ModelFormatError",
    "ParameterError",
    "ServoPendulumError",
    "TrainingError",
    "__version__",
]
