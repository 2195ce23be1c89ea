"""Why refinement of a badly unstable network needs a horizon curriculum (the figures in
docs/surrogates.md and the ``NarxModel.refine`` docstring). An experiment, not a test; about a
minute on 2 cores.

The paper's network (lags 2, errors in target units, hidden 10, 1000 epochs) on
``collect_wide(120, seed=1)``, then refined on closed-loop windows (the LSVF on the predictions,
the recorded excitation), 100 epochs a stage, either at H = 50 alone or over the curriculum
5, 20, 50. Judged on ``collect(20, seed=1001)`` at 5 V: closed-loop free-run fit per state [%]
and the spectral radius of the closed loop at upright (the plant: 0.978).

    python experiments/curriculum.py
"""

from __future__ import annotations

import time
import warnings

from servo_pendulum.identify import NarxModel, collect, collect_wide, stability
from servo_pendulum.identify.surrogate import closed_loop_fit


def main() -> int:
    warnings.simplefilter("ignore")
    data = collect_wide(120.0, seed=1)
    test = collect(20.0, seed=1001)
    gain = test.metadata["gain"]
    paper = NarxModel.fit_dataset(data, input_lags=2, output_lags=2, hidden=10, seed=1, max_epochs=1000)
    show = lambda name, m, s: print(  # noqa: E731
        f"| {name} | {stability.model_spectral_radius(m, gain):.4f} | "
        + " / ".join(f"{v:.2f}" if v > -999 else "diverged" for v in closed_loop_fit(m, test))
        + f" | {s:.1f} |"
    )
    print("| model | rho | closed-loop fit x / x_dot / theta / theta_dot % | refine s |")
    print("|---|---|---|---|")
    show("paper", paper, 0.0)
    for name, horizon in (("refined, H = 50", 50), ("refined, curriculum 5, 20, 50", (5, 20, 50))):
        start = time.perf_counter()
        m = paper.refine_dataset(data, closed_loop=True, horizon=horizon, max_epochs=100, min_grad=0.0)
        show(name, m, time.perf_counter() - start)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
