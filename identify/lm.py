"""Levenberg-Marquardt with MATLAB trainlm's schedule, for any residual function (runs in Rust)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from servo_pendulum import _native


@dataclass
class LeastSquaresResult:
    """The outcome of :func:`least_squares`.

    ``cost`` is ``0.5 * ||r(x)||^2`` (scipy's convention); ``mse`` is trainlm's performance,
    ``||r||^2 / m``. ``stop_reason`` is one of ``"goal"``, ``"epochs"`` (``max_iter`` reached),
    ``"min_grad"``, ``"mu_max"``; ``message`` is trainlm's wording. ``history`` holds per-iteration
    arrays ``epoch``, ``perf`` (MSE), ``mu``, ``gradient`` (``2 ||J'r/m||``).
    """

    x: np.ndarray
    cost: float
    mse: float
    stop_reason: str
    message: str
    n_iter: int
    history: dict = field(repr=False)


def least_squares(
    fun: Callable[[np.ndarray], np.ndarray],
    x0,
    jac: Callable[[np.ndarray], np.ndarray] | None = None,
    *,
    mu: float = 1e-3,
    mu_dec: float = 0.1,
    mu_inc: float = 10.0,
    mu_max: float = 1e10,
    max_iter: int = 1000,
    min_grad: float = 1e-7,
    goal: float = 0.0,
    solver: str = "cholesky",
) -> LeastSquaresResult:
    """Minimise ``||fun(x)||^2`` by Levenberg-Marquardt exactly as MATLAB's ``trainlm`` does.

    ``fun(x)`` returns the m residuals; ``jac(x)`` their (m, n) Jacobian, or ``None`` for forward
    finite differences. The step solves ``(J'J/m + mu I) dx = -J'r/m``; it is accepted only if
    the MSE strictly decreases (then ``mu *= mu_dec``, floored at 1e-20), else ``mu *= mu_inc``
    until ``mu > mu_max``. Stops, checked in trainlm's order: ``goal`` (MSE), ``max_iter``,
    ``min_grad`` (``2 ||J'r/m||``), ``mu_max``. ``solver="qr"`` solves the same damped step by QR
    of the augmented system, which never squares the Jacobian's condition number (on the NIST
    StRD problems both solvers reach the certified values to the same 8-11 digits).

    Exceptions raised by ``fun`` or ``jac`` propagate. Non-finite residuals at a trial point are
    a rejected step, not an error; at ``x0`` they are a ``ValueError``.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.ndim != 1 or len(x0) == 0:
        raise ValueError(f"x0 must be a non-empty 1-D array, got shape {x0.shape}")
    if int(max_iter) != max_iter or max_iter < 0:
        raise ValueError(f"max_iter must be a non-negative integer, got {max_iter}")
    raw = _native.least_squares(
        fun, x0.tolist(), jac, float(mu), float(mu_dec), float(mu_inc), float(mu_max), int(max_iter),
        float(min_grad), float(goal), solver,
    )
    m = raw["m"]
    history = {k: np.asarray(v) for k, v in raw["history"].items() if k in ("epoch", "perf", "mu", "gradient")}
    return LeastSquaresResult(
        x=np.asarray(raw["x"]),
        cost=0.5 * raw["sse"],
        mse=raw["sse"] / m,
        stop_reason=raw["stop_reason"],
        message=raw["message"],
        n_iter=int(raw["n_iter"]),
        history=history,
    )
