"""Levenberg-Marquardt with MATLAB trainlm's schedule, for any residual function (runs in Rust)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from servo_pendulum import _native, limits
from servo_pendulum.errors import ConfigError, DataError

#: trainlm's defaults (the toolbox's), from Rust: ``servo_lm::Options::default()``.
_DEFAULTS = _native.TrainlmOptions()


@dataclass
class LeastSquaresResult:
    """The outcome of :func:`least_squares`.

    ``cost`` is ``0.5 * ||r(x)||^2`` (scipy's convention); ``mse`` is trainlm's performance,
    ``||r||^2 / m``. ``stop_reason`` is one of ``"goal"``, ``"epochs"`` (``max_iter`` reached),
    ``"time"``, ``"min_grad"``, ``"mu_max"``; ``message`` is trainlm's wording. ``history`` holds
    per-iteration arrays ``epoch``, ``perf`` (MSE), ``mu``, ``gradient`` (``2 ||J'r/m||``).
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
    mu: float = _DEFAULTS.mu,
    mu_dec: float = _DEFAULTS.mu_dec,
    mu_inc: float = _DEFAULTS.mu_inc,
    mu_max: float = _DEFAULTS.mu_max,
    max_iter: int = _DEFAULTS.epochs,
    min_grad: float = _DEFAULTS.min_grad,
    goal: float = _DEFAULTS.goal,
    time: float = _DEFAULTS.time,
    solver: str = _DEFAULTS.solver,
) -> LeastSquaresResult:
    """Minimise ``||fun(x)||^2`` by Levenberg-Marquardt exactly as MATLAB's ``trainlm`` does.

    ``fun(x)`` returns the m residuals; ``jac(x)`` their (m, n) Jacobian, or ``None`` for forward
    finite differences. The step solves ``(J'J/m + mu I) dx = -J'r/m``; it is accepted only if
    the MSE strictly decreases (then ``mu *= mu_dec``, floored at 1e-20), else ``mu *= mu_inc``
    until ``mu > mu_max``. Stops, checked in trainlm's order: ``goal`` (MSE), ``max_iter``,
    ``time`` (wall clock [s], also checked between the trials of an iteration), ``min_grad``
    (``2 ||J'r/m||``), ``mu_max``. ``solver="qr"`` solves the same damped step by QR
    of the augmented system, which never squares the Jacobian's condition number (on the NIST
    StRD problems both solvers reach the certified values to the same 8-11 digits).

    The options must let the inner loop end: ``mu``, ``mu_max`` finite and positive, ``mu_dec``
    in (0, 1), and ``mu_inc`` large enough that mu goes from the floor 1e-20 to ``mu_max`` in at
    most ``servo_lm::MAX_MU_INCREASES`` (10 000) increases (at least 1.0069 for the default
    ``mu_max``; the default 10 takes 30); else a ``ConfigError`` naming the option.

    Exceptions raised by ``fun`` or ``jac`` propagate. Non-finite residuals at a trial point are
    a rejected step, not an error; at ``x0`` they are a ``ValueError``. Ctrl-C raises
    ``KeyboardInterrupt``, also between trials that do not call ``fun``; the GIL is held
    throughout (``fun`` is Python).
    """
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.ndim != 1 or len(x0) == 0:
        raise DataError(f"x0 must be a non-empty 1-D array, got shape {x0.shape}", "x0")
    if not limits.whole(max_iter) or max_iter < 0:
        raise ConfigError(f"max_iter must be a non-negative integer, got {max_iter}", "max_iter")
    options = _native.TrainlmOptions(
        epochs=limits.integer("max_iter", max_iter),
        goal=limits.real("goal", goal),
        min_grad=limits.real("min_grad", min_grad),
        mu=limits.real("mu", mu),
        mu_dec=limits.real("mu_dec", mu_dec),
        mu_inc=limits.real("mu_inc", mu_inc),
        mu_max=limits.real("mu_max", mu_max),
        time=limits.real("time", time),
        solver=solver,
    )
    raw = _native.least_squares(fun, x0.tolist(), jac, options)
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
