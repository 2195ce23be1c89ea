"""The references ``bench_identify.py`` times our trainlm against: the same NARX network and
trainlm written in numpy, and scipy's ``least_squares(method="lm")`` on its residuals."""

from __future__ import annotations

import math
import os
import statistics
import tempfile
import time
from collections.abc import Callable

import numpy as np
from _common import gc_off  # noqa: E402  (benchmarks/ is on sys.path)
from scipy.optimize import least_squares

from servo_pendulum.identify import NarxModel


def mapminmax(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel gain and offset with min -> -1, max -> 1 (a constant channel passes unchanged)."""
    lo, hi = a.min(axis=0), a.max(axis=0)
    span = hi - lo
    ok = (span > 0) & np.isfinite(span)
    gain = np.where(ok, 2.0 / np.where(ok, span, 1.0), 1.0)
    return gain, np.where(ok, -1.0 - gain * lo, 0.0)


class NumpyNarx:
    """Series-parallel NARX (lags 2/2) in vectorised numpy: residuals and analytic Jacobian.

    Weight layout as ours (``rust/narx/src/network.rs``): per hidden neuron its r input weights
    then its bias, then per output its S hidden weights then its bias. Residuals
    ``e[k, o] = c_o (t[k, o] - y[k, o])`` in normalised t, y, with c_o = 1 / mapminmax gain
    (target units), flattened sample-major.
    """

    def __init__(self, u, y, hidden: int, train_idx, val_idx, test_idx) -> None:
        u = np.asarray(u, dtype=np.float64).reshape(len(u), -1)
        y = np.asarray(y, dtype=np.float64)
        gu, ou = mapminmax(u)
        gy, oy = mapminmax(y)
        un, yn = u * gu + ou, y * gy + oy
        x = np.hstack([un[1:-1], un[:-2], yn[1:-1], yn[:-2]])  # [u(k-1), u(k-2), y(k-1), y(k-2)]
        t = yn[2:]
        self.c = 1.0 / gy
        self.r, self.S, self.O = x.shape[1], int(hidden), t.shape[1]
        self.P = self.S * (self.r + 1) + self.O * (self.S + 1)
        self.sets = {
            name: (np.ascontiguousarray(x[idx]), np.ascontiguousarray(t[idx]))
            for name, idx in (("train", train_idx), ("val", val_idx), ("test", test_idx))
        }

    def unpack(self, w: np.ndarray):
        r, S, O = self.r, self.S, self.O
        h = w[: S * (r + 1)].reshape(S, r + 1)
        o = w[S * (r + 1) :].reshape(O, S + 1)
        return h[:, :r], h[:, r], o[:, :S], o[:, S]

    def residuals(self, w: np.ndarray, which: str = "train") -> np.ndarray:
        x, t = self.sets[which]
        w1, b1, w2, b2 = self.unpack(w)
        a = np.tanh(x @ w1.T + b1)
        return ((t - (a @ w2.T + b2)) * self.c).ravel()

    def mse(self, w: np.ndarray, which: str) -> float:
        e = self.residuals(w, which)
        return float(e @ e) / e.size

    def jacobian(self, w: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """d e / d w, (Q O, P). With `out` (a buffer from an earlier call) it is filled in place."""
        x, _ = self.sets["train"]
        q, r, S, O = len(x), self.r, self.S, self.O
        w1, b1, w2, _ = self.unpack(w)
        a = np.tanh(x @ w1.T + b1)
        off = S * (r + 1)
        if out is None:
            jac = np.zeros((q, O, self.P))
        else:
            jac = out.reshape(q, O, self.P)
        g = -(self.c[:, None] * w2)[None, :, :] * (1.0 - a * a)[:, None, :]  # (Q, O, S)
        hidden = jac[:, :, :off].reshape(q, O, S, r + 1)
        assert np.shares_memory(hidden, jac)
        np.multiply(g[..., None], x[:, None, None, :], out=hidden[..., :r])
        hidden[..., r] = g
        for o in range(O):
            base = off + o * (S + 1)
            if out is not None:  # the other outputs' blocks of this output's rows are zero
                jac[:, o, off:base] = 0.0
                jac[:, o, base + S + 1 :] = 0.0
            jac[:, o, base : base + S] = -self.c[o] * a
            jac[:, o, base + S] = -self.c[o]
        return jac.reshape(q * O, self.P)


def numpy_trainlm(
    net: NumpyNarx,
    w0: np.ndarray,
    *,
    max_epochs: int = 1000,
    max_fail: int = 6,
    min_grad: float = 1e-7,
    mu: float = 1e-3,
    mu_dec: float = 0.1,
    mu_inc: float = 10.0,
    mu_max: float = 1e10,
    on_epoch: Callable[..., object] | None = None,
) -> dict:
    """trainlm's algorithm (as ``rust/lm/src/trainlm.rs``) in numpy: step ``(J'J/N + mu I) dx = -J'e/N``,
    accepted if the training MSE drops; stops on epochs, min_grad, mu_max, validation (in that order)."""
    x = w0.copy()
    buf = np.zeros((len(net.sets["train"][0]) * net.O, net.P))

    def linearise(x):
        jac = net.jacobian(x, out=buf)
        e = net.residuals(x)
        n = e.size
        return float(e @ e) / n, (jac.T @ jac) / n, (jac.T @ e) / n

    perf, jj, je = linearise(x)
    vperf, _tperf = net.mse(x, "val"), net.mse(x, "test")  # test MSE: same work as trainlm
    grad = 2.0 * float(np.linalg.norm(je))
    best_x, best_v, best_epoch = x.copy(), vperf, 0
    val_fail = epoch = 0
    diag = np.arange(net.P)
    while True:
        if on_epoch is not None:
            on_epoch(epoch, perf, vperf, mu, grad, val_fail)
        if epoch >= max_epochs:
            reason = "epochs"
            break
        if grad < min_grad:
            reason = "min_grad"
            break
        if mu > mu_max:
            reason = "mu_max"
            break
        if val_fail >= max_fail:
            reason = "validation"
            break
        accepted = False
        while mu <= mu_max:
            a = jj.copy()
            a[diag, diag] += mu
            try:
                dx = np.linalg.solve(a, je)
            except np.linalg.LinAlgError:
                dx = None
            if dx is not None and np.all(np.isfinite(dx)):
                x2 = x - dx
                e2 = net.residuals(x2)
                perf2 = float(e2 @ e2) / e2.size
                if math.isfinite(perf2) and perf2 < perf:
                    x, mu, accepted = x2, max(mu * mu_dec, 1e-20), True
                    break
            mu *= mu_inc
        epoch += 1
        if accepted:
            perf, jj, je = linearise(x)
            grad = 2.0 * float(np.linalg.norm(je))
            # The test MSE is computed (and dropped) because trainlm records it every epoch: same work as ours.
            vperf, _tperf = net.mse(x, "val"), net.mse(x, "test")
        if vperf < best_v:
            best_x, best_v, best_epoch, val_fail = x.copy(), vperf, epoch, 0
        elif vperf > best_v or math.isnan(vperf):
            val_fail += 1
    return {"x": best_x, "best_vperf": best_v, "best_epoch": best_epoch, "stop_reason": reason, "epochs": epoch}


def initial_weights(dataset, hidden: int, division: str, seed: int = 0) -> tuple[NarxModel, np.ndarray]:
    """Ours' initial (Nguyen-Widrow) weights: a fit of no epochs keeps them; save() writes them."""
    model = NarxModel.fit_dataset(dataset, hidden=hidden, seed=seed, division=division, max_epochs=0)
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "init.npz")
        model.save(path)
        with np.load(path) as z:
            w0 = np.array(z["weights"], dtype=np.float64)
    return model, w0


