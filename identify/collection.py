"""Closed-loop data collection, as in the paper: the LSVF-stabilised plant excited by noise."""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from servo_pendulum import _native
from servo_pendulum.envs import design

from .dataset import Dataset, FallWarning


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
    **overrides: float,
) -> Dataset:
    """Simulate the LSVF-stabilised plant excited by band-limited white noise (in Rust, GIL released).

    The applied voltage is ``V = sat(-K s + w)``: ``w`` Gaussian with standard deviation
    ``noise_std`` [V], each value held for ``noise_hold`` [s] (a whole multiple of ``dt``),
    ``sat`` the amplifier's +-``max_voltage`` [V] (default: the preset's limit, 24 V on the paper
    rig; pass ``float("inf")`` for none). ``gain`` K [V/m, V s/m, V/rad, V s/rad] defaults to pole
    placement at ``DEFAULT_POLES``.

    Each of ``episodes`` episodes lasts ``duration_s`` [s] from ``initial_state`` (default upright
    at rest), with its own noise seed derived from ``seed``. An episode that leaves
    ``|x| <= x_limit`` [m] (default the preset's) or ``|theta| <= theta_limit`` [rad] is cut at
    the fall, listed in ``metadata["falls"]`` and reported with a :class:`FallWarning`.

    Returns a :class:`Dataset` with ``u`` (T, 1) the applied voltage and ``y`` (T, 4) the state.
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
    return Dataset(raw["u"], raw["y"], dt, raw["t"], raw["episode"], metadata)
