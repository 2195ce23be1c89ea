"""A hybrid of the rig: the calibrated simulator plus a NARX on its residual, against the calibrated
simulator alone and the black-box surrogate (issue 12, item 3; docs/rig.md, "The hybrid").

The IP02 rig and log of ``experiments/rig_identification.py`` (3 x 60 s at 5 V, seed 3). The
hybrid is the parallel kind: the calibrated simulator (``identify.calibrate`` on the log) runs in
the rig's closed loop on the log's excitation, and a NARX learns what it misses, the residual
``y_log - y_sim`` of the four observed signals, from the simulator's own observation and the
excitation (inputs ``[w, y_sim]``, lags 6, a tansig layer of 10 beside the linear term, one step
then open-loop refinement over windows of 10, 50 and 200 samples: the residual model runs free
on its own past residuals). On a record, the simulator runs on its excitation, the residual model
on the simulator's run, and the hybrid's x and theta are their sum. The LSVF acts on the
simulator's observation, not on the sum: the correction is an output correction.

Judged as every rig model is: in closed loop on the validation records (seeds 201.., 20 s, the
first three that stay up; never the test seeds), the fit of the TRUE x and theta [%].

    python experiments/rig_hybrid.py [--model runs/rig_ens5.npz]

``--model``: the black-box row from member 0 of a saved ``fit_rig`` ensemble (else it is fitted).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import rig_identification as ri  # noqa: E402
import rig_uncertainty as ru  # noqa: E402

from servo_pendulum import identify  # noqa: E402
from servo_pendulum.identify import rig_replay  # noqa: E402
from servo_pendulum.identify.rig_fit import CURRICULUM, HIDDEN, LAGS, ONE_STEP_EPOCHS  # noqa: E402

CASE = "ip02"


def simulate(cal, record) -> tuple[np.ndarray, np.ndarray]:
    """The calibrated simulator in the rig's loop on ``record``'s excitation, from its first
    observation (the truth is not known to a user): its true states and its observations (T, 4)."""
    states, observed, _ = rig_replay.closed_loop(
        cal.params, cal.rig, ri.GAIN, record.w[:, 0], record.y[0], dt=record.dt
    )
    return states, observed


def residual_inputs(record, sim: np.ndarray) -> np.ndarray:
    return np.column_stack([record.w[:, :1], sim])


def fit_residual(log, cal) -> identify.NarxModel:
    inputs, residuals, episode = [], [], []
    for i, ep in enumerate(log.episodes()):
        _, sim = simulate(cal, ep)
        inputs.append(residual_inputs(ep, sim))
        residuals.append(ep.y - sim)
        episode.append(np.full(len(ep), i))
    u, e, ep_ids = np.vstack(inputs), np.vstack(residuals), np.concatenate(episode)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = identify.NarxModel.fit(
            u, e, episode=ep_ids, input_lags=LAGS, output_lags=LAGS, hidden=HIDDEN, structure="linear+tansig",
            normalization="standard", division="none", max_epochs=ONE_STEP_EPOCHS, seed=0, dt=log.dt,
        )  # fmt: skip
        for horizon, epochs in CURRICULUM[:3]:
            model = model.refine(u, e, episode=ep_ids, horizon=horizon, stride=horizon, max_epochs=epochs)
    return model


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, default=None)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    _, true_rig = ri.CASES[CASE]
    log = ri.log(CASE, 60.0, 5.0, seed=3, episodes=3)
    cal = identify.calibrate(log, preset="quanser-ip02", rig=ri.known(true_rig))
    t_cal = time.perf_counter() - t0
    residual = fit_residual(log, cal)
    t_res = time.perf_counter() - t0 - t_cal
    black = ri.single_model(log, args.model)
    print(f"calibrated in {t_cal:.0f} s, residual model in {t_res:.0f} s")
    L = residual.max_lag
    for volts in (3.0, 5.0):
        rows: dict[str, list] = {
            "calibrated simulator, its true state": [],
            "calibrated simulator, its observation": [],
            "hybrid: the observation + NARX residual": [],
            "NARX (fit_rig)": [],
        }
        for r in ru.validation_records(volts):
            states, sim = simulate(cal, r)
            e_hat = residual.simulate(residual_inputs(r, sim), r.y[:L] - sim[:L])
            hybrid = sim.copy()
            hybrid[L:] += e_hat
            rows["calibrated simulator, its true state"].append(rig_replay.judge(r, states))
            rows["calibrated simulator, its observation"].append(rig_replay.judge(r, sim))
            rows["hybrid: the observation + NARX residual"].append(rig_replay.judge(r, hybrid))
            rows["NARX (fit_rig)"].append(ri.surrogate(black)(r))
        for name, fits in rows.items():
            ri.print_fits(volts, name, fits, 2)
    print(f"{time.perf_counter() - t0:.0f} s in all")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
