"""``identify.fit`` on the Cascaded Tanks benchmark (issue 11), beside ARX and narxnet's defaults.

Data: the Cascaded Tanks record (Schoukens, Mattson, Wigren, Noel 2016), ``cascaded_tanks.csv``
with columns uEst, uVal, yEst, yVal, Ts (trailing commas), looked up in
``$SERVO_PENDULUM_SHARED/data/``, ``/work/shared/data/`` and ``../shared/data/`` beside the
repository. Standard split: estimation record uEst/yEst (1024 samples, Ts = 4 s), test record
uVal/yVal. Figure of merit: the free-run RMSE [V] on the test record, ``simulate(uVal, yVal[:L])``
against ``yVal[L:]``; nothing is chosen on the test record.

For recipe seeds 0-4: ``identify.fit(uEst, yEst, dt=4.0, seed=s)``, its ensemble's RMSE and the
median / min / max of its members' (each member's clipped free run, aligned on the ensemble's L),
and the wall time of the fit. Beside it: ARX lags 5 (``NarxModel.fit(..., hidden=0,
structure="linear+tansig", division="none", max_epochs=0)``, the library's ARX) and
``NarxModel.fit(uEst, yEst, seed=s)`` (narxnet defaults), median over seeds 0-4.

Run from the repository root in the venv::

    python benchmarks/bench_cascaded_tanks.py                      # about 1.5 minutes on 2 cores
    python benchmarks/bench_cascaded_tanks.py --seeds 0 --json r.json
    python benchmarks/bench_cascaded_tanks.py --workers 1          # members one at a time
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_base

from servo_pendulum import identify
from servo_pendulum.identify import NarxModel, RedundantRegressorWarning
from servo_pendulum.identify.fit import WORKERS

ROOT = Path(__file__).resolve().parents[1]


def data_file() -> Path:
    """The first of the known places that holds ``cascaded_tanks.csv``."""
    places = []
    if os.environ.get("SERVO_PENDULUM_SHARED"):
        places.append(Path(os.environ["SERVO_PENDULUM_SHARED"]) / "data")
    places += [Path("/work/shared/data"), ROOT.parent / "shared" / "data"]
    for p in places:
        if (p / "cascaded_tanks.csv").is_file():
            return p / "cascaded_tanks.csv"
    raise SystemExit(f"cascaded_tanks.csv not found in {', '.join(str(p) for p in places)}")


def read_tanks(path: Path) -> dict[str, np.ndarray]:
    """The columns by name; empty cells (the trailing comma, Ts after its first row) dropped."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = [h.strip() for h in rows[0]]
    cols: dict[str, list[float]] = {h: [] for h in header if h}
    for row in rows[1:]:
        for h, cell in zip(header, row):
            if h and cell.strip():
                cols[h].append(float(cell))
    return {h: np.asarray(v) for h, v in cols.items()}


def rmse(a, b) -> float:
    a, b = np.ravel(a), np.ravel(b)
    return float(np.sqrt(np.mean((a - b) ** 2))) if np.all(np.isfinite(a)) else float("inf")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--workers", type=int, default=WORKERS)
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()

    path = data_file()
    d = read_tanks(path)
    u_est, y_est, u_val, y_val = d["uEst"], d["yEst"], d["uVal"], d["yVal"]
    dt = float(d["Ts"][0]) if "Ts" in d and len(d["Ts"]) else 4.0
    print(f"data: {path} ({len(u_est)} + {len(u_val)} samples, Ts = {dt} s); machine: {machine_base()['cpu']}")

    runs = []
    for s in args.seeds:
        t0 = time.perf_counter()
        ens = identify.fit(u_est, y_est, dt=dt, seed=s, workers=args.workers)
        wall = time.perf_counter() - t0
        L = ens.max_lag
        members = ens.simulate_members(u_val, y_val[:L])
        combined = np.median(members, axis=0)
        member_rmse = [rmse(m, y_val[L:]) for m in members]
        r = {
            "seed": s,
            "ensemble": rmse(combined, y_val[L:]),
            "members_median": float(np.median(member_rmse)),
            "members_min": float(np.min(member_rmse)),
            "members_max": float(np.max(member_rmse)),
            "members": member_rmse,
            "wall_s": wall,
            "member_wall_s": ens.provenance["member_wall_s"],
            "est_ensemble": rmse(ens.simulate(u_est, y_est[:L]), y_est[L:]),
        }
        runs.append(r)
        print(
            f"seed {s}: ensemble {r['ensemble']:.3f} V, members {r['members_median']:.3f} "
            f"[{r['members_min']:.3f}, {r['members_max']:.3f}], {wall:.1f} s",
            flush=True,
        )

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RedundantRegressorWarning)
        t0 = time.perf_counter()
        arx = NarxModel.fit(
            u_est,
            y_est,
            input_lags=5,
            output_lags=5,
            hidden=0,
            structure="linear+tansig",
            division="none",
            max_epochs=0,
        )
        arx_wall = time.perf_counter() - t0
        arx_rmse = rmse(arx.simulate(u_val, y_val[: arx.max_lag]), y_val[arx.max_lag :])
        nn, nn_wall = [], []
        for s in args.seeds:
            t0 = time.perf_counter()
            m = NarxModel.fit(u_est, y_est, seed=s)
            nn_wall.append(time.perf_counter() - t0)
            nn.append(rmse(m.simulate(u_val, y_val[: m.max_lag]), y_val[m.max_lag :]))

    ens_all = [r["ensemble"] for r in runs]
    mem_all = [v for r in runs for v in r["members"]]
    seeds = ", ".join(str(s) for s in args.seeds)
    lines = [
        f"| method (seeds {seeds}) | test free-run RMSE [V] | wall per fit [s] |",
        "|---|---|---|",
        f"| `identify.fit` ensemble ({len(runs[0]['members'])} members, median), median over seeds | **{np.median(ens_all):.3f}** "
        f"({' '.join(f'{v:.3f}' for v in ens_all)}) | {np.median([r['wall_s'] for r in runs]):.1f} "
        f"({min(r['wall_s'] for r in runs):.1f}-{max(r['wall_s'] for r in runs):.1f}) |",
        f"| its members: median [min, max] over all {len(mem_all)} | {np.median(mem_all):.3f} "
        f"[{np.min(mem_all):.3f}, {np.max(mem_all):.3f}] | {np.median([t for r in runs for t in r['member_wall_s']]):.2f} per member |",
        f"| ARX lags 5 (`NarxModel`, hidden 0, linear+tansig) | {arx_rmse:.3f} | {arx_wall:.3f} |",
        f"| narxnet defaults (`NarxModel.fit(u, y)`), median [min, max] | {np.median(nn):.3f} "
        f"[{np.min(nn):.3f}, {np.max(nn):.3f}] | {np.median(nn_wall):.2f} |",
    ]
    print("\n".join(lines))
    print(f"workers {args.workers}; the issue's targets: ensemble <= 0.30 V, member median <= 0.34 V, <= 60 s")
    if args.json:
        out = {
            "format": "servo-pendulum-bench-cascaded-tanks",
            "format_version": 1,
            "machine": machine_base(),
            "data": str(path),
            "workers": args.workers,
            "runs": runs,
            "ensemble_median": float(np.median(ens_all)),
            "members_median": float(np.median(mem_all)),
            "arx5": {"rmse": arx_rmse, "wall_s": arx_wall},
            "narxnet_defaults": {"rmse": nn, "wall_s": nn_wall},
            "table": "\n".join(lines),
        }
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
