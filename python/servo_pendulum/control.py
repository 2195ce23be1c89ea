"""Control design on the plant's linearisation at upright (computed in Rust): the LSVF by pole
placement, LQR, and the env constructors' controller rules.

Every function takes ``preset`` plus parameter overrides by short name, as
:func:`servo_pendulum.plant.resolve_params`. No Gymnasium here (see :mod:`servo_pendulum.plant`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from servo_pendulum import _native
from servo_pendulum.errors import ConfigError, ControlDesignError

# PRESETS and resolve_params are re-exported: collection code reads a rig and designs its gain from one name.
from .plant import PRESETS, resolve_params

#: Closed-loop poles [1/s] of the default LSVF (MODEL.md's check case).
DEFAULT_POLES: tuple[complex, ...] = (-2 + 2j, -2 - 2j, -6.0, -8.0)


def check_controller(controller: str | None, lsvf_gain, lsvf_poles) -> None:
    """The env constructors' ``controller`` / ``lsvf_gain`` / ``lsvf_poles`` rules, named when broken."""
    if controller not in (None, "lsvf"):
        raise ConfigError(f'controller must be None or "lsvf", got {controller!r}', "controller")
    if controller is None and (lsvf_gain is not None or lsvf_poles is not None):
        raise ConfigError('lsvf_gain / lsvf_poles need controller="lsvf"', "controller")
    if lsvf_gain is not None and lsvf_poles is not None:
        raise ConfigError("give lsvf_gain or lsvf_poles, not both", "lsvf_poles")


def linearize(preset: str = "paper", **overrides: float) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``(A (4, 4), B (4, 1))`` at upright: ``ds/dt ~= A s + B V``, ``V`` in volts."""
    return _native.linearize(resolve_params(preset, **overrides))


def lsvf_gain(preset: str = "paper", poles: Sequence[complex] = DEFAULT_POLES, **overrides: float) -> np.ndarray:
    """LSVF gain ``K`` (4,) [V/m, V s/m, V/rad, V s/rad] placing the poles of ``A - B K``.

    The controller is ``V = -K s``. ``poles`` [1/s]: four values, complex ones in conjugate pairs.
    """
    poles = [complex(p) for p in poles]
    return _native.place_poles(resolve_params(preset, **overrides), poles)


def lqr_gain(
    preset: str = "paper",
    Q: np.ndarray | Sequence[float] = (100.0, 1.0, 100.0, 1.0),
    R: float = 0.01,
    **overrides: float,
) -> np.ndarray:
    """Continuous-time LQR gain ``K`` (4,) for ``V = -K s``.

    Minimises ``integral(s' Q s + R V^2) dt`` on the linearisation. ``Q``: (4, 4), or its diagonal
    (4,), in units of 1/(state unit)^2; ``R`` in 1/V^2.
    """
    q = np.asarray(Q, dtype=np.float64)
    if q.shape == (4,):
        q = np.diag(q)
    if q.shape != (4, 4):
        raise ControlDesignError(f"Q must have shape (4, 4) or (4,), got {q.shape}", "Q")
    return _native.lqr_gain(resolve_params(preset, **overrides), np.ascontiguousarray(q), float(R))


__all__ = [
    "DEFAULT_POLES",
    "PRESETS",
    "ControlDesignError",
    "check_controller",
    "linearize",
    "lqr_gain",
    "lsvf_gain",
    "resolve_params",
]
