"""The exceptions of servo-pendulum: one hierarchy, raised alike by the Rust core and by Python.

Every error is a :class:`ServoPendulumError`, itself a :class:`ValueError` (so ``except
ValueError`` keeps catching them), and names what was wrong in :attr:`~ServoPendulumError.field`
as well as in its message::

    try:
        servo_pendulum.envs.resolve_params("paper", M=-1.0)
    except ParameterError as e:
        e.field  # "M"

Gymnasium's own contract is kept where it has one: a step before the first reset raises
``gymnasium.error.ResetNeeded``, not one of these.
"""

from __future__ import annotations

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
]


class ServoPendulumError(ValueError):
    """Base of every servo-pendulum error.

    ``field`` is the parameter, option, argument or state at fault (``"M"``, ``"theta_limit"``,
    ``"episodes"``, ``"x_dot"``, ...), or None when no single one is.
    """

    field: str | None

    def __init__(self, message: str = "", field: str | None = None) -> None:
        super().__init__(message)
        self.field = field

    def __reduce__(self):
        # `args` holds the message only; the field travels too.
        return type(self), (str(self), self.field)


class ParameterError(ServoPendulumError):
    """A physical parameter (or preset) is unknown or out of range; ``field`` is its name."""


class ControlDesignError(ServoPendulumError):
    """An LSVF gain could not be designed (bad poles or weights, uncontrollable plant)."""


class ConfigError(ServoPendulumError):
    """An option is unknown or out of range: env limits, collection, fit, refinement, trainlm."""


class DataError(ServoPendulumError):
    """Arrays handed in (episodes, actions, states, histories, gains) have the wrong shape or
    non-finite values."""


class DatasetFormatError(ServoPendulumError):
    """A file is not a servo-pendulum dataset, is corrupt, or has an unsupported version."""


class ModelFormatError(ServoPendulumError):
    """A model file is not a servo-pendulum NARX model, is corrupt, or is inconsistent (also a
    model that cannot stand in for the pendulum)."""


class TrainingError(ServoPendulumError):
    """Training could not start from its initial weights (non-finite errors, nothing to fit)."""


class EnvStateError(ServoPendulumError):
    """The episode's state forbids the call: a non-finite action or state, a start outside a
    learned model's domain, an ended sub-env stepped with autoreset disabled, a pickled state
    that does not fit."""


class ResourceLimitError(ServoPendulumError, MemoryError):
    """An argument asks for more memory or threads than :mod:`servo_pendulum.limits` allows
    (``num_envs``, ``hidden``, ``duration_s``, ``threads``, ...): refused before anything is
    allocated, the estimate in the message. Also a :class:`MemoryError`."""


class InternalError(ServoPendulumError, RuntimeError):
    """A Rust panic caught at the binding (a bug: please report it with the message). The call
    had no effect that outlives it; also a :class:`RuntimeError`, never pyo3's
    ``PanicException`` (a ``BaseException`` that ``except Exception`` misses)."""
