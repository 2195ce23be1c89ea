"""One ``identify.fit`` member's refinement against scipy ``least_squares`` on the same free-run objective.

Data: the Cascaded Tanks estimation record (uEst/yEst of ``cascaded_tanks.csv``, found as
``bench_cascaded_tanks.py`` finds it; the test record is not read). Member: the stages of
``identify.fit``'s ``_train_member`` for one (input lags, output lags, hidden) configuration and
seed, ``NarxModel.fit(..., structure="linear+tansig", normalization="standard", max_epochs=0)``
then ``refine`` over the recipe's curriculum (horizons 10, 50, 200, full record; 20, 20, 20, 300
epochs; ``validation_fraction=0``, ``threads=1``).

The objective of a stage of horizon H is refine's: windows starting at ``L, L + H, ...`` (L the
model's largest lag, stride H), each a free run of H steps from the measured ``y`` before it,
residuals ``mapminmax(y) - mapminmax(y_hat)`` (the model's own output map, refine's
``normalization="standard"``), SSE summed over every window. For scipy the residual vector is
computed by the library's own free run: the weights go into a ``NarxNet`` (``from_parts``) and
``simulate_many(..., tanh="libm")`` runs every window at once (bit for bit ``NarxModel.simulate``
per window); the Jacobian is scipy's default 2-point finite differences.

Each stage starts scipy from the weights ``refine`` started that stage from (so every stage is
like for like), with ``method="lm"`` (MINPACK) and ``method="trf"``, default tolerances, until it
stops or ``--budget`` seconds pass; ``lm+jac`` is ``lm`` with the analytic Jacobian
(:meth:`Objective.jacobian`, forward sensitivities in numpy, what a scipy user would have to
write). Reported per stage: seconds, the final SSE (and MSE, refine's ``perf``), residual
evaluations (scipy's ``nfev``/``njev`` in the JSON; refine's epochs), the seconds scipy took to
first evaluate a point at or below refine's final SSE of that stage, and the other way round:
``refine`` from the same start with no epoch limit (``min_grad=0``, ``time=--budget``) until it
reaches the best SSE scipy reached. Everything runs on one thread (BLAS too).

    python benchmarks/bench_refine_vs_scipy.py --json refine_vs_scipy.json     # about 8 minutes
    python benchmarks/bench_refine_vs_scipy.py --config 5 3 3 --seed 1
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_base  # noqa: E402
from bench_cascaded_tanks import data_file, read_tanks  # noqa: E402

from servo_pendulum import _native  # noqa: E402
from servo_pendulum.identify import NarxModel, RedundantRegressorWarning  # noqa: E402
from servo_pendulum.identify.fit import CURRICULUM  # noqa: E402

#: Residuals are clipped to +-CLIP (normalised units; the data span [-1, 1]) where a free run diverges.
CLIP = 1e6


class Budget(Exception):
    """Raised inside the residual function when scipy's time budget is spent."""


