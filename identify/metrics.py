"""Error metrics for identification, per output, as MATLAB's toolboxes define them.

All functions take ``y`` (measured) and ``y_hat`` (predicted) of shape (T,) or (T, n) and return
one value per output (a float for 1-D input). Definitions:

- ``mse``: mean of ``(y - y_hat)^2``; ``rmse`` its square root.
- ``rrse``: ``||y - y_hat|| / ||y - mean(y)||`` (root relative squared error).
- ``fit_percent``: ``100 (1 - rrse)``, MATLAB ``compare``'s fit.
- ``nrmse_range``: ``rmse / (max(y) - min(y))``.

``summary`` gathers them all, plus the overall MSE over every element. The same functions serve
one-step, k-step and free-run predictions: align ``y`` with what was predicted (``y[L:]`` for
one-step and free run, ``y[L + k - 1:]`` for k-step).
"""

from __future__ import annotations

import numpy as np

from servo_pendulum.errors import DataError


def _pair(y, y_hat) -> tuple[np.ndarray, np.ndarray, bool]:
    y = np.asarray(y, dtype=np.float64)
    y_hat = np.asarray(y_hat, dtype=np.float64)
    if y.shape != y_hat.shape:
        raise DataError(f"y and y_hat must have the same shape, got {y.shape} and {y_hat.shape}", "y_hat")
    if y.ndim not in (1, 2) or len(y) == 0:
        raise DataError(f"y must have shape (T,) or (T, n) with T >= 1, got {y.shape}", "y")
    vector = y.ndim == 1
    if vector:
        y, y_hat = y[:, None], y_hat[:, None]
    return y, y_hat, vector


def _out(values: np.ndarray, vector: bool):
    return float(values[0]) if vector else values


def mse(y, y_hat):
    """Mean squared error per output."""
    y, y_hat, vector = _pair(y, y_hat)
    return _out(np.mean((y - y_hat) ** 2, axis=0), vector)


def rmse(y, y_hat):
    """Root mean squared error per output."""
    y, y_hat, vector = _pair(y, y_hat)
    return _out(np.sqrt(np.mean((y - y_hat) ** 2, axis=0)), vector)


def rrse(y, y_hat):
    """Root relative squared error per output: ``||y - y_hat|| / ||y - mean(y)||``."""
    y, y_hat, vector = _pair(y, y_hat)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.linalg.norm(y - y_hat, axis=0) / np.linalg.norm(y - y.mean(axis=0), axis=0)
    return _out(value, vector)


def fit_percent(y, y_hat):
    """MATLAB ``compare``'s fit per output: ``100 (1 - rrse)`` (100 is perfect, may be negative)."""
    y, y_hat, vector = _pair(y, y_hat)
    return _out(100.0 * (1.0 - np.atleast_1d(rrse(y, y_hat))), vector)


def nrmse_range(y, y_hat):
    """RMSE per output divided by that output's range ``max(y) - min(y)``."""
    y, y_hat, vector = _pair(y, y_hat)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.sqrt(np.mean((y - y_hat) ** 2, axis=0)) / (y.max(axis=0) - y.min(axis=0))
    return _out(value, vector)


def summary(y, y_hat, names=None) -> dict:
    """All metrics per output (lists), and ``mse_overall`` over every element."""
    y2, yh2, _ = _pair(y, y_hat)
    n = y2.shape[1]
    out = {
        "names": list(names) if names is not None else [f"y{i}" for i in range(n)],
        "mse": np.atleast_1d(mse(y2, yh2)).tolist(),
        "rmse": np.atleast_1d(rmse(y2, yh2)).tolist(),
        "fit_percent": np.atleast_1d(fit_percent(y2, yh2)).tolist(),
        "nrmse_range": np.atleast_1d(nrmse_range(y2, yh2)).tolist(),
        "mse_overall": float(np.mean((y2 - yh2) ** 2)),
    }
    return out
