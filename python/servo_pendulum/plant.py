"""The plant's physical parameters and named rigs (presets), from the Rust core.

Every function takes ``preset`` plus any parameter override by its short name (Table 1 of the
paper, see :data:`PARAMETERS`), e.g. ``resolve_params("paper", M=1.2, Bm=0.0)``. A bad name or
value raises :class:`ParameterError` naming it. No Gymnasium here: :mod:`servo_pendulum.identify`
and :mod:`servo_pendulum.envs` both build on this module.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from servo_pendulum import _native
from servo_pendulum.errors import ParameterError


@dataclass(frozen=True)
class Parameter:
    """One physical parameter: short name, meaning, unit, and whether it may be zero."""

    name: str
    description: str
    unit: str
    bound: str  # "positive" or "non-negative"


@dataclass(frozen=True)
class Preset:
    """A named rig: physical parameters, amplifier limit [V] and default track limit [m]."""

    name: str
    params: Mapping[str, float]
    max_voltage: float
    x_limit: float


#: The parameter table, in the paper's order.
PARAMETERS: Mapping[str, Parameter] = MappingProxyType(
    {name: Parameter(name, desc, unit, bound) for name, desc, unit, bound in _native.param_info()}
)

#: ``"paper"`` (Table 1, the default) and ``"quanser-ip02"`` (Quanser IP02 cart, long pendulum).
PRESETS: Mapping[str, Preset] = MappingProxyType(
    {
        name: Preset(name, MappingProxyType(dict(p["params"])), p["max_voltage"], p["x_limit"])
        for name, p in _native.presets().items()
    }
)


def resolve_params(preset: str = "paper", **overrides: float) -> dict[str, float]:
    """The full parameter set of ``preset`` with ``overrides`` applied and validated."""
    return dict(_native.resolve_params(preset, overrides))


__all__ = ["PARAMETERS", "PRESETS", "Parameter", "ParameterError", "Preset", "resolve_params"]
