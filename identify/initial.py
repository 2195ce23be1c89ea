"""Initial conditions of a free run, estimated from a short measured warm-up (issue 11, item 2).

A free run starts from the first L measured outputs (L = the model's ``max_lag``), and on logged
data those carry the sensor's noise: an error in the start is fed back and decays only as fast as
the model's slowest mode. :func:`estimate_initial` replaces them by the values that make the
model's own free run agree best with the first ``L + warmup`` measured samples,

    min over y0 of  sum_{k < L} |y0_k - y_k|^2  +  sum_{L <= k < L + warmup} |yhat_k(y0) - y_k|^2,

``yhat(y0)`` the model's free run from ``y0`` driven by the measured inputs. The first term keeps
the estimate near the measurements (it is the measurement's own likelihood, equal weights since
the noise is the same on every sample); the second adds the information the warm-up carries
about where the dynamics must have started. It is solved by :func:`~servo_pendulum.identify.least_squares`
(trainlm's Levenberg-Marquardt, finite-difference Jacobian: L x n_y unknowns, each a free run of
``warmup`` steps). ``simulate(u, y_init, warmup=W)`` of :class:`NarxModel` and
:class:`NarxEnsemble` calls it: the free run is still aligned with ``y[L:]``, and over the warm-up
it is a smoothed estimate, not a prediction (report errors from ``L + W`` on if that matters).
"""

from __future__ import annotations

import numpy as np

from servo_pendulum import limits
from servo_pendulum.errors import ConfigError, DataError

from .lm import least_squares

#: Levenberg-Marquardt iterations of the estimate (it converges in a few: the problem is nearly linear).
MAX_ITER = 50


def estimate_initial(model, u, y, *, warmup: int, bound=None) -> np.ndarray:
    """The first L rows of ``y`` (L = ``model.max_lag``) re-estimated from ``y[:L + warmup]``.

    ``model``: anything with ``max_lag``, ``n_outputs`` and ``simulate(u, y_init)`` (a
    :class:`~servo_pendulum.identify.NarxModel` or :class:`~servo_pendulum.identify.NarxEnsemble`).
    ``u`` (T, n_u) and ``y`` (at least L + ``warmup`` rows, n_y) are measured, physical units.
    Returns an (L, n_y) array. Outputs are weighted by their spread over the warm-up so that
    every output counts alike whatever its unit. ``bound``: passed on to ``model.simulate``
    (:class:`~servo_pendulum.identify.NarxModel` only; an ensemble applies its own).
    """
    if not limits.whole(warmup) or warmup < 1:
        raise ConfigError(f"warmup must be a positive integer number of samples, got {warmup!r}", "warmup")
    warmup = int(warmup)
    L = int(model.max_lag)
    u = np.asarray(u, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    u = u[:, None] if u.ndim == 1 else u
    y = y[:, None] if y.ndim == 1 else y
    need = L + warmup
    if len(y) < need or len(u) < need:
        raise DataError(
            f"the warm-up needs the first {need} samples (lag {L} + warmup {warmup}) of u and y, "
            f"got {len(u)} and {len(y)}",
            "y_init",
        )
    if not (np.all(np.isfinite(u[:need])) and np.all(np.isfinite(y[:need]))):
        raise DataError("the warm-up samples of u and y must be finite", "y_init")
    u_w, y_w = u[:need], y[:need]
    spread = np.std(y_w, axis=0)
    scale = 1.0 / np.where(spread > 0, spread, np.maximum(np.abs(y_w).max(axis=0), 1.0))

    extra = {} if bound is None else {"bound": bound}

    def residuals(x: np.ndarray) -> np.ndarray:
        y0 = x.reshape(L, -1)
        run = np.asarray(model.simulate(u_w, y0, **extra), dtype=np.float64).reshape(warmup, -1)
        return np.concatenate([((y0 - y_w[:L]) * scale).ravel(), ((run - y_w[L:]) * scale).ravel()])

    start = y_w[:L].ravel().copy()
    if not np.all(np.isfinite(residuals(start))):
        return y_w[:L].copy()  # the measured start already diverges over the warm-up: keep it
    result = least_squares(residuals, start, max_iter=MAX_ITER)
    return result.x.reshape(L, -1)
