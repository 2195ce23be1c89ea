"""Closed-loop data collection, as in the paper: the LSVF-stabilised plant excited by noise."""

from __future__ import annotations

import math
import warnings
from typing import Sequence

import numpy as np

from servo_pendulum import _native
from servo_pendulum.envs import design

from .dataset import Dataset, FallWarning

#: Quantisation steps of the Quanser IP02's encoders [m, m/s, rad, rad/s]: 22.75 um per count on
#: the cart, 4096 counts per revolution on the pendulum. The velocities get 0 (not quantised): a
#: rig derives them from the encoder counts by filtered differences, and that filter is not
#: modelled here, so no step size would be the right one.
IP02_ENCODER_QUANTIZATION: tuple[float, float, float, float] = (22.75e-6, 0.0, 2 * math.pi / 4096, 0.0)

_STATE_UNITS = ("x [m]", "x_dot [m/s]", "theta [rad]", "theta_dot [rad/s]")


def _per_state(name: str, value: float | Sequence[float] | None, *, scalar_ok: bool) -> list[float]:
    """Four finite non-negative values [m, m/s, rad, rad/s] (a scalar means the same for all four)."""
    if value is None:
        return [0.0] * 4
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0 and scalar_ok:
        arr = np.full(4, float(arr))
    if arr.shape != (4,):
        what = "a number or 4 numbers" if scalar_ok else "4 numbers"
        raise ValueError(f"{name} must be {what}, one per state {', '.join(_STATE_UNITS)}; got {value!r}")
    for v, unit in zip(arr, _STATE_UNITS):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} of {unit} must be finite and non-negative, got {v}")
    return [float(v) for v in arr]


def collect(
    duration_s: float,
    *,
    preset: str = "paper",
    dt: float = 0.01,
    noise_std: float = 5.0,
    noise_hold: float = 0.01,
    gain: Sequence[float] | None = None,
    max_voltage: float | None = None,
    episodes: int = 1,
    seed: int = 0,
    substeps: int = 2,
    x_limit: float | None = None,
    theta_limit: float = 0.21,
    initial_state: Sequence[float] | None = None,
    measurement_noise: float | Sequence[float] | None = None,
    quantization: Sequence[float] | None = None,
    **overrides: float,
) -> Dataset:
    """Simulate the LSVF-stabilised plant excited by band-limited white noise (in Rust, GIL released).

    The applied voltage is ``V = sat(-K y + w)``: ``w`` Gaussian with standard deviation
    ``noise_std`` [V], each value held for ``noise_hold`` [s] (a whole multiple of ``dt``),
    ``sat`` the amplifier's +-``max_voltage`` [V] (default: the preset's limit, 24 V on the paper
    rig; pass ``float("inf")`` for none). ``gain`` K [V/m, V s/m, V/rad, V s/rad] defaults to pole
    placement at ``DEFAULT_POLES``.

    ``y`` is the measured state, what the LSVF acts on and what is recorded: the true state plus
    Gaussian ``measurement_noise`` (a standard deviation for all four states, or four
    [m, m/s, rad, rad/s]), then rounded to multiples of ``quantization`` (four steps
    [m, m/s, rad, rad/s], 0 = none; :data:`IP02_ENCODER_QUANTIZATION` is the Quanser IP02's).
    The sensor noise has a seeded stream of its own, so it leaves ``w`` unchanged. Without either
    ``y`` is the true state, and the data are bit for bit the env's own LSVF inner loop's.

    Each of ``episodes`` episodes lasts ``duration_s`` [s] from ``initial_state`` (default upright
    at rest), with its own noise seed derived from ``seed``. An episode whose true state leaves
    ``|x| <= x_limit`` [m] (default the preset's) or ``|theta| <= theta_limit`` [rad] is cut at
    the fall, listed in ``metadata["falls"]`` and reported with a :class:`FallWarning`.

    Returns a :class:`Dataset` with ``u`` (T, 1) the applied voltage [V], ``w`` (T, 1) the
    excitation [V] and ``y`` (T, 4) the measured state.
    """
    duration_s = float(duration_s)
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a positive number of seconds, got {duration_s}")
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes}")
    if int(seed) != seed or not (0 <= seed < 2**64):
        raise ValueError(f"seed must be an integer in [0, 2**64), got {seed}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps}")
    noise_std, noise_hold, dt = float(noise_std), float(noise_hold), float(dt)
    if not (np.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be a non-negative number of volts, got {noise_std}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    if duration_s < dt:
        raise ValueError(f"duration_s ({duration_s} s) must cover at least one sample period dt ({dt} s)")
    noise_per_state = _per_state("measurement_noise", measurement_noise, scalar_ok=True)
    quantization_steps = _per_state("quantization", quantization, scalar_ok=False)

    params = design.resolve_params(preset, **overrides)
    defaults = design.PRESETS[preset]
    if gain is None:
        gain = design.lsvf_gain(preset, **overrides)
    gain_arr = np.asarray(gain, dtype=np.float64)
    if gain_arr.shape != (4,) or not np.all(np.isfinite(gain_arr)):
        raise ValueError(f"gain must be 4 finite numbers [V/m, V s/m, V/rad, V s/rad], got {gain!r}")
    max_voltage = float(defaults.max_voltage if max_voltage is None else max_voltage)
    x_limit = float(defaults.x_limit if x_limit is None else x_limit)
    state0 = np.zeros(4) if initial_state is None else np.asarray(initial_state, dtype=np.float64)
    if state0.shape != (4,) or not np.all(np.isfinite(state0)):
        raise ValueError(f"initial_state must be 4 finite numbers, got {initial_state!r}")

    raw = _native.collect(
        params,
        duration_s,
        dt,
        int(substeps),
        noise_std,
        noise_hold,
        [float(k) for k in gain_arr],
        max_voltage,
        x_limit,
        float(theta_limit),
        int(episodes),
        [float(v) for v in state0],
        int(seed),
        noise_per_state,
        quantization_steps,
    )
    from servo_pendulum import __version__

    metadata = {
        "source": "servo_pendulum.identify.collect",
        "version": __version__,
        "preset": preset,
        "params": params,
        "overrides": {k: float(v) for k, v in overrides.items()},
        "gain": gain_arr.tolist(),
        "noise_std": noise_std,
        "noise_hold": noise_hold,
        "max_voltage": max_voltage,
        "x_limit": x_limit,
        "theta_limit": float(theta_limit),
        "duration_s": duration_s,
        "episodes": int(episodes),
        "substeps": int(substeps),
        "initial_state": state0.tolist(),
        "measurement_noise": noise_per_state,
        "quantization": quantization_steps,
        "seed": int(seed),
        "falls": raw["falls"],
        "input_names": ["V"],
        "input_units": ["V"],
        "output_names": ["x", "x_dot", "theta", "theta_dot"],
        "output_units": ["m", "m/s", "rad", "rad/s"],
    }
    if raw["falls"]:
        falls = raw["falls"]
        which = ", ".join(f"episode {f['episode']} at {f['time']:.2f} s ({f['reason']})" for f in falls[:5])
        more = f" and {len(falls) - 5} more" if len(falls) > 5 else ""
        warnings.warn(
            f"{len(falls)} of {episodes} episode(s) fell and were cut at the fall: {which}{more}. "
            "Lower noise_std, raise max_voltage, or choose another gain.",
            FallWarning,
            stacklevel=2,
        )
    return Dataset(raw["u"], raw["y"], dt, raw["t"], raw["episode"], metadata, raw["w"])

