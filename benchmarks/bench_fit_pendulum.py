"""``identify.fit`` on the servo pendulum (issue 11, item 6) against ``servo-pendulum train``'s default surrogate.

Data: exactly what ``servo-pendulum train`` (defaults, seed 0) uses, built by the same function
(``workflow._train_data``): training ``collect_wide(120, seed=0)``, validation
``collect_wide(60, seed=500)``, the 5 V closed-loop test record ``collect(20, noise_std=5,
seed=1000)`` and the wide-range test data ``collect_wide(60, seed=1000)``.

The figure of item 6 is the one ``train`` reports and the docs quote (">= 99.99 % per state at
5 V over 20 s"): MATLAB ``compare``'s fit per state of the *closed-loop* free run on the test
record, the LSVF acting on the model's own predicted states, driven by the recorded excitation
``w`` (``identify.study.free_run``, ``identify.surrogate.closed_loop_fit``). A ``NarxEnsemble``
has an open-loop ``simulate`` only, so its closed-loop free run is computed here: every member's
``simulate_closed_loop`` from the ensemble's start (aligned with ``y[L:]``, L the largest lag),
then the step-wise median of the members' runs (as ``NarxEnsemble.simulate`` combines open-loop
runs); each member is also scored on its own. The ensemble's output bound is not applied in
closed loop (``runs_outside_bound`` counts the member runs that leave it).

Rows: the ``train`` default (``workflow.train_surrogate(TrainConfig())``: its chosen candidate and
ARX), ``identify.fit(episodes, dt=0.01, seed=s)`` with the episodes of the training data as a list
of ``(u, y)`` pairs, and the targeted variants of ``--variants`` (:data:`VARIANTS`: an
``identify.fit`` with ``configs=`` given, on all episodes or on those of at least 100 samples, to
see which of the recipe's choices costs what on this plant). Also reported: validation (worst
state) and wide-range closed-loop fit, each member's spectral radius at upright.

    python benchmarks/bench_fit_pendulum.py --json pendulum.json     # about 8 minutes on 2 cores
    python benchmarks/bench_fit_pendulum.py --variants none           # the default recipe only
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_base  # noqa: E402

from servo_pendulum import identify, workflow  # noqa: E402
from servo_pendulum.identify import NarxEnsemble, NarxModel, metrics, stability  # noqa: E402
from servo_pendulum.identify.study import episode_controls  # noqa: E402
from servo_pendulum.identify.surrogate import closed_loop_fit  # noqa: E402
from servo_pendulum.workflow_config import TrainConfig  # noqa: E402

STATES = ("x", "x_dot", "theta", "theta_dot")
#: Targeted variants: name -> (identify.fit keywords, shortest training episode kept [samples]).
VARIANTS: dict[str, tuple[dict, int]] = {
    # The recipe's hidden sizes at lags 1: is it the lags (capped at 2 by the 22-sample falls)?
    "lags1": ({"configs": [(1, 1, 3), (1, 1, 5), (1, 1, 5), (1, 1, 5)]}, 0),
    # train's surrogate structure (lags 1, hidden 10) through fit's curriculum.
    "lags1-hidden10": ({"configs": [(1, 1, 10)]}, 0),
    # Without the short uncontrolled episodes (13 of 106-900 samples kept of the 40) the horizons
    # are capped at 105 instead of 21 (10, 50, 105, 105): is it the short horizons?
    "long-episodes-lags1": ({"configs": [(1, 1, 3), (1, 1, 5), (1, 1, 5), (1, 1, 5)]}, 100),
    # Lags 2 with those long horizons: is it the lags? (The recipe itself on the long episodes,
    # lags 3-6 and P up to 299, had not finished after 5 minutes: not run here.)
    "long-episodes-lags2": ({"configs": [(2, 2, 5)], "members": 2}, 100),
}


def ensemble_closed_loop(ens: NarxEnsemble, data) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Closed-loop free runs of every member on every episode of ``data`` longer than the
    ensemble's L: ``(y (N, 4), runs (n_members, N, 4), median (N, 4), runs outside the bound)``,
    episodes stacked, each from ``y[L:]`` of its episode with its own gain and excitation."""
    L = ens.max_lag
    vmax = float(data.metadata.get("max_voltage", np.inf))
    ys, runs, outside = [], [], 0
    for ep, (w, k) in zip(data.episodes(), episode_controls(data)):
        if len(ep) <= L:
            continue
        per = []
        for m in ens.members:
            s = L - m.max_lag  # start the member so that its run is aligned with y[L:]
            y_hat, _ = m.simulate_closed_loop(w[s:], ep.y[s:], ep.u[s:], k, max_voltage=vmax)
            if ens.bound is not None and not (np.all(y_hat >= ens.bound[0]) and np.all(y_hat <= ens.bound[1])):
                outside += 1
            per.append(y_hat)
        ys.append(ep.y[L:])
        runs.append(np.stack(per))
    y = np.vstack(ys)
    r = np.concatenate(runs, axis=1)
    return y, r, np.median(r, axis=0), outside


def fits(y: np.ndarray, y_hat: np.ndarray) -> list[float]:
    if not np.all(np.isfinite(y_hat)):
        return [float("-inf")] * y.shape[1]
    return [float(v) for v in np.atleast_1d(metrics.fit_percent(y, y_hat))]


