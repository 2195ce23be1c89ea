"""A realistic rig around the plant: encoders, a velocity estimator, actuation delay and deadband,
dry friction, and a seeded "true rig" drawn around a preset (Rust: ``servo_rig``; docs/rig.md).

``ServoPendulum-v0`` (``rig=``) and ``identify.collect`` (``rig=``) take a rig as ``None`` (no
rig: today's plant, bit for bit), ``"ip02"`` (the Quanser IP02-like rig, :data:`IP02`), a
mapping of :class:`RigConfig` keywords (the rest as the IP02-like rig's), or a
:class:`RigConfig`. On a rig the controller (the LSVF inner loop, a policy, the collector's
LSVF) sees measured positions and estimated velocities, ``env.unwrapped.state`` stays the true
state, and a collection keeps the truth apart in ``Dataset.truth``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from servo_pendulum import _native
from servo_pendulum import control as design
from servo_pendulum.errors import ConfigError

RigConfig = _native.RigConfig

#: The Quanser IP02-like rig: its encoders (22.75 um and 2 pi / 4096 rad per count), Quanser's
#: second-order filtered differentiator (10 Hz, damping 0.9), one sample of delay, no deadband,
#: dry friction 0.5 N on the cart and 1e-3 N m at the pivot (assumed; docs/rig.md).
IP02: RigConfig = _native.RigConfig()

#: The keywords a rig mapping takes (those of :class:`RigConfig`).
RIG_KEYWORDS: tuple[str, ...] = tuple(IP02.as_dict())

#: Relative half-widths of the default mismatch, one per parameter in ``param_info()`` order.
IP02_SPREAD: tuple[float, ...] = tuple(_native.ip02_spread())


def rig_config(rig: Any, field: str = "rig") -> RigConfig | None:
    """The :class:`RigConfig` that ``rig`` names (see the module docstring), or None; anything
    else is a ConfigError naming ``field`` (or the mapping's bad key)."""
    if rig is None or isinstance(rig, RigConfig):
        return rig
    if isinstance(rig, str):
        if rig == "ip02":
            return IP02
        raise ConfigError(
            f'{field} must be None, "ip02", a mapping of RigConfig keywords or a RigConfig, got {rig!r}', field
        )
    if isinstance(rig, Mapping):
        unknown = sorted(set(map(str, rig)) - set(RIG_KEYWORDS))
        if unknown:
            raise ConfigError(f"{field} has unknown keys {unknown}; known: {', '.join(RIG_KEYWORDS)}", unknown[0])
        values: dict[str, Any] = {}
        for key, value in rig.items():
            if key == "estimator_order":
                if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
                    raise ConfigError(f"estimator_order must be 1 or 2, got {value!r}", "estimator_order")
                values[key] = int(value)
            else:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ConfigError(f"{key} must be a real number, got {value!r:.80}", key)
                values[key] = float(value)
        return RigConfig(**values)
    raise ConfigError(
        f'{field} must be None, "ip02", a mapping of RigConfig keywords or a RigConfig, got {type(rig).__name__}',
        field,
    )


def true_rig(
    preset: str = "quanser-ip02",
    seed: int = 0,
    spread: Sequence[float] | Mapping[str, float] | None = None,
    **overrides: float,
) -> dict[str, float]:
    """A seeded "true rig": the preset's parameters (with ``overrides``) each perturbed by a
    uniform factor ``1 + s u``, ``u`` in [-1, 1], ``s`` its relative half-width from ``spread``
    (14 values in ``param_info()`` order, or a mapping by name over :data:`IP02_SPREAD`; default
    :data:`IP02_SPREAD`). The same seed gives the same rig; an experiment hides the result from
    the identifier and judges against it afterwards."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**64:
        raise ConfigError(f"seed must be an integer in [0, 2**64), got {seed!r}", "seed")
    params = design.resolve_params(preset, **overrides)
    names = [p[0] for p in _native.param_info()]
    if spread is None:
        widths = list(IP02_SPREAD)
    elif isinstance(spread, Mapping):
        unknown = sorted(set(spread) - set(names))
        if unknown:
            raise ConfigError(f"spread has unknown parameters {unknown}; known: {', '.join(names)}", "spread")
        widths = [float(spread.get(n, s)) for n, s in zip(names, IP02_SPREAD)]
    else:
        widths = [float(v) for v in spread]
        if len(widths) != len(names):
            raise ConfigError(f"spread must have {len(names)} values ({', '.join(names)}), got {len(widths)}", "spread")
    return _native.draw_mismatch(params, seed, widths)


def sensors_only(rig: RigConfig) -> RigConfig:
    """What a user knows of ``rig`` before identifying it: its encoders, noise and velocity
    estimator (their own controller's) and deadband, with no friction, delay, encoder zeros or
    amplifier offset (what identification has to find). The datasheet simulator of a rig log runs on this."""
    fields = rig.as_dict()
    fields.update(
        delay_samples=0.0, cart_coulomb=0.0, pivot_coulomb=0.0, theta_offset=0.0, x_offset=0.0, voltage_offset=0.0
    )
    return RigConfig(**fields)
