"""Plant parameters, presets, linearisation and LSVF gain design: a re-export.

They live in :mod:`servo_pendulum.plant` and :mod:`servo_pendulum.control`, which import no
Gymnasium, so that :mod:`servo_pendulum.identify` can use them; this name stays for the envs and
for code written against it.
"""

from __future__ import annotations

from servo_pendulum.control import (
    DEFAULT_POLES,
    ControlDesignError,
    check_controller,
    linearize,
    lqr_gain,
    lsvf_gain,
)
from servo_pendulum.plant import PARAMETERS, PRESETS, Parameter, ParameterError, Preset, resolve_params

__all__ = [
    "DEFAULT_POLES",
    "PARAMETERS",
    "PRESETS",
    "ControlDesignError",
    "Parameter",
    "ParameterError",
    "Preset",
    "check_controller",
    "linearize",
    "lqr_gain",
    "lsvf_gain",
    "resolve_params",
]
