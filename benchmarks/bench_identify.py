"""Side-by-side speed benchmark of NARX identification: our trainlm (Rust) against numpy and scipy
(a benchmark, not a test).

What it measures, all in one run, timed with ``time.perf_counter`` (garbage collector off while
timing); figures are medians of interleaved repeats, with the best repeat beside them where it
matters (on a shared VM noise only ever adds time). Data: ``collect(...)`` of the paper's
experiment (LSVF-stabilised plant, 5 V noise, dt = 0.01 s), lags 2/2, so r = 10 regressors
``[u(k-1), u(k-2), y1..4(k-1), y1..4(k-2)]`` and O = 4 outputs.

1. One Levenberg-Marquardt epoch at hidden = 100 (P = 1,504 weights) on 4,200 training samples x
   4 outputs. Ours: ``NarxModel.fit_dataset(collect(60.02), hidden=100, max_epochs=N)`` (60.02 s
   gives 6,002 samples, 6,000 regression samples, so the 70/15/15 split trains on exactly 4,200);
   the time per epoch is (t_N - t_0) / N from the ``progress`` callback's timestamps, so epoch 0
   (data preparation, first normal equations) is left out. One epoch of ours is the damped
   Cholesky solve(s), the trial forward pass, the normal equations at the new point, and the
   validation and test forward passes. The number of Cholesky solves per epoch is read off the
   mu history (each rejected trial multiplies mu by 10).
   Against it, numpy's kernels for the same shapes on a random J (16,800 x 1,504; only the shapes
   matter): ``J.T @ J`` (numpy hands ``a.T @ a`` to BLAS syrk), ``J.T @ e``, and the damped solve,
   whichever of ``scipy.linalg.cho_factor`` + ``cho_solve`` and ``np.linalg.solve`` is faster
   (``np.linalg.cholesky`` alone, which gives no solution, is shown for reference). That is less
   work than our epoch. Target: ours / numpy kernels <= 2x.
   Also shown: a whole epoch of trainlm written in numpy (``numpy_trainlm`` below: forward pass,
   analytic Jacobian, ``J.T @ J``, ``np.linalg.solve``, trial pass, validation and test passes)
   on the same data, split and start as ours, which is the like-for-like figure.
   Why ours can beat a bare ``J.T @ J``: it never forms J. For one hidden layer the hidden-hidden
   block of J'J is ``sum_k (C o d_k d_k') (x) (x_k x_k')``, one product of packed pairs, about
   a tenth of the multiply-adds of the syrk at this size (see ``rust/narx/src/problem.rs``).

2. Time to a validation MSE, ours against ``scipy.optimize.least_squares(method="lm")``
   (MINPACK's lmder) with an analytic Jacobian, at hidden = 10 and 20 (and 50 with ``--full``).
   Both minimise the same objective: the residuals ``c_o (t - y)`` in target units
   (``normalization="none"``, the toolbox default; c_o = (max - min) / 2 of output o), over the
   same regressors, the same mapminmax settings and the same ``division="block"`` split (first
   70% train, next 15% validation, last 15% test, the indices taken from our model and checked
   to be those blocks). Both start from the same weights: ours' Nguyen-Widrow initial weights,
   read from ``NarxModel.fit_dataset(..., max_epochs=0).save(...)`` (training no epochs keeps
   the initial weights). The numpy network is checked against ours at the start (training,
   validation and test MSE) and its Jacobian against central differences.
   scipy runs once, with a time budget, and is observed without a callback: the Jacobian function
   records (time, x) on return, the validation MSE of each recorded x is computed afterwards,
   outside the timing, and the budget is enforced by raising from that function. Its clock starts
   at the ``least_squares`` call (the numpy regressors are built beforehand; ours' clock includes
   building them). Ours runs with the toolbox defaults (max_fail 6, min_grad 1e-7, which stops
   it early on this noise-free data) and once more "without early stopping" (min_grad 0,
   max_fail 1000, up to 1000 epochs, capped at scipy's budget). The numpy trainlm of section 1
   runs as a third party: same algorithm as ours, so same trajectory, numpy speed.
   The common target is the larger of the best validation MSE that ours (defaults) and scipy
   reach; reported are the times to reach it, the final and best validation MSEs, and the time
   each run takes to reach a ladder of validation MSEs. Target: ours reaches an equal or lower
   validation MSE at least 10x faster than scipy.

3. The full sweep: ``NarxModel.fit_dataset(collect(60.0, seed=0), hidden=h, seed=0)`` for h = 10,
   20, ..., 100 with the toolbox defaults (max_epochs 1000, division "random"), one run each:
   epochs, stop reason, best validation MSE, wall time, and the total. ``--quick``: h = 10, 20,
   30 with max_epochs = 50.

Every section also reports how much CPU other processes took while it ran (from /proc/stat, less
this process's own time), and the VM's steal time, since the 2-core machine is shared.

numpy detail: numpy and scipy each ship their own OpenBLAS, and on 2 cores their thread pools
fight when calls alternate (a 154 x 154 ``scipy.linalg.cho_factor`` right after a numpy
``J.T @ J`` costs tens of ms instead of 0.2 ms). ``numpy_trainlm`` therefore stays in numpy
(``np.linalg.solve`` for the damped step); it omits trainlm's near-singular check on the Cholesky
diagonal, so it can part from ours' trajectory once mu is tiny.

Run (from the repository root, in the venv with the package installed; scipy needed)::

    python benchmarks/bench_identify.py            # full run, about 5 minutes
    python benchmarks/bench_identify.py --quick    # fewer, shorter runs: about 1 minute
    python benchmarks/bench_identify.py --full     # also hidden = 50 against scipy (about 8 minutes more)
    python benchmarks/bench_identify.py --json results.json   # also write the figures as JSON

Written and first run on a 2-core Intel Xeon (KVM guest, Python 3.11, numpy 2.4, scipy 1.17);
every run prints its own machine at the top.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from typing import Callable

import numpy as np

from _common import machine_base, gc_off, table, timed  # noqa: E402  (benchmarks/ is on sys.path)
import scipy
import scipy.linalg
from scipy.optimize import least_squares

import servo_pendulum
from servo_pendulum.identify import collect, NarxModel

DT = 0.01
PART1_DURATION_S = 60.02  # 6,002 samples -> 6,000 regression samples -> 4,200 / 900 / 900
PART1_HIDDEN = 100
LADDER = (1e-4, 1e-6, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)


# --- timing helpers ---------------------------------------------------------------------------


def summary(times: list[float]) -> dict:
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "repeats": len(times)}


class CpuWatch:
    """CPU taken by other processes (and stolen by the hypervisor) while a section runs."""

    HZ = os.sysconf("SC_CLK_TCK")

    @staticmethod
    def _sample() -> tuple[float, float, float, float]:
        try:
            with open("/proc/stat") as f:
                v = [int(x) for x in f.readline().split()[1:]]
            busy = (v[0] + v[1] + v[2] + v[5] + v[6]) / CpuWatch.HZ
            steal = (v[7] if len(v) > 7 else 0) / CpuWatch.HZ
        except (OSError, ValueError, IndexError):
            busy = steal = float("nan")
        t = os.times()
        return time.perf_counter(), busy, steal, t.user + t.system

    def __enter__(self):
        self.start = self._sample()
        return self

    def __exit__(self, *exc):
        end = self._sample()
        wall = end[0] - self.start[0]
        own = end[3] - self.start[3]
        self.result = {
            "wall_s": wall,
            "own_cores": own / wall,
            "other_cores": max((end[1] - self.start[1]) - own, 0.0) / wall,
            "steal_cores": (end[2] - self.start[2]) / wall,
        }

    def line(self) -> str:
        r = self.result
        return (
            f"   load: this process {r['own_cores']:.2f} cores, other processes {r['other_cores']:.2f} cores, "
            f"steal {r['steal_cores']:.2f} cores on average over {r['wall_s']:.0f} s"
        )


def machine() -> dict:
    blas = "unknown"
    try:
        cfg = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        blas = f"{cfg.get('name')} {cfg.get('version')}"
    except Exception:  # the layout of show_config differs across numpy versions
        pass
    return {
        **machine_base(),
        "numpy": np.__version__,
        "numpy_blas": blas,
        "scipy": scipy.__version__,
        "servo_pendulum": servo_pendulum.__version__,
        "loadavg_start": os.getloadavg(),
    }


def fmt_s(t: float | None) -> str:
    if t is None:
        return "not reached"
    return f"{t * 1e3:.0f} ms" if t < 1.0 else f"{t:.2f} s"


# --- the NARX network in numpy -----------------------------------------------------------------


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
        o = w[S * (r + 1):].reshape(O, S + 1)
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
                jac[:, o, base + S + 1:] = 0.0
            jac[:, o, base:base + S] = -self.c[o] * a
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


# --- 1. one epoch at hidden = 100 --------------------------------------------------------------


def bench_epoch(n_epochs: int, numpy_epochs: int, repeats: int) -> dict:
    data = collect(PART1_DURATION_S, seed=0)
    model0, w0 = initial_weights(data, PART1_HIDDEN, "random")
    net = numpy_net_for(data, model0, PART1_HIDDEN)
    n_rows = len(net.sets["train"][0]) * net.O
    p = net.P
    rng = np.random.default_rng(0)
    jr = rng.standard_normal((n_rows, p))
    er = rng.standard_normal(n_rows)
    jj_r = jr.T @ jr / n_rows
    je_r = jr.T @ er / n_rows
    mu = 1e-3

    def damped():
        a = jj_r.copy()
        a.flat[:: p + 1] += mu
        return a

    kernels: dict[str, Callable[[], object]] = {
        "J.T @ J": lambda: jr.T @ jr,
        "J.T @ e": lambda: jr.T @ er,
        "scipy cho_factor + cho_solve": lambda: scipy.linalg.cho_solve(
            scipy.linalg.cho_factor(damped(), lower=True, overwrite_a=True, check_finite=False), je_r, check_finite=False
        ),
        "np.linalg.solve": lambda: np.linalg.solve(damped(), je_r),
        "np.linalg.cholesky (factor only)": lambda: np.linalg.cholesky(damped()),
    }

    def run_ours():
        stamps: list[float] = []
        mus: list[float] = []

        def cb(epoch, perf, vperf, mu_, gradient, val_fail):
            stamps.append(time.perf_counter())
            mus.append(mu_)
            return True

        with gc_off():
            t0 = time.perf_counter()
            model = NarxModel.fit_dataset(data, hidden=PART1_HIDDEN, seed=0, division="random", max_epochs=n_epochs, progress=cb)
        assert model.counts == [4200, 900, 900], model.counts
        assert len(stamps) == n_epochs + 1, "ours stopped before max_epochs"
        return {
            "per_epoch_s": (stamps[-1] - stamps[0]) / n_epochs,
            "epoch_diffs_s": list(np.diff(stamps)),
            "setup_s": stamps[0] - t0,
            "trials": trials_per_epoch(mus),
        }

    def run_numpy_lm():
        stamps: list[float] = []
        mus: list[float] = []
        with gc_off():
            numpy_trainlm(net, w0, max_epochs=numpy_epochs,
                          on_epoch=lambda e, pf, v, m, g, f: (stamps.append(time.perf_counter()), mus.append(m)))
        return {"per_epoch_s": (stamps[-1] - stamps[0]) / numpy_epochs, "trials": trials_per_epoch(mus)}

    run_ours()  # warm up
    for fn in kernels.values():
        fn()
    ours, numpy_lm = [], []
    ktimes: dict[str, list[float]] = {k: [] for k in kernels}
    for _ in range(repeats):
        ours.append(run_ours())
        for name, fn in kernels.items():
            ktimes[name].append(timed(fn)[0])
        numpy_lm.append(run_numpy_lm())
    k = {name: summary(t) for name, t in ktimes.items()}
    solve_name = min(("scipy cho_factor + cho_solve", "np.linalg.solve"), key=lambda n: k[n]["median_s"])
    numpy_total = [a + b + c for a, b, c in zip(ktimes["J.T @ J"], ktimes["J.T @ e"], ktimes[solve_name])]
    ours_t = [r["per_epoch_s"] for r in ours]
    all_diffs = [d for r in ours for d in r["epoch_diffs_s"]]
    return {
        "shapes": {"rows": n_rows, "params": p, "train_samples": len(net.sets["train"][0]), "hidden": PART1_HIDDEN},
        "epochs_per_run": n_epochs,
        "ours": summary(ours_t) | {
            "setup_median_s": statistics.median(r["setup_s"] for r in ours),
            "epoch_diff_median_s": statistics.median(all_diffs),
            "trials_per_epoch": statistics.mean(r["trials"] for r in ours),
        },
        "numpy_kernels": k,
        "numpy_solve_used": solve_name,
        "numpy_kernels_total": summary(numpy_total),
        "numpy_trainlm_epoch": summary([r["per_epoch_s"] for r in numpy_lm]) | {
            "epochs_per_run": numpy_epochs,
            "trials_per_epoch": statistics.mean(r["trials"] for r in numpy_lm),
        },
        "ratio_ours_vs_numpy_kernels": statistics.median(ours_t) / statistics.median(numpy_total),
        "best_ratio_ours_vs_numpy_kernels": min(ours_t) / min(numpy_total),
        "ratio_ours_vs_numpy_trainlm": statistics.median(ours_t) / statistics.median(r["per_epoch_s"] for r in numpy_lm),
    }


# --- 2. time to a validation MSE against scipy --------------------------------------------------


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


def run_ours_traj(data, hidden: int, **options) -> dict:
    traj: list[tuple[float, float]] = []
    t0 = 0.0

    def cb(epoch, perf, vperf, mu, gradient, val_fail):
        traj.append((time.perf_counter() - t0, vperf))
        return True

    with gc_off():
        t0 = time.perf_counter()
        model = NarxModel.fit_dataset(data, hidden=hidden, seed=0, division="block", progress=cb, **options)
        wall = time.perf_counter() - t0
    return {
        "trajectory": traj, "wall_s": wall, "epochs": int(model.history["epoch"][-1]), "stop_reason": model.stop_reason,
        "best_epoch": model.best_epoch, "best_vmse": float(np.nanmin(model.history["vperf"])),
        "final_vmse": float(model.history["vperf"][-1]),
    }


def run_numpy_traj(net: NumpyNarx, w0: np.ndarray) -> dict:
    traj: list[tuple[float, float]] = []
    t0 = 0.0
    with gc_off():
        t0 = time.perf_counter()
        out = numpy_trainlm(net, w0, on_epoch=lambda e, pf, v, m, g, f: traj.append((time.perf_counter() - t0, v)))
        wall = time.perf_counter() - t0
    return {"trajectory": traj, "wall_s": wall, "epochs": out["epochs"], "stop_reason": out["stop_reason"],
            "best_epoch": out["best_epoch"], "best_vmse": out["best_vperf"], "final_vmse": traj[-1][1]}


def time_to(traj: list[tuple[float, float]], target: float) -> float | None:
    """First time the validation MSE is at or below `target` (to 1e-6 relative: the same
    trajectory computed in numpy and in Rust differs in the last digits)."""
    limit = target * (1.0 + 1e-6)
    return next((t for t, v in traj if v <= limit), None)


def bench_vs_scipy(hidden: int, budget_s: float, rounds: int) -> dict:
    data = collect(PART1_DURATION_S, seed=0)
    model0, w0 = initial_weights(data, hidden, "block")
    net = numpy_net_for(data, model0, hidden)
    n_tr, n_va = model0.counts[0], model0.counts[1]
    assert np.array_equal(model0.validation_indices, np.arange(n_tr, n_tr + n_va)), "block split is not contiguous"
    check = check_numpy_net(net, model0, w0)
    run_ours_traj(data, hidden, max_epochs=5)  # warm up
    ours_runs, numpy_runs = [], []
    scipy_run = patient = None
    for i in range(rounds):
        ours_runs.append(run_ours_traj(data, hidden))
        numpy_runs.append(run_numpy_traj(net, w0))
        if i == rounds // 2:  # the long single runs in the middle of the rounds
            patient = run_ours_traj(data, hidden, min_grad=0.0, max_fail=1000, max_epochs=1000, time=budget_s)
            scipy_run = run_scipy(net, w0, budget_s)
    ours_best = statistics.median(r["best_vmse"] for r in ours_runs)
    target = max(ours_best, scipy_run["best_vmse"])

    def med_time(runs, tgt):
        ts = [time_to(r["trajectory"], tgt) for r in runs]
        return None if any(t is None for t in ts) else statistics.median(ts)

    parties = {
        "ours (trainlm defaults)": ours_runs,
        "ours, no early stop": [patient],
        "numpy trainlm (same algorithm)": numpy_runs,
        "scipy least_squares lm": [scipy_run],
    }
    out = {
        "hidden": hidden, "n_params": net.P, "counts": list(model0.counts), "budget_s": budget_s, "rounds": rounds,
        "check": check, "target_vmse": target,
        "parties": {},
    }
    for name, runs in parties.items():
        r0 = runs[0]
        out["parties"][name] = {
            "runs": len(runs),
            "time_to_target_s": med_time(runs, target),
            "time_to_scipy_best_s": med_time(runs, scipy_run["best_vmse"]),
            "ladder_s": {f"{lv:.0e}": med_time(runs, lv) for lv in LADDER},
            "wall_s": statistics.median(r["wall_s"] for r in runs),
            "iterations": r0.get("epochs", r0.get("jacobians")),
            "stop": r0.get("stop_reason", r0.get("status")),
            "best_vmse": statistics.median(r["best_vmse"] for r in runs),
            "final_vmse": statistics.median(r["final_vmse"] for r in runs),
        }
    tt = {k: v["time_to_target_s"] for k, v in out["parties"].items()}
    ours_t, sc_t = tt["ours (trainlm defaults)"], tt["scipy least_squares lm"]
    out["speedup_vs_scipy_at_target"] = None if ours_t is None or sc_t is None else sc_t / ours_t
    out["speedup_vs_scipy_lower_bound"] = sc_t is None and ours_t is not None
    if sc_t is None and ours_t is not None:
        out["speedup_vs_scipy_at_target"] = scipy_run["wall_s"] / ours_t  # at least this
    pt = out["parties"]["ours, no early stop"]["time_to_scipy_best_s"]
    st = out["parties"]["scipy least_squares lm"]["time_to_scipy_best_s"]
    out["speedup_no_early_stop_at_scipy_best"] = None if pt is None else st / pt
    return out


# --- 3. the sweep ------------------------------------------------------------------------------


def bench_sweep(sizes: list[int], max_epochs: int) -> dict:
    t_collect, data = timed(lambda: collect(60.0, seed=0))
    rows = []
    for h in sizes:
        with gc_off():
            t0 = time.perf_counter()
            m = NarxModel.fit_dataset(data, hidden=h, seed=0, max_epochs=max_epochs)
            wall = time.perf_counter() - t0
        epochs = int(m.history["epoch"][-1])
        rows.append({
            "hidden": h, "n_params": m.n_params, "epochs": epochs, "best_epoch": m.best_epoch,
            "stop_reason": m.stop_reason, "wall_s": wall, "ms_per_epoch": 1e3 * wall / max(epochs, 1),
            "best_vmse": float(np.nanmin(m.history["vperf"])), "counts": list(m.counts),
        })
    return {"collect_s": t_collect, "samples": len(data.u), "max_epochs": max_epochs, "rows": rows,
            "total_fit_s": sum(r["wall_s"] for r in rows)}


# --- report ------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer, shorter runs (about 1 minute)")
    parser.add_argument("--full", action="store_true", help="also hidden = 50 against scipy (about 8 minutes more)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures to PATH as JSON")
    args = parser.parse_args(argv)

    if args.quick:
        n_epochs, numpy_epochs, epoch_repeats = 5, 2, 3
        scipy_cases, rounds = [(10, 20.0)], 2
        sweep_sizes, sweep_epochs = [10, 20, 30], 50
    else:
        n_epochs, numpy_epochs, epoch_repeats = 8, 3, 7
        scipy_cases, rounds = [(10, 60.0), (20, 120.0)], 3
        sweep_sizes, sweep_epochs = list(range(10, 101, 10)), 1000
    if args.full:
        scipy_cases.append((50, 300.0))

    info = machine()
    mode = " (--quick)" if args.quick else ""
    mode += " (--full)" if args.full else ""
    print("servo-pendulum identification benchmark" + mode)
    print(f"machine: {info['cpu']}, {info['logical_cpus']} logical CPUs; {info['platform']}")
    print(
        f"python {info['python']}, numpy {info['numpy']} ({info['numpy_blas']}), scipy {info['scipy']}, "
        f"servo_pendulum {info['servo_pendulum']}; load average at start "
        + ", ".join(f"{v:.2f}" for v in info["loadavg_start"])
    )
    print("figures: medians of interleaved repeats (best where marked), time.perf_counter, gc off while timing\n")
    t_start = time.perf_counter()
    results: dict = {"mode": "quick" if args.quick else "full", "full": args.full, "machine": info}

    # 1
    with CpuWatch() as w1:
        ep = bench_epoch(n_epochs, numpy_epochs, epoch_repeats)
    results["epoch"] = ep | {"load": w1.result}
    s = ep["shapes"]
    print(
        f"1. One LM epoch, hidden = {s['hidden']}, P = {s['params']:,}, {s['train_samples']:,} training samples x 4 outputs "
        f"(J {s['rows']:,} x {s['params']:,}); {epoch_repeats} repeats"
    )
    o = ep["ours"]
    rows = [[
        f"ours: NarxModel.fit epoch ({n_epochs} epochs a run, epoch 0 excluded)",
        f"{o['median_s'] * 1e3:.1f}", f"{o['min_s'] * 1e3:.1f}", f"{o['trials_per_epoch']:.2f}",
    ]]
    for name, r in ep["numpy_kernels"].items():
        mark = " <- used" if name == ep["numpy_solve_used"] else ""
        rows.append([f"numpy: {name}{mark}", f"{r['median_s'] * 1e3:.1f}", f"{r['min_s'] * 1e3:.1f}", "-"])
    nt = ep["numpy_kernels_total"]
    rows.append([f"numpy kernels: J.T @ J + J.T @ e + {ep['numpy_solve_used']}", f"{nt['median_s'] * 1e3:.1f}",
                 f"{nt['min_s'] * 1e3:.1f}", "1"])
    nl = ep["numpy_trainlm_epoch"]
    rows.append([f"numpy trainlm, whole epoch ({nl['epochs_per_run']} epochs a run)", f"{nl['median_s'] * 1e3:.1f}",
                 f"{nl['min_s'] * 1e3:.1f}", f"{nl['trials_per_epoch']:.2f}"])
    print(table(["what", "ms (median)", "ms (best)", "solves/epoch"], rows))
    print(
        f"   ours' epoch 0 (data preparation + first normal equations): {o['setup_median_s'] * 1e3:.0f} ms; "
        f"median of single epoch-to-epoch gaps {o['epoch_diff_median_s'] * 1e3:.1f} ms"
    )
    print(
        f"   ratio ours / numpy kernels: {ep['ratio_ours_vs_numpy_kernels']:.2f}x median, "
        f"{ep['best_ratio_ours_vs_numpy_kernels']:.2f}x best   (target <= 2x); "
        f"ours / numpy trainlm epoch: {ep['ratio_ours_vs_numpy_trainlm']:.2f}x"
    )
    print(w1.line() + "\n")

    # 2
    results["vs_scipy"] = []
    print(
        "2. Time to a validation MSE, same objective (target units), regressors, block split and start; "
        "ours vs scipy least_squares(method='lm', analytic jac)"
    )
    for hidden, budget in scipy_cases:
        with CpuWatch() as w2:
            r = bench_vs_scipy(hidden, budget, rounds)
        r["load"] = w2.result
        results["vs_scipy"].append(r)
        c = r["check"]
        print(
            f"\n   hidden = {hidden} (P = {r['n_params']}), split {r['counts'][0]}/{r['counts'][1]}/{r['counts'][2]}, "
            f"scipy budget {budget:g} s, ours and numpy trainlm {rounds} runs (median), scipy and 'no early stop' 1 run"
        )
        print(
            "   check at the start, numpy vs ours, relative MSE difference: "
            + ", ".join(f"{k} {v:.1e}" for k, v in c["mse_rel_diff"].items())
            + f"; analytic vs central-difference Jacobian {c['jacobian_fd_rel_diff']:.1e}"
        )
        rows = []
        for name, p in r["parties"].items():
            rows.append([
                name, fmt_s(p["time_to_target_s"]), fmt_s(p["time_to_scipy_best_s"]), f"{p['best_vmse']:.3e}",
                f"{p['final_vmse']:.3e}", str(p["iterations"]), fmt_s(p["wall_s"]),
                f"{1e3 * p['wall_s'] / max(p['iterations'], 1):.1f}", str(p["stop"])[:40],
            ])
        print(table(
            ["run", f"to target {r['target_vmse']:.3e}", "to scipy's best", "best val MSE", "final val MSE",
             "epochs or jacobians", "wall", "ms each", "stop"], rows))
        rows = [[name] + [fmt_s(p["ladder_s"][f"{lv:.0e}"]) for lv in LADDER] for name, p in r["parties"].items()]
        print("   time to reach a validation MSE of:")
        print(table(["run"] + [f"{lv:.0e}" for lv in LADDER], rows))
        sp = r["speedup_vs_scipy_at_target"]
        if sp is None:
            print("   speed-up at the common target: n/a (ours did not reach it)")
        else:
            bound = "at least " if r["speedup_vs_scipy_lower_bound"] else ""
            print(f"   speed-up ours (defaults) vs scipy at the common target: {bound}{sp:.1f}x   (target >= 10x)")
        sp2 = r["speedup_no_early_stop_at_scipy_best"]
        print(
            "   ours without early stopping to scipy's best validation MSE: "
            + ("not reached within 1000 epochs" if sp2 is None else f"{sp2:.1f}x faster than scipy")
        )
        print(w2.line())
    print()

    # 3
    with CpuWatch() as w3:
        sw = bench_sweep(sweep_sizes, sweep_epochs)
    results["sweep"] = sw | {"load": w3.result}
    print(
        f"3. Sweep: NarxModel.fit_dataset(collect(60.0, seed=0), hidden=h, seed=0), max_epochs={sweep_epochs}, "
        f"division 'random', {sw['samples']:,} samples (collect took {sw['collect_s'] * 1e3:.0f} ms); one run each"
    )
    rows = [[
        str(r["hidden"]), str(r["n_params"]), str(r["epochs"]), str(r["best_epoch"]), r["stop_reason"],
        f"{r['best_vmse']:.3e}", f"{r['wall_s']:.2f}", f"{r['ms_per_epoch']:.1f}",
    ] for r in sw["rows"]]
    print(table(["hidden", "params", "epochs", "best epoch", "stop", "best val MSE", "wall s", "ms/epoch"], rows))
    print(f"   total training wall time: {sw['total_fit_s']:.1f} s on {info['logical_cpus']} logical CPUs")
    print(w3.line() + "\n")

    results["total_s"] = time.perf_counter() - t_start
    results["loadavg_end"] = os.getloadavg()
    print(f"total benchmark time {results['total_s']:.1f} s; load average at end "
          + ", ".join(f"{v:.2f}" for v in results["loadavg_end"]))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2, default=float)
        print(f"figures written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
