"""The NARX regressors in the toolbox's order (``regressor_matrix``).

The library's ARX is :class:`~servo_pendulum.identify.NarxModel` with no hidden neurons and the
``linear+tansig`` structure: least squares on these regressors, held in the Rust network, so it
saves, loads, runs as a surrogate env and is linearised like any network
(:mod:`.surrogate`'s ``arx`` candidate, :mod:`.study`'s baseline). The numpy ARX it replaced is
kept as an independent reference in ``tests/arx_reference.py``.
"""

from __future__ import annotations

import numpy as np


def regressor_matrix(u: np.ndarray, y: np.ndarray, input_lags: int, output_lags: list[int]):
    """Regressors in the toolbox's order (delay-major: inputs at k-1, k-2, ..., then outputs) and
    targets ``y[L:]``: returns ``(X (T-L, r), Y (T-L, n_y))``."""
    u = np.asarray(u, dtype=np.float64).reshape(len(u), -1)
    y = np.asarray(y, dtype=np.float64).reshape(len(y), -1)
    lag = max([input_lags, *output_lags])
    t = len(y)
    cols = [u[lag - d : t - d] for d in range(1, input_lags + 1)]
    for d in range(1, max(output_lags, default=0) + 1):
        keep = [j for j, n in enumerate(output_lags) if n >= d]
        if keep:
            cols.append(y[lag - d : t - d, keep])
    return np.hstack(cols), y[lag:]
