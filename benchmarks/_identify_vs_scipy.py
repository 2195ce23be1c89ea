"""Parts 2 and 3 of bench_identify.py: time to a common validation MSE against scipy's
``least_squares(method="lm")`` and numpy's trainlm, and the hidden-size sweep."""

from __future__ import annotations

import statistics
import time

import numpy as np
from _common import gc_off, timed
from _numpy_narx import check_numpy_net, initial_weights, numpy_net_for, run_numpy_traj, run_scipy

from servo_pendulum.identify import NarxModel, collect

DT = 0.01
PART1_DURATION_S = 60.02  # 6,002 samples -> 6,000 regression samples -> 4,200 / 900 / 900
#: Validation-MSE targets the time-to-target table reads off.
LADDER = (1e-4, 1e-6, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12)


# --- 2. time to a validation MSE against scipy --------------------------------------------------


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
        "trajectory": traj,
        "wall_s": wall,
        "epochs": int(model.history["epoch"][-1]),
        "stop_reason": model.stop_reason,
        "best_epoch": model.best_epoch,
        "best_vmse": float(np.nanmin(model.history["vperf"])),
        "final_vmse": float(model.history["vperf"][-1]),
    }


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
        "hidden": hidden,
        "n_params": net.P,
        "counts": list(model0.counts),
        "budget_s": budget_s,
        "rounds": rounds,
        "check": check,
        "target_vmse": target,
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
        rows.append(
            {
                "hidden": h,
                "n_params": m.n_params,
                "epochs": epochs,
                "best_epoch": m.best_epoch,
                "stop_reason": m.stop_reason,
                "wall_s": wall,
                "ms_per_epoch": 1e3 * wall / max(epochs, 1),
                "best_vmse": float(np.nanmin(m.history["vperf"])),
                "counts": list(m.counts),
            }
        )
    return {
        "collect_s": t_collect,
        "samples": len(data.u),
        "max_epochs": max_epochs,
        "rows": rows,
        "total_fit_s": sum(r["wall_s"] for r in rows),
    }