def numpy_net_for(dataset, model0: NarxModel, hidden: int) -> NumpyNarx:
    q = len(dataset.u) - 2
    va, te = model0.validation_indices, model0.test_indices
    tr = np.setdiff1d(np.arange(q), np.concatenate([va, te]))
    return NumpyNarx(dataset.u, dataset.y, hidden, tr, va, te)


def check_numpy_net(net: NumpyNarx, model0: NarxModel, w0: np.ndarray) -> dict:
    """The numpy network at the start against ours' epoch-0 record; the Jacobian against differences."""
    h = model0.history
    rel = {
        name: abs(net.mse(w0, which) - float(h[key][0])) / float(h[key][0])
        for name, which, key in (("train", "train", "perf"), ("validation", "val", "vperf"), ("test", "test", "tperf"))
    }
    jac = net.jacobian(w0)
    worst = 0.0
    for col in np.random.default_rng(1).choice(net.P, 12, replace=False):
        step = 1e-6
        wp, wm = w0.copy(), w0.copy()
        wp[col] += step
        wm[col] -= step
        fd = (net.residuals(wp) - net.residuals(wm)) / (2 * step)
        worst = max(worst, float(np.max(np.abs(fd - jac[:, col])) / max(np.max(np.abs(jac[:, col])), 1e-300)))
    return {"mse_rel_diff": rel, "jacobian_fd_rel_diff": worst}