def score_ensemble(ens: NarxEnsemble, validation, test, wide, gain) -> dict:
    y, runs, med, outside = ensemble_closed_loop(ens, test)
    member_fits = [fits(y, r) for r in runs]
    worst = [min(f) for f in member_fits]
    out = {
        "test_fit": fits(y, med),
        "test_member_fits": member_fits,
        "test_member_worst_state": {
            "median": float(np.median(worst)),
            "min": float(np.min(worst)),
            "max": float(np.max(worst)),
        },
        "test_runs_outside_bound": outside,
    }
    yv, _, medv, _ = ensemble_closed_loop(ens, validation)
    out["validation_fit"] = fits(yv, medv)
    yw, _, medw, _ = ensemble_closed_loop(ens, wide)
    out["wide_fit"] = fits(yw, medw)
    rho = [stability.model_spectral_radius(m, gain) for m in ens.members]
    out["spectral_radius"] = {"median": float(np.median(rho)), "max": float(np.max(rho))}
    return out


def score_model(m: NarxModel, validation, test, wide, gain) -> dict:
    return {
        "test_fit": closed_loop_fit(m, test),
        "validation_fit": closed_loop_fit(m, validation),
        "wide_fit": closed_loop_fit(m, wide),
        "spectral_radius": {"median": stability.model_spectral_radius(m, gain)},
    }


def fmt(fit: list[float]) -> str:
    return " / ".join("diverged" if not np.isfinite(v) or v < -999 else f"{v:.3f}" for v in fit)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="identify.fit recipe seeds")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), help=f"of {list(VARIANTS)}, or none")
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    variants = [] if args.variants in (["none"], []) else args.variants
    unknown = set(variants) - set(VARIANTS)
    if unknown:
        raise SystemExit(f"unknown variants {sorted(unknown)}; known: {list(VARIANTS)}")

    with tempfile.TemporaryDirectory() as tmp:
        config = TrainConfig(out=Path(tmp), plot=False, progress=False)
        data, validation, test, wide, _, _ = workflow._train_data(config)
        t0 = time.perf_counter()
        run = workflow.train_surrogate(config)
        train_wall = time.perf_counter() - t0
        chosen = NarxModel.load(run.model_path)
        arx = NarxModel.load(Path(tmp) / "models" / "arx.npz")
        table = json.loads((Path(tmp) / "table.json").read_text())
    gain = np.asarray(test.metadata["gain"], dtype=np.float64)
    lens = [len(ep) for ep in data.episodes()]
    print(
        f"machine: {machine_base()['cpu']}; training data: {len(data)} samples in {data.n_episodes} episodes "
        f"({min(lens)}-{max(lens)} samples); test: {len(test) * test.dt:g} s at "
        f"{test.metadata.get('noise_std')} V"
    )
    rows = []
    r = score_model(chosen, validation, test, wide, gain)
    r.update(name=f"`servo-pendulum train` default ({run.chosen})", params=chosen.n_params, wall_s=train_wall)
    r["note"] = "wall: the whole train run (4 candidates, evaluation)"
    rows.append(r)
    r = score_model(arx, validation, test, wide, gain)
    r.update(name="ARX lags 1 (train's arx)", params=arx.n_params, wall_s=table["candidates"]["arx"]["train_seconds"])
    rows.append(r)
    print(f"{rows[0]['name']}: test {fmt(rows[0]['test_fit'])} %, {train_wall:.1f} s", flush=True)

    episodes = [(ep.u, ep.y) for ep in data.episodes()]
    jobs = [(f"`identify.fit` seed {s}", s, {}, 0) for s in args.seeds]
    jobs += [(f"`identify.fit` {v}", args.seeds[0], *VARIANTS[v]) for v in variants]
    for name, seed, kw, shortest in jobs:
        kept = [(u, y) for u, y in episodes if len(u) >= shortest]
        t0 = time.perf_counter()
        ens = identify.fit(kept, dt=data.dt, seed=seed, **kw)
        wall = time.perf_counter() - t0
        r = score_ensemble(ens, validation, test, wide, gain)
        r.update(
            name=name,
            seed=seed,
            options={k: v for k, v in kw.items()},
            training_episodes=len(kept),
            members=ens.n_members,
            params=int(np.median([m.n_params for m in ens.members])),
            wall_s=wall,
            member_wall_s=float(np.median(ens.provenance["member_wall_s"])),
            configs=ens.provenance["configs"],
            config_note=ens.provenance["config_note"],
            horizons=sorted({tuple(h) for h in ens.provenance["member_horizons"]}),
        )
        rows.append(r)
        print(
            f"{name}: test {fmt(r['test_fit'])} %, members' worst state median / min / max "
            f"{fmt(list(r['test_member_worst_state'].values()))}, "
            f"configs {r['configs']} ({r['config_note']}), horizons {r['horizons']}, {wall:.1f} s",
            flush=True,
        )

    head = "| model | members | params | 5 V closed-loop fit x / x_dot / theta / theta_dot % | val worst state % | wide fit theta % | rho | wall s |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rho = r["spectral_radius"]
        rho_s = f"{rho['median']:.4f}" + (f" (max {rho['max']:.4f})" if "max" in rho else "")
        lines.append(
            f"| {r['name']} | {r.get('members', 1)} | {r['params']} | {fmt(r['test_fit'])} | "
            f"{fmt([min(r['validation_fit'])])} | {fmt([r['wide_fit'][2]])} | {rho_s} | {r['wall_s']:.1f} |"
        )
    print("\n".join(lines))
    print(f"plant's closed-loop spectral radius at upright: {table['plant_spectral_radius']:.4f}")
    if args.json:
        out = {
            "format": "servo-pendulum-bench-fit-pendulum",
            "format_version": 1,
            "machine": machine_base(),
            "training_samples": len(data),
            "training_episodes": data.n_episodes,
            "episode_samples": [min(lens), max(lens)],
            "plant_spectral_radius": table["plant_spectral_radius"],
            "train_table": table["candidates"],
            "rows": rows,
            "table": "\n".join(lines),
        }
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
