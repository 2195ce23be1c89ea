"""Closed-loop stability at upright: the number that predicts whether a surrogate survives free run.

A learned model run in closed loop with the LSVF, ``u(k) = -K y(k) + w(k)``, is a discrete-time
system; linearised at upright at rest it is ``z(k+1) = A_cl z(k)`` with ``z`` the model's delay
lines. Its spectral radius (largest eigenvalue modulus) below 1 means small errors die out in
closed-loop free run; above 1 they grow, however good the one-step fit. The plant's own value
(its linearisation sampled with a zero-order hold, closed with the same gain) is the reference:
0.978 on the paper preset at dt = 0.01 s with the default poles.

Any model with ``regressor_jacobian(x)``, ``regressor_sources``, ``input_lags``, ``output_lags``,
``n_inputs`` and ``n_outputs`` works: :class:`~servo_pendulum.identify.NarxModel` (the ARX
baseline included: a network without hidden neurons).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from servo_pendulum import control as design
from servo_pendulum.errors import DataError


def closed_loop_matrix(model, gain: Sequence[float] | np.ndarray, x=None) -> np.ndarray:
    """``A_cl`` of the model closed with ``u = -K y`` and linearised at the regressor ``x``
    (default zero: upright at rest). State: ``[y(k-1), ..., y(k-Ly), u(k-1), ..., u(k-Lu)]``,
    every output at every delay up to ``Ly = max(output_lags)``."""
    jac = model.regressor_jacobian(x)
    n_y, n_u = model.n_outputs, model.n_inputs
    ly, lu = max(model.output_lags, default=0), model.input_lags
    k = np.atleast_2d(np.asarray(gain, dtype=np.float64))
    if k.shape != (n_u, n_y):
        raise DataError(f"gain must have shape ({n_y},) or ({n_u}, {n_y}), got {np.shape(gain)}", "gain")
    # y(k) = sum_d F_d y(k-d) + sum_d G_d u(k-d): one row block of the state's coordinates.
    n = n_y * ly + n_u * lu
    row = np.zeros((n_y, n))
    for m, (kind, delay, channel) in enumerate(model.regressor_sources):
        col = (delay - 1) * n_y + channel if kind == "y" else n_y * ly + (delay - 1) * n_u + channel
        row[:, col] = jac[:, m]
    a = np.zeros((n, n))
    if ly:
        a[:n_y] = row
        a[n_y : n_y * ly, : n_y * (ly - 1)] = np.eye(n_y * (ly - 1))
    if lu:
        base = n_y * ly
        a[base : base + n_u] = -k @ row  # u(k) = -K y(k)
        a[base + n_u : base + n_u * lu, base : base + n_u * (lu - 1)] = np.eye(n_u * (lu - 1))
    return a


def spectral_radius(matrix: np.ndarray) -> float:
    """Largest eigenvalue modulus."""
    return float(np.max(np.abs(np.linalg.eigvals(matrix)))) if matrix.size else 0.0


def model_spectral_radius(model, gain) -> float:
    """Spectral radius of the model's closed loop with ``gain`` at upright."""
    return spectral_radius(closed_loop_matrix(model, gain))


def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (ample for the small,
    well-scaled matrices ``A dt`` of this plant)."""
    norm = np.linalg.norm(m, 1)
    squarings = max(0, int(np.ceil(np.log2(norm / 0.25)))) if norm > 0.25 else 0
    a = m / 2.0**squarings
    term = np.eye(len(m))
    out = np.eye(len(m))
    for i in range(1, 20):
        term = term @ a / i
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def plant_discrete(preset: str = "paper", dt: float = 0.01, **overrides: float) -> tuple[np.ndarray, np.ndarray]:
    """The plant linearised at upright and sampled with a zero-order hold: ``(Ad (4, 4), Bd (4, 1))``."""
    a, b = design.linearize(preset, **overrides)
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a * dt
    aug[:n, n:] = np.asarray(b).reshape(n, 1) * dt
    e = _expm(aug)
    return e[:n, :n], e[:n, n:]


def plant_spectral_radius(preset: str = "paper", gain=None, dt: float = 0.01, **overrides: float) -> float:
    """Spectral radius of the sampled plant closed with the LSVF ``gain`` (default: the preset's)."""
    ad, bd = plant_discrete(preset, dt, **overrides)
    k = np.asarray(
        design.lsvf_gain(preset, design.DEFAULT_POLES, **overrides) if gain is None else gain, dtype=np.float64
    ).reshape(1, -1)
    return spectral_radius(ad - bd @ k)
