"""ARX models (:class:`ArxModel`) and the NARX regressors in the toolbox's order (``regressor_matrix``).

The library's ARX is :class:`~servo_pendulum.identify.NarxModel` with no hidden neurons and the
``linear+tansig`` structure: least squares on these regressors, held in the Rust network, so it
saves, loads, runs as a surrogate env and is linearised like any network
(:mod:`.surrogate`'s ``arx`` candidate, :mod:`.study`'s baseline). :meth:`ArxModel.fit` builds
exactly that model. The numpy ARX it replaced is kept as an independent reference in
``tests/arx_reference.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from servo_pendulum import _native

from .narx import NarxModel

_FIT = _native.FitOptions()
#: What makes a NarxModel the least-squares ARX: no hidden neurons, the linear term at its
#: least-squares start, no division and no training epochs.
_LEAST_SQUARES: dict[str, Any] = {"hidden": 0, "structure": "linear+tansig", "division": "none", "max_epochs": 0}


class ArxModel:
    """Least-squares ARX: ``y(k) = A [u(k-1..k-nu), y(k-1..k-ny)] + b``, returned as a :class:`NarxModel`.

    There is one ARX in the library: :class:`NarxModel` with ``hidden=0`` and
    ``structure="linear+tansig"``, whose linear term starts at (and, with no epochs, stays at)
    the least-squares fit of these regressors; it is ``servo-pendulum train``'s ``arx``
    candidate. So the model has :meth:`NarxModel.predict` (one step), :meth:`NarxModel.simulate`
    (free run from ``y_init``, aligned with ``y[L:]``), :meth:`NarxModel.k_step`,
    :meth:`NarxModel.refine`, ``save``/``load`` and the surrogate envs.
    """

    @staticmethod
    def fit(
        u,
        y,
        *,
        input_lags: int = _FIT.input_lags,
        output_lags: int | list[int] = _FIT.output_lags[0],
        episode=None,
        dt: float | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> NarxModel:
        """Least squares on ``u`` (T, n_u) and ``y`` (T, n_y) (1-D for one signal); arguments as in
        :meth:`NarxModel.fit` (lags default to its, ``dt`` [s] recorded in the provenance)."""
        return NarxModel.fit(
            u,
            y,
            input_lags=input_lags,
            output_lags=output_lags,
            episode=episode,
            dt=dt,
            metadata=metadata,
            **_LEAST_SQUARES,
        )

    @staticmethod
    def fit_dataset(dataset, *, input_lags: int = _FIT.input_lags, output_lags: int | list[int] = _FIT.output_lags[0]):
        """:meth:`fit` on a :class:`~servo_pendulum.identify.Dataset` (its episodes, ``dt`` and
        metadata): the ARX of ``servo-pendulum train`` and of the sweep."""
        return NarxModel.fit_dataset(dataset, input_lags=input_lags, output_lags=output_lags, **_LEAST_SQUARES)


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