def trials_per_epoch(mus: list[float]) -> float:
    """Cholesky solves per accepted epoch from the mu record: mu_k = mu_{k-1} 10^j / 10 for j rejections."""
    trials = [round(math.log10(b / a)) + 2 for a, b in zip(mus[:-1], mus[1:]) if a > 1e-20]
    return statistics.mean(trials) if trials else float("nan")


class _Budget(Exception):
    pass


def run_scipy(net: NumpyNarx, w0: np.ndarray, budget_s: float) -> dict:
    """least_squares(method="lm") from w0; the Jacobian function records (time, x) on return."""
    records: list[tuple[float, np.ndarray]] = []
    t0 = 0.0

    def jac(x):
        j = net.jacobian(x)
        now = time.perf_counter() - t0
        records.append((now, x.copy()))
        if now > budget_s:
            raise _Budget
        return j

    status = "budget"
    nfev = None
    with gc_off():
        t0 = time.perf_counter()
        try:
            res = least_squares(net.residuals, w0, jac=jac, method="lm", max_nfev=1_000_000)
            elapsed = time.perf_counter() - t0
            records.append((elapsed, res.x.copy()))
            status = f"{res.status}: {res.message}"
            nfev = int(res.nfev)
        except _Budget:
            elapsed = time.perf_counter() - t0
    # Validation MSEs afterwards, outside the timing.
    traj = [(t, net.mse(x, "val")) for t, x in records]
    return {
        "trajectory": traj,
        "wall_s": elapsed,
        "jacobians": len(records) - (0 if status == "budget" else 1),
        "status": status,
        "nfev": nfev,
        "best_vmse": min(v for _, v in traj),
        "final_vmse": traj[-1][1],
        "final_train_mse": net.mse(records[-1][1], "train"),
    }


def run_numpy_traj(net: NumpyNarx, w0: np.ndarray) -> dict:
    traj: list[tuple[float, float]] = []
    t0 = 0.0
    with gc_off():
        t0 = time.perf_counter()
        out = numpy_trainlm(net, w0, on_epoch=lambda e, pf, v, m, g, f: traj.append((time.perf_counter() - t0, v)))
        wall = time.perf_counter() - t0
    return {
        "trajectory": traj,
        "wall_s": wall,
        "epochs": out["epochs"],
        "stop_reason": out["stop_reason"],
        "best_epoch": out["best_epoch"],
        "best_vmse": out["best_vperf"],
        "final_vmse": traj[-1][1],
    }