class Objective:
    """Refine's windowed free-run residuals of the model ``net`` with weights ``w``, horizon ``h``."""

    def __init__(self, net: _native.NarxNet, u: np.ndarray, y: np.ndarray, h: int) -> None:
        self.state = net.state()
        lag = net.max_lag
        starts = range(lag, len(y) - h + 1, h)
        self.u = np.stack([u[s - lag : s + h] for s in starts])
        self.y_init = np.stack([y[s - lag : s] for s in starts])
        self.target = np.stack([y[s : s + h] for s in starts])
        lo, hi = np.asarray(self.state["output_min"]), np.asarray(self.state["output_max"])
        self.scale = 2.0 / (hi - lo)  # mapminmax's slope: errors in refine's normalised units
        self.windows, self.calls = len(self.u), 0
        self.trace: list[tuple[float, float]] = []
        self.t0 = time.perf_counter()
        self.deadline = np.inf

    def net(self, w: np.ndarray) -> _native.NarxNet:
        s = self.state
        return _native.NarxNet.from_parts(
            s["input_lags"],
            s["output_lags"],
            s["n_inputs"],
            s["hidden"],
            np.ascontiguousarray(w, dtype=np.float64),
            s["input_min"],
            s["input_max"],
            s["output_min"],
            s["output_max"],
            s["linear"],
            s["increment"],
        )

    def residuals(self, w: np.ndarray) -> np.ndarray:
        now = time.perf_counter()
        if now > self.deadline:
            raise Budget
        y_hat = self.net(w).simulate_many(self.u, self.y_init, "libm")
        r = ((self.target - y_hat) * self.scale).ravel()
        # A diverging free run: large finite residuals scipy can step back from (its sums must not overflow).
        r = np.clip(np.nan_to_num(r, nan=CLIP, posinf=CLIP, neginf=-CLIP), -CLIP, CLIP)
        self.calls += 1
        self.trace.append((now - self.t0, float(r @ r)))
        return r

    def jacobian(self, w: np.ndarray) -> np.ndarray:
        """d residuals / d w by forward sensitivities in numpy (open loop, a linear+tansig network,
        errors in normalised units), all windows at once: what a scipy user writes for ``jac=``."""
        st = self.state
        nu, lags, n_u, s_h = st["input_lags"], list(st["output_lags"]), st["n_inputs"], st["hidden"]
        lo_u, hi_u = np.asarray(st["input_min"]), np.asarray(st["input_max"])
        lo_y, hi_y = np.asarray(st["output_min"]), np.asarray(st["output_max"])
        un = 2.0 * (self.u - lo_u) / (hi_u - lo_u) - 1.0
        o, lag = len(lags), self.y_init.shape[1]
        b, h = self.u.shape[0], self.target.shape[1]
        src = [("u", d, c) for d in range(1, nu + 1) for c in range(n_u)]
        src += [("y", d, c) for d in range(1, max(lags) + 1) for c in range(o) if lags[c] >= d]
        r, p = len(src), len(w)
        w1 = w[: s_h * (r + 1)].reshape(s_h, r + 1)
        rows = w[s_h * (r + 1) :].reshape(o, s_h + 1 + r)  # per output: hidden weights, bias, linear
        w2, b2, lin = rows[:, :s_h], rows[:, s_h], rows[:, s_h + 1 :]
        yh = np.zeros((b, lag + h, o))
        yh[:, :lag] = 2.0 * (self.y_init - lo_y) / (hi_y - lo_y) - 1.0
        sens = np.zeros((b, lag + h, o, p))
        jac = np.zeros((b, h, o, p))
        for i in range(lag, lag + h):
            x = np.stack([(un if k == "u" else yh)[:, i - d, c] for k, d, c in src], axis=1)  # (b, r)
            a = np.tanh(x @ w1[:, :r].T + w1[:, r])
            yh[:, i] = a @ w2.T + b2 + x @ lin.T
            dact = 1.0 - a * a
            row = np.zeros((b, o, p))
            for c in range(o):
                v = w2[c] * dact  # (b, s_h)
                row[:, c, : s_h * (r + 1)] = np.concatenate(
                    [v[:, :, None] * x[:, None, :], v[:, :, None]], axis=2
                ).reshape(b, -1)
                base = s_h * (r + 1) + c * (s_h + 1 + r)
                row[:, c, base : base + s_h] = a
                row[:, c, base + s_h] = 1.0
                row[:, c, base + s_h + 1 : base + s_h + 1 + r] = x
            g = np.einsum("bh,ch,hm->bcm", dact, w2, w1[:, :r]) + lin  # dy/dx, (b, o, r)
            for m, (k, d, c) in enumerate(src):
                if k == "y" and i - d >= lag:  # measured history and open-loop inputs carry none
                    row += g[:, :, m, None] * sens[:, i - d, c][:, None, :]
            sens[:, i] = row
            jac[:, i - lag] = -row
        return jac.reshape(b * h * o, p)

    def sse(self, w: np.ndarray) -> float:
        r = self.residuals(w)
        self.calls -= 1
        self.trace.pop()
        return float(r @ r)


