"""Outputs of a rig surrogate: measured positions only, or the rig's observation (positions and the
estimator's velocities)? The comparison behind ``identify.fit_rig``'s choice (docs/rig.md, "A
surrogate from the rig's measurements alone").

The IP02 rig and log of ``experiments/rig_identification.py`` (3 x 60 s at 5 V, seed 3). Models:

- **positions only**: a NARX of x and theta alone (lags 6, a tansig layer of 10 beside the linear
  term, 50 one-step epochs, then ``refine`` on open-loop windows of 10, 50 and 200 samples driven by
  the logged commands: the trainer cannot put the estimator inside a closed-loop refinement). In
  closed loop the rig's own estimator (``RigConfig.estimate_velocities``, what the rig's controller
  computes) turns its positions into velocities for the LSVF.
- **positions only, ARX**: the same lags, least squares.
- **the observation** (``fit_rig``'s choice): ``fit_rig`` as shipped (closed-loop refinement),
  the LSVF on its outputs.

Judged as every rig model is: in closed loop on the validation records (seeds 201.., 20 s, the
first three that stay up; never the test seeds), the fit of the TRUE x and theta [%].

    python experiments/rig_positions_only.py [--model runs/rig_ens5.npz]

``--model``: take member 0 of a saved ``fit_rig(members=...)`` ensemble (the default ``fit_rig``
model: seed 0 on the same log) instead of fitting it again.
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
POSITIONS = [0, 2]


def fit_positions(log, hidden: int) -> identify.NarxModel:
    """A positions-only NARX (``hidden`` 0: ARX) trained one step ahead, then refined open loop."""
    y = log.y[:, POSITIONS]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = identify.NarxModel.fit(
            log.u, y, episode=log.episode, input_lags=LAGS, output_lags=LAGS, hidden=hidden,
            structure="linear+tansig", normalization="standard", division="none",
            max_epochs=ONE_STEP_EPOCHS if hidden else 0, seed=0, dt=log.dt,
        )  # fmt: skip
        if hidden:
            for horizon, epochs in CURRICULUM[:3]:
                model = model.refine(log.u, y, episode=log.episode, horizon=horizon, stride=horizon, max_epochs=epochs)
    return model


def closed_loop_positions(model, record, rig_cfg) -> np.ndarray:
    """``model`` of the positions in the rig's loop: the rig's estimator on its positions, the LSVF
    on those, the record's excitation. States (T, 4) with the true velocities' places holding the
    estimates (only x and theta are judged)."""
    gain, vmax, L = np.asarray(ri.GAIN), 24.0, model.max_lag
    T = len(record.w)
    pos = np.zeros((T, 2))
    pos[:L] = record.y[:L][:, POSITIONS]
    u = np.zeros((T, 1))
    u[:L] = record.u[:L]
    vel = np.zeros((T, 2))
    vel[:L] = record.y[:L][:, [1, 3]]
    for k in range(L - 1, T - 1):
        # the command at k from what the controller sees at k, then the model's positions at k + 1
        seen = np.array([pos[k, 0], vel[k, 0], pos[k, 1], vel[k, 1]])
        u[k] = np.clip(record.w[k, 0] - gain @ seen, -vmax, vmax)
        p = model.predict(u[k + 1 - L : k + 2], pos[k + 1 - L : k + 2])
        pos[k + 1] = p[-1]
        if not np.all(np.isfinite(pos[k + 1])) or np.abs(pos[k + 1]).max() > 10.0:
            pos[k + 1 :] = np.nan
            break
        vel[k + 1] = rig_cfg.estimate_velocities(np.ascontiguousarray(pos[: k + 2]), record.dt)[-1]
    return np.column_stack([pos[:, 0], vel[:, 0], pos[:, 1], vel[:, 1]])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, default=None)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    _, true_rig = ri.CASES[CASE]
    told = ri.known(true_rig)  # the estimator the user knows: their own controller's
    log = ri.log(CASE, 60.0, 5.0, seed=3, episodes=3)
    models = {
        "positions only, ARX lags 6": ("positions", fit_positions(log, 0)),
        f"positions only, NARX lags 6, {HIDDEN} tansig, open-loop refinement": (
            "positions",
            fit_positions(log, HIDDEN),
        ),
    }
    observation = ri.single_model(log, args.model)
    models["the observation (fit_rig)"] = ("observation", observation)
    print(f"models in {time.perf_counter() - t0:.0f} s")
    for volts in (3.0, 5.0):
        recs = ru.validation_records(volts)
        for name, (kind, model) in models.items():
            if kind == "positions":
                fits = [rig_replay.judge(r, closed_loop_positions(model, r, told)) for r in recs]
            else:
                fits = [ri.surrogate(model)(r) for r in recs]
            ri.print_fits(volts, name, fits, 1)
    print(f"{time.perf_counter() - t0:.0f} s in all")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
