"""What an unknown amplifier offset costs a perfect model of the rig (issue 12's "judge against
the right ceiling"; docs/rig.md, "An amplifier offset").

The hidden IP02 rig of ``experiments/rig_identification.py`` with an amplifier offset of 0,
1e-4, 1e-3 and 1e-2 V (``RigConfig(voltage_offset=...)``). Test records as there (20 s, seeds
101.., the first three that stay up, at 3 and 5 V). The perfect model is the ceiling of that
experiment: the rig's own equations (true parameters, friction, delay, estimator) with continuous
positions and no offset, run in the same closed loop on each record's excitation; the fit of the
true x and theta [%]. With the offset known to it too (the ceiling of a model that has it), for
comparison.

    python experiments/rig_offset.py      # about a minute
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import rig_identification as ri  # noqa: E402

from servo_pendulum import identify, rig  # noqa: E402
from servo_pendulum.identify import rig_replay  # noqa: E402

OFFSETS_V = (0.0, 1e-4, 1e-3, 1e-2)


def records(true_rig, volts: float, first_seed: int = 101, n: int = 3):
    truth, _ = ri.CASES["ip02"]
    out, seed = [], first_seed
    while len(out) < n and seed < first_seed + 30:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", identify.FallWarning)
            d = identify.collect(
                20.0, preset="quanser-ip02", dt=ri.DT, noise_std=volts, gain=ri.GAIN, rig=true_rig, seed=seed, **truth
            )
        if not d.metadata["falls"]:
            out.append(d)
        seed += 1
    return out


def main() -> int:
    t0 = time.perf_counter()
    truth, base = ri.CASES["ip02"]
    print("| offset [V] | 3 V: model without it | 3 V: with it | 5 V: without | 5 V: with |")
    print("|---|---|---|---|---|")
    for offset in OFFSETS_V:
        true_rig = rig.rig_config({**base.as_dict(), "voltage_offset": offset})
        blind = rig_replay.exact_positions(rig.rig_config({**base.as_dict(), "voltage_offset": 0.0}))
        aware = rig_replay.exact_positions(true_rig)
        cells = []
        for volts in (3.0, 5.0):
            recs = records(true_rig, volts)
            for model_rig in (blind, aware):
                fits = []
                for r in recs:
                    states, _, _ = rig_replay.closed_loop(truth, model_rig, ri.GAIN, r.w[:, 0], r.truth[0], dt=ri.DT)
                    fits.append(rig_replay.judge(r, states))
                f = np.array(fits)
                cells.append(f"{f[:, 0].mean():.1f} / {f[:, 1].mean():.1f}")
        print(f"| {offset:g} | " + " | ".join(cells) + " |", flush=True)
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