def run_scipy(obj: Objective, w0: np.ndarray, method: str, budget_s: float, target_sse: float) -> dict:
    """scipy from ``w0``; ``method`` "lm" or "trf", "+jac" for the analytic Jacobian."""
    from scipy.optimize import least_squares

    name, analytic = method.removesuffix("+jac"), method.endswith("+jac")
    obj.trace, obj.calls = [], 0
    obj.t0 = time.perf_counter()
    obj.deadline = obj.t0 + budget_s
    status, nfev, njev, w = "", None, None, None
    try:
        res = least_squares(obj.residuals, w0, jac=obj.jacobian if analytic else "2-point", method=name)
        status, nfev, njev, w = res.message, int(res.nfev), res.njev, res.x
    except Budget:
        status = f"budget of {budget_s:g} s spent"
    wall = time.perf_counter() - obj.t0
    obj.deadline = np.inf
    best = min(v for _, v in obj.trace)
    reached = next((t for t, v in obj.trace if v <= target_sse * (1 + 1e-9)), None)
    final = obj.sse(w) if w is not None else best
    return {
        "method": method,
        "seconds": wall,
        "status": status,
        "final_sse": final,
        "final_mse": final / (obj.windows * obj.target.shape[1] * obj.target.shape[2]),
        "best_evaluated_sse": best,
        "nfev": nfev,
        "njev": None if njev is None else int(njev),
        "residual_calls": obj.calls,
        "seconds_to_refine_sse": reached,
    }


