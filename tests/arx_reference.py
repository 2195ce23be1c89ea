"""An independent ARX reference for the tests: least squares in numpy on the NARX regressors,
with the NARX model's interface (predict, k_step, simulate_closed_loop, regressor_jacobian).

The library's ARX is ``NarxModel(hidden=0, structure="linear+tansig")``; this one checks it.
"""

from __future__ import annotations

import numpy as np

from servo_pendulum.identify.arx import regressor_matrix


class ArxModel:
    """``y(k) = A x(k) + b`` by least squares, ``x`` the NARX regressors."""

    def __init__(self, coef: np.ndarray, input_lags: int, output_lags: list[int]) -> None:
        self.coef = coef  # (r + 1, n_y): regressor weights, then the bias row
        self.input_lags = input_lags
        self.output_lags = list(output_lags)
        self.max_lag = max([input_lags, *output_lags])
        self.n_params = coef.size

    @classmethod
    def fit(cls, episodes: list[tuple[np.ndarray, np.ndarray]], input_lags: int = 2, output_lags=2) -> ArxModel:
        """Fit on ``[(u, y), ...]`` (regressors never cross an episode boundary)."""
        n_y = np.asarray(episodes[0][1]).reshape(len(episodes[0][1]), -1).shape[1]
        lags = [int(output_lags)] * n_y if np.isscalar(output_lags) else list(output_lags)
        xs, ys = zip(*(regressor_matrix(u, y, input_lags, lags) for u, y in episodes))
        x, t = np.vstack(xs), np.vstack(ys)
        x1 = np.hstack([x, np.ones((len(x), 1))])
        coef, *_ = np.linalg.lstsq(x1, t, rcond=None)
        return cls(coef, input_lags, lags)

    n_outputs = property(lambda self: self.coef.shape[1])
    n_inputs = property(lambda self: (self.coef.shape[0] - 1 - sum(self.output_lags)) // max(self.input_lags, 1))
    regressor_sources = property(
        lambda self: (
            [("u", d, c) for d in range(1, self.input_lags + 1) for c in range(self.n_inputs)]
            + [
                ("y", d, c)
                for d in range(1, max(self.output_lags, default=0) + 1)
                for c, n in enumerate(self.output_lags)
                if n >= d
            ]
        ),
        doc='Each regressor as ("u" or "y", delay, channel), in regressor order.',
    )

    def regressor_jacobian(self, x=None) -> np.ndarray:
        """``dy(k)/dx(k)``, ``(n_outputs, n_regressors)``: the coefficients (the same everywhere)."""
        return self.coef[:-1].T.copy()

    def k_step(self, u, y, k: int) -> np.ndarray:
        """k-step-ahead predictions of ``y[L + k - 1:]``, restarted from measured data at every start
        (as :meth:`NarxModel.k_step`)."""
        u = np.asarray(u, dtype=np.float64).reshape(len(u), -1)
        y = np.asarray(y, dtype=np.float64).reshape(len(y), -1)
        lag, t = self.max_lag, len(y)
        starts = np.arange(lag, t - k + 1)
        hist = np.empty((len(starts), lag + k, y.shape[1]))
        for j in range(lag + k):
            hist[:, j] = y[starts - lag + j]
        for step in range(k):
            i = lag + step
            parts = [u[starts + step - d] for d in range(1, self.input_lags + 1)]
            for d in range(1, max(self.output_lags, default=0) + 1):
                parts.append(hist[:, i - d][:, [j for j, n in enumerate(self.output_lags) if n >= d]])
            hist[:, i] = self._step(np.hstack(parts))
        return hist[:, lag + k - 1]

    def _step(self, x: np.ndarray) -> np.ndarray:
        return x @ self.coef[:-1] + self.coef[-1]

    def predict(self, u, y) -> np.ndarray:
        """One-step predictions of ``y[L:]``."""
        x, _ = regressor_matrix(u, y, self.input_lags, self.output_lags)
        return self._step(x)

    def simulate_closed_loop(self, w, y_init, u_init, gain, *, max_voltage: float = np.inf):
        """Closed-loop free run ``u[k] = sat(-K y_hat[k] + w[k])``, as ``NarxModel.simulate_closed_loop``."""
        w = np.asarray(w, dtype=np.float64).reshape(len(w), -1)
        k_gain = np.atleast_2d(np.asarray(gain, dtype=np.float64))
        lag, t = self.max_lag, len(w)
        y = np.zeros((t, self.coef.shape[1]))
        u = np.zeros((t, w.shape[1]))
        y[:lag] = np.asarray(y_init, dtype=np.float64).reshape(len(y_init), -1)[:lag]
        u[:lag] = np.asarray(u_init, dtype=np.float64).reshape(len(u_init), -1)[:lag]
        x = np.empty(self.coef.shape[0] - 1)
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(lag, t):
                parts = [u[k - d] for d in range(1, self.input_lags + 1)]
                for d in range(1, max(self.output_lags, default=0) + 1):
                    parts.append(y[k - d, [j for j, n in enumerate(self.output_lags) if n >= d]])
                x[:] = np.concatenate(parts)
                y[k] = self._step(x)
                u[k] = np.clip(-k_gain @ y[k] + w[k], -max_voltage, max_voltage)
        return y[lag:], u[lag:]
