"""Shared helpers for the issue-11 research spike (read-only use of servo_pendulum.identify)."""
import json, time, warnings
import numpy as np
from servo_pendulum.identify import NarxModel, RedundantRegressorWarning
from servo_pendulum import _native

warnings.simplefilter("ignore", RedundantRegressorWarning)

D = np.genfromtxt('/work/shared/data/cascaded_tanks.csv', delimiter=',', skip_header=1)
uEst, uVal, yEst, yVal = (D[:, i].copy() for i in range(4))
TS = 4.0


def rmse(a, b):
    a = np.asarray(a).ravel(); b = np.asarray(b).ravel()
    return float(np.sqrt(np.mean((a - b) ** 2)))


def free_run(model, u, y, clip=None):
    """simulate(u, y[:L]) aligned with y[L:]; returns the prediction (1-D)."""
    if clip is None:
        return model.simulate(u, y[:model.max_lag]).ravel()
    return sim_clipped(model, u, y[:model.max_lag], clip)


def fr_rmse(model, u, y, clip=None):
    L = model.max_lag
    p = free_run(model, u, y, clip)
    if not np.all(np.isfinite(p)):
        return float('inf')
    return rmse(p, y[L:])


def sim_clipped(model, u, y_init, clip):
    p = model.simulate(u, np.asarray(y_init)[:model.max_lag]).ravel()
    if np.all(np.isfinite(p)) and p.min() >= clip[0] and p.max() <= clip[1]:
        return p
    return sim_clipped_loop(model, u, y_init, clip)


def clip_bounds(y, margin=0.2, sat_count=3):
    """Bounds from the estimation data only: [min - margin*range, max], the max widened by
    margin*range too unless the record sits at its max for >= sat_count samples (saturation)."""
    y = np.asarray(y).ravel(); lo, hi = y.min(), y.max(); r = hi - lo
    sat = np.sum(y >= hi - 1e-9) >= sat_count
    return (lo - margin * r, hi if sat else hi + margin * r)


def sim_clipped_loop(model, u, y_init, clip):
    """Free run with the output clipped to [lo, hi] at every step (python loop over predict on
    a one-step regressor: done by calling k_step-free predict on a growing buffer)."""
    lo, hi = clip
    L = model.max_lag
    u = np.asarray(u, float).ravel(); T = len(u)
    yb = np.zeros(T); yb[:L] = np.asarray(y_init).ravel()[:L]
    # predict(u[k-L..k], y[k-L..k]) returns prediction of y[k] for window of L+1 samples
    for k in range(L, T):
        p = model.predict(u[k - L:k + 1], yb[k - L:k + 1])  # yb[k] is a placeholder, not used
        v = float(p[-1, 0])
        yb[k] = min(max(v, lo), hi) if np.isfinite(v) else (hi if v > 0 else lo)
    return yb[L:]


def with_weights(model, weights):
    st = model._net.state()
    net = _native.NarxNet.from_parts(st["input_lags"], list(st["output_lags"]), st["n_inputs"], st["hidden"],
                                     np.ascontiguousarray(weights, dtype=np.float64), list(st["input_min"]),
                                     list(st["input_max"]), list(st["output_min"]), list(st["output_max"]),
                                     bool(st["linear"]), bool(st["increment"]))
    return NarxModel(net, {}, json.loads(json.dumps(model.provenance)))


def weights(model):
    return np.asarray(model._net.state()["weights"], dtype=np.float64)