def patient_refine(start: NarxModel, u, y, h: int, n: int, target_sse: float, budget_s: float) -> dict:
    """``refine`` from the stage's start with no epoch limit (``min_grad=0``, ``time=budget_s``)
    until its SSE is at or below ``target_sse``, the best scipy reached in that stage."""
    trace: list[tuple[float, float]] = []
    t0 = time.perf_counter()

    def progress(epoch, perf, vperf, mu, gradient, val_fail):
        trace.append((time.perf_counter() - t0, perf * n))
        return perf * n > target_sse * (1 + 1e-9)

    m = start.refine(
        u,
        y,
        horizon=h,
        max_epochs=10**6,
        validation_fraction=0.0,
        threads=1,
        min_grad=0.0,
        time=budget_s,
        progress=progress,
    )
    reached = next((t for t, v in trace if v <= target_sse * (1 + 1e-9)), None)
    return {
        "target_sse": target_sse,
        "seconds_to_scipy_sse": reached,
        "seconds": time.perf_counter() - t0,
        "epochs": len(trace) - 1,
        "best_sse": min(v for _, v in trace),
        "stop_reason": m.stop_reason,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", type=int, nargs=3, default=[5, 5, 5], metavar=("NU", "NY", "HIDDEN"))
    ap.add_argument("--seed", type=int, default=0, help="the member's seed (identify.fit: 1000 seed + i)")
    ap.add_argument("--methods", nargs="+", default=["lm", "trf", "lm+jac"])
    ap.add_argument("--budget", type=float, default=30.0, help="scipy's seconds per stage and method")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()

    path = data_file()
    d = read_tanks(path)
    u, y = d["uEst"][:, None], d["yEst"][:, None]
    nu, ny, hidden = args.config
    print(f"data: {path}, uEst/yEst ({len(u)} samples); machine: {machine_base()['cpu']}; one thread")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RedundantRegressorWarning)  # as identify.fit does
        t0 = time.perf_counter()
        model = NarxModel.fit(
            u,
            y,
            input_lags=nu,
            output_lags=ny,
            hidden=hidden,
            normalization="standard",
            seed=args.seed,
            structure="linear+tansig",
            max_epochs=0,
            threads=1,
        )
        init_s = time.perf_counter() - t0
    longest = len(u) - model.max_lag
    print(f"member: lags {nu}/{ny}, hidden {hidden}, seed {args.seed}, P = {model.n_params}; start {init_s:.3f} s")
    stages = []
    for hz, epochs in CURRICULUM:
        h = longest if hz is None else min(int(hz), longest)
        w0 = np.asarray(model._net.state()["weights"], dtype=np.float64)
        obj = Objective(model._net, u, y, h)
        start_sse = obj.sse(w0)
        start_model = model
        t0 = time.perf_counter()
        model = model.refine(u, y, horizon=h, max_epochs=epochs, validation_fraction=0.0, threads=1)
        ours_s = time.perf_counter() - t0
        w1 = np.asarray(model._net.state()["weights"], dtype=np.float64)
        ours_sse = obj.sse(w1)
        n = obj.windows * h
        stage = {
            "horizon": h,
            "windows": obj.windows,
            "epochs_allowed": epochs,
            "start_sse": start_sse,
            "refine": {
                "seconds": ours_s,
                "final_sse": ours_sse,
                "final_mse": ours_sse / n,
                "refine_best_perf": model.provenance["refinement"]["best_perf"],
                "epochs": int(model.history["epoch"][-1]),
                "stop_reason": model.stop_reason,
            },
            "scipy": {},
        }
        print(
            f"H = {h:4d} ({obj.windows} windows): start SSE {start_sse:.4e}; refine {ours_s:.3f} s, "
            f"SSE {ours_sse:.4e} (its perf x N: {stage['refine']['refine_best_perf'] * n:.4e}), "
            f"{stage['refine']['epochs']} epochs, {model.stop_reason}",
            flush=True,
        )
        for method in args.methods:
            r = run_scipy(obj, w0, method, args.budget, ours_sse)
            stage["scipy"][method] = r
            to = "never" if r["seconds_to_refine_sse"] is None else f"{r['seconds_to_refine_sse']:.2f} s"
            jac = "" if r["njev"] is None else f", njev {r['njev']}"
            print(
                f"   scipy {method}: {r['seconds']:.2f} s, SSE {r['final_sse']:.4e}, nfev {r['nfev']}{jac} "
                f"({r['residual_calls']} residual calls), reached refine's SSE: {to}; {r['status']}",
                flush=True,
            )
        target = min(r["final_sse"] for r in stage["scipy"].values())
        stage["refine_to_scipy"] = patient_refine(start_model, u, y, h, n, target, args.budget)
        p = stage["refine_to_scipy"]
        to = "never" if p["seconds_to_scipy_sse"] is None else f"{p['seconds_to_scipy_sse']:.2f} s"
        print(
            f"   refine to scipy's best SSE {target:.4e}: {to} ({p['epochs']} epochs; best {p['best_sse']:.4e}, "
            f"{p['stop_reason']})",
            flush=True,
        )
        stages.append(stage)

    def total(key: str, method: str | None = None) -> float | None:
        vals = [s["refine"][key] if method is None else s["scipy"][method][key] for s in stages]
        return None if any(v is None for v in vals) else float(sum(vals))

    lines = [
        "| stage H (windows) | start SSE | refine: s, final SSE, epochs | "
        + " | ".join(f"scipy {m}: s, final SSE, residual calls, s to refine's SSE" for m in args.methods)
        + " | refine on to scipy's best SSE: s (epochs) |",
        "|---|---|---|" + "---|" * (len(args.methods) + 1),
    ]
    for s in stages:
        cells = [
            f"{s['horizon']} ({s['windows']})",
            f"{s['start_sse']:.4g}",
            f"{s['refine']['seconds']:.3f}, {s['refine']['final_sse']:.4g}, {s['refine']['epochs']}",
        ]
        for m in args.methods:
            r = s["scipy"][m]
            to = "never" if r["seconds_to_refine_sse"] is None else f"{r['seconds_to_refine_sse']:.2f}"
            stop = "" if r["nfev"] is not None else " (budget)"
            cells.append(f"{r['seconds']:.2f}{stop}, {r['final_sse']:.4g}, {r['residual_calls']}, {to}")
        p = s["refine_to_scipy"]
        to = "never" if p["seconds_to_scipy_sse"] is None else f"{p['seconds_to_scipy_sse']:.2f}"
        cells.append(f"{to} ({p['epochs']}), to {p['target_sse']:.4g}")
        lines.append("| " + " | ".join(cells) + " |")
    cells = ["total", "", f"{total('seconds'):.3f}"]
    for m in args.methods:
        to = total("seconds_to_refine_sse", m)
        cells.append(f"{total('seconds', m):.2f}, to refine's SSE: {'not every stage' if to is None else f'{to:.2f}'}")
    tp = [s["refine_to_scipy"]["seconds_to_scipy_sse"] for s in stages]
    cells.append("not every stage" if None in tp else f"{sum(tp):.2f}")
    lines.append("| " + " | ".join(cells) + " |")
    print("\n".join(lines))
    if args.json:
        out = {
            "format": "servo-pendulum-bench-refine-vs-scipy",
            "format_version": 1,
            "machine": machine_base(),
            "data": str(path),
            "config": args.config,
            "seed": args.seed,
            "n_params": model.n_params,
            "budget_s": args.budget,
            "init_seconds": init_s,
            "stages": stages,
            "table": "\n".join(lines),
        }
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
