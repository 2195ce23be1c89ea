"""servo-pendulum: a DC-servo-driven inverted pendulum simulator for RL and system identification.

Modules, from the bottom up (each imports only those above it; none below ``envs`` imports Gymnasium):

- :mod:`servo_pendulum.plant` -- physical parameters and presets; :mod:`servo_pendulum.control`
  -- linearisation, LSVF and LQR gain design.
- :mod:`servo_pendulum.identify` -- closed-loop data collection, the :class:`Dataset` format, the
  NARX networks (ARX included: no hidden neurons), the surrogate candidates and the sweep.
- :mod:`servo_pendulum.envs` -- the ``ServoPendulum-v0`` and ``ServoPendulumSurrogate-v0``
  Gymnasium environments, single and vector.
- :mod:`servo_pendulum.policy` -- one :class:`~servo_pendulum.policy.Policy` (observations ->
  volts): the LSVF, a saved stable-baselines3 run, any callable.
- :mod:`servo_pendulum.rl` -- stable-baselines3 training and evaluation on either env.
- :mod:`servo_pendulum.workflow` -- what each ``servo-pendulum`` command does, from the configs of
  :mod:`servo_pendulum.workflow_config`, each run folder with its ``manifest.json``;
  :mod:`servo_pendulum.cli` only parses arguments into those configs.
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
    InternalError,
    ModelFormatError,
    ParameterError,
    ResourceLimitError,
    ServoPendulumError,
    TrainingError,
)

__all__ = [
    "ConfigError",
    "ControlDesignError",
    "DataError",
    "DatasetFormatError",
    "EnvStateError",
    "InternalError",
    "ModelFormatError",
    "ParameterError",
    "ResourceLimitError",
    "ServoPendulumError",
    "TrainingError",
    "__version__",
]
