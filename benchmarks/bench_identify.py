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
import os
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import scipy
import scipy.linalg
from _common import CpuWatch, gc_off, machine_base, table, timed  # noqa: E402  (benchmarks/ is on sys.path)
from _identify_vs_scipy import LADDER, PART1_DURATION_S, bench_sweep, bench_vs_scipy  # noqa: E402
from _numpy_narx import (  # noqa: E402  (benchmarks/ is on sys.path)
    initial_weights,
    numpy_net_for,
    numpy_trainlm,
    trials_per_epoch,
)

import servo_pendulum
from servo_pendulum.identify import NarxModel, collect

DT = 0.01
PART1_HIDDEN = 100


# --- timing helpers ---------------------------------------------------------------------------


def summary(times: list[float]) -> dict:
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "repeats": len(times)}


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
            scipy.linalg.cho_factor(damped(), lower=True, overwrite_a=True, check_finite=False),
            je_r,
            check_finite=False,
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
            model = NarxModel.fit_dataset(
                data, hidden=PART1_HIDDEN, seed=0, division="random", max_epochs=n_epochs, progress=cb
            )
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
            numpy_trainlm(
                net,
                w0,
                max_epochs=numpy_epochs,
                on_epoch=lambda e, pf, v, m, g, f: (stamps.append(time.perf_counter()), mus.append(m)),
            )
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
        "ours": summary(ours_t)
        | {
            "setup_median_s": statistics.median(r["setup_s"] for r in ours),
            "epoch_diff_median_s": statistics.median(all_diffs),
            "trials_per_epoch": statistics.mean(r["trials"] for r in ours),
        },
        "numpy_kernels": k,
        "numpy_solve_used": solve_name,
        "numpy_kernels_total": summary(numpy_total),
        "numpy_trainlm_epoch": summary([r["per_epoch_s"] for r in numpy_lm])
        | {
            "epochs_per_run": numpy_epochs,
            "trials_per_epoch": statistics.mean(r["trials"] for r in numpy_lm),
        },
        "ratio_ours_vs_numpy_kernels": statistics.median(ours_t) / statistics.median(numpy_total),
        "best_ratio_ours_vs_numpy_kernels": min(ours_t) / min(numpy_total),
        "ratio_ours_vs_numpy_trainlm": statistics.median(ours_t)
        / statistics.median(r["per_epoch_s"] for r in numpy_lm),
    }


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
    rows = [
        [
            f"ours: NarxModel.fit epoch ({n_epochs} epochs a run, epoch 0 excluded)",
            f"{o['median_s'] * 1e3:.1f}",
            f"{o['min_s'] * 1e3:.1f}",
            f"{o['trials_per_epoch']:.2f}",
        ]
    ]
    for name, r in ep["numpy_kernels"].items():
        mark = " <- used" if name == ep["numpy_solve_used"] else ""
        rows.append([f"numpy: {name}{mark}", f"{r['median_s'] * 1e3:.1f}", f"{r['min_s'] * 1e3:.1f}", "-"])
    nt = ep["numpy_kernels_total"]
    rows.append(
        [
            f"numpy kernels: J.T @ J + J.T @ e + {ep['numpy_solve_used']}",
            f"{nt['median_s'] * 1e3:.1f}",
            f"{nt['min_s'] * 1e3:.1f}",
            "1",
        ]
    )
    nl = ep["numpy_trainlm_epoch"]
    rows.append(
        [
            f"numpy trainlm, whole epoch ({nl['epochs_per_run']} epochs a run)",
            f"{nl['median_s'] * 1e3:.1f}",
            f"{nl['min_s'] * 1e3:.1f}",
            f"{nl['trials_per_epoch']:.2f}",
        ]
    )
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
            rows.append(
                [
                    name,
                    fmt_s(p["time_to_target_s"]),
                    fmt_s(p["time_to_scipy_best_s"]),
                    f"{p['best_vmse']:.3e}",
                    f"{p['final_vmse']:.3e}",
                    str(p["iterations"]),
                    fmt_s(p["wall_s"]),
                    f"{1e3 * p['wall_s'] / max(p['iterations'], 1):.1f}",
                    str(p["stop"])[:40],
                ]
            )
        print(
            table(
                [
                    "run",
                    f"to target {r['target_vmse']:.3e}",
                    "to scipy's best",
                    "best val MSE",
                    "final val MSE",
                    "epochs or jacobians",
                    "wall",
                    "ms each",
                    "stop",
                ],
                rows,
            )
        )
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
    rows = [
        [
            str(r["hidden"]),
            str(r["n_params"]),
            str(r["epochs"]),
            str(r["best_epoch"]),
            r["stop_reason"],
            f"{r['best_vmse']:.3e}",
            f"{r['wall_s']:.2f}",
            f"{r['ms_per_epoch']:.1f}",
        ]
        for r in sw["rows"]
    ]
    print(table(["hidden", "params", "epochs", "best epoch", "stop", "best val MSE", "wall s", "ms/epoch"], rows))
    print(f"   total training wall time: {sw['total_fit_s']:.1f} s on {info['logical_cpus']} logical CPUs")
    print(w3.line() + "\n")

    results["total_s"] = time.perf_counter() - t_start
    results["loadavg_end"] = os.getloadavg()
    print(
        f"total benchmark time {results['total_s']:.1f} s; load average at end "
        + ", ".join(f"{v:.2f}" for v in results["loadavg_end"])
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"format": "servo-pendulum-bench-identify", "format_version": 1, **results}, f, indent=2, default=float
            )
        print(f"figures written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
