"""Identify a hidden rig from its logs: the figures in docs/rig.md ("The experiment").

The hidden true rig: the Quanser IP02 preset with every parameter perturbed (``rig.true_rig(seed=1)``,
the default spreads), on the IP02-like rig (``rig.IP02``: its encoders, Quanser's 10 Hz filtered
differentiator, one sample of delay, dry friction 0.5 N and 1e-3 N m), sampled at 500 Hz, held up by
the LSVF designed on the nominal preset. The identifier sees only the logs: three minutes (3 x 60 s)
of commands and observations at 5 V white excitation. Every model is judged in closed loop on test
records it never saw (20 s each, seeds 101.., the first three that stay up, at 3 V and at 5 V): the
same excitation, the same LSVF acting on what the model gives it, the fit of the TRUE x and theta.

Models: the ceiling (the rig's own equations with continuous positions), the datasheet (the nominal
preset, no friction, no delay), the calibrated simulator (``identify.calibrate`` on the log),
least-squares ARX (lags 6, the NARX recipe's) and the NARX surrogate (``identify.fit_rig``). Recipe choices were made
on validation records (seeds 201..), never on these test records.

    python experiments/rig_identification.py [--case ip02|rough] [--json runs/rig.json]

``--case rough``: a second hidden rig the recipes were not tuned on (``CASES``). About 6 minutes a
case on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np

from servo_pendulum import control, identify, rig
from servo_pendulum.identify import rig_replay
from servo_pendulum.identify.calibrate import combinations_of
from servo_pendulum.identify.rig_fit import fit_rig

DT = 0.002
NOMINAL = control.resolve_params("quanser-ip02")
GAIN = control.lsvf_gain("quanser-ip02")
#: The hidden rigs: (true parameters, true rig). "ip02" is the module docstring's; "rough" a rig
#: the recipes were not tuned on: another parameter draw, a first-order estimator at 8 Hz (50 rad/s,
#: as TU Darmstadt's quanser_robots filters), 1.5 samples of delay, twice the dry friction and a
#: pendulum encoder zeroed 2 mrad off.
CASES = {
    "ip02": (rig.true_rig(seed=1), rig.IP02),
    "rough": (
        rig.true_rig(seed=2),
        rig.RigConfig(
            estimator_order=1, estimator_cutoff_hz=8.0, delay_samples=1.5, cart_coulomb=1.0, pivot_coulomb=2e-3,
            theta_offset=2e-3,
        ),
    ),
}  # fmt: skip


def known(true_rig: rig.RigConfig) -> rig.RigConfig:
    """What the identifier is told of a rig: its encoders and estimator (the user's own controller),
    not its friction, delay or the encoder's zero (``rig.sensors_only``)."""
    return rig.sensors_only(true_rig)


def log(case: str, duration_s: float, volts: float, seed: int, episodes: int = 1) -> identify.Dataset:
    """A log of hidden rig ``case``: ``episodes`` of ``duration_s`` [s] at ``volts`` [V] of excitation."""
    truth, true_rig = CASES[case]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", identify.FallWarning)
        return identify.collect(
            duration_s, preset="quanser-ip02", dt=DT, noise_std=volts, gain=GAIN, rig=true_rig, seed=seed,
            episodes=episodes, **truth,
        )  # fmt: skip


def records(case: str, volts: float, first_seed: int, n: int = 3) -> list[identify.Dataset]:
    """The first ``n`` records from ``first_seed`` on that stay up for 20 s."""
    out, seed = [], first_seed
    while len(out) < n:
        d = log(case, 20.0, volts, seed)
        if not d.metadata["falls"]:
            out.append(d)
        seed += 1
    return out


def simulator(params, rig_cfg):
    def run(test):
        s, _, _ = rig_replay.closed_loop(
            params, rig_replay.exact_positions(rig_cfg), GAIN, test.w[:, 0], test.truth[0], dt=DT
        )
        return rig_replay.judge(test, s)

    return run


def print_fits(volts: float, name: str, fits, digits: int) -> None:
    """One model's row of an experiment: its mean closed-loop fit x / theta [%] over the records
    at `volts` V excitation, then each record's."""
    f = np.array(fits)
    mean_x, mean_theta = f[:, 0].mean(), f[:, 1].mean()
    print(
        f"{volts:g} V | {name} | {mean_x:.{digits}f} / {mean_theta:.{digits}f} | per record "
        f"{np.round(f, digits).tolist()}",
        flush=True,
    )


def single_model(log: identify.Dataset, path=None):
    """The experiments' observation model: member 0 of the model saved at `path` (a single
    model is itself), else `fit_rig` on `log` with its defaults (one member)."""
    if path is not None:
        model = identify.load_model(path)
        return model.members[0] if hasattr(model, "members") else model
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fit_rig(log, GAIN)


def surrogate(model):
    if hasattr(model, "members"):  # an ensemble: its consensus, as the surrogate env steps it
        from servo_pendulum.workflow_rig import closed_loop_surrogate

        return lambda test: rig_replay.judge(test, closed_loop_surrogate(model, test, GAIN, 24.0))

    def run(test):
        lag = model.max_lag
        y_hat, _ = model.simulate_closed_loop(test.w[:, 0], test.y[:lag], test.u[:lag], GAIN, max_voltage=24.0)
        return rig_replay.judge(test, np.vstack([test.y[:lag], y_hat]))

    return run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", help="write the figures here")
    parser.add_argument("--case", choices=sorted(CASES), default="ip02", help="the hidden rig (default ip02)")
    parser.add_argument(
        "--episodes", type=int, default=3, help="60 s training episodes (default 3; falls cut them short)"
    )
    parser.add_argument(
        "--members", type=int, default=1, help="fit_rig models (> 1: an ensemble, judged as the surrogate env steps it)"
    )
    args = parser.parse_args()
    case = args.case
    truth_params, true_rig = CASES[case]
    told = known(true_rig)
    t0 = time.time()
    train = log(case, 60.0, 5.0, seed=3, episodes=args.episodes)
    print(f"training log: {len(train)} samples ({len(train) * DT:.0f} s), {len(train.metadata['falls'])} falls")
    timings = {}
    t = time.time()
    cal = identify.calibrate(train, preset="quanser-ip02", rig=told)
    timings["calibrate_s"] = time.time() - t
    t = time.time()
    arx = identify.NarxModel.fit_dataset(
        train, input_lags=6, output_lags=6, hidden=0, structure="linear+tansig", division="none", max_epochs=0
    )
    timings["arx_s"] = time.time() - t
    t = time.time()
    narx = fit_rig(train, GAIN, members=args.members)
    timings["fit_rig_s"] = time.time() - t
    models = {
        "ceiling: the rig's equations, continuous positions": simulator(truth_params, true_rig),
        "datasheet (nominal preset, no friction, no delay)": simulator(NOMINAL, told),
        "calibrated simulator (identify.calibrate)": simulator(cal.params, cal.rig),
        "ARX, lags 6 (least squares)": surrogate(arx),
        "NARX surrogate (identify.fit_rig)": surrogate(narx),
    }
    results: dict = {"case": case, "timings_s": timings, "models": {}}
    print("\n| model | 3 V: fit x / theta [%] | 5 V: fit x / theta [%] |")
    print("|---|---|---|")
    tests = {v: records(case, v, 101) for v in (3.0, 5.0)}
    for name, run in models.items():
        cells, entry = [], {}
        for volts, recs in tests.items():
            fits = np.array([run(r) for r in recs])
            entry[f"{volts:g}V"] = fits.tolist()
            cells.append(f"{fits[:, 0].mean():.1f} / {fits[:, 1].mean():.1f}")
        results["models"][name] = entry
        print(f"| {name} | {cells[0]} | {cells[1]} |")
    truth = combinations_of(truth_params, true_rig)
    print("\nCalibration against the hidden truth:\n")
    print(cal.report(truth))
    results["calibration"] = {"combinations": cal.combinations, "std": cal.std, "truth": truth}
    print(
        f"\n{time.time() - t0:.0f} s in all; calibrate {timings['calibrate_s']:.0f} s, fit_rig {timings['fit_rig_s']:.0f} s"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
