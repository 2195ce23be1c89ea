"""Cost of the multi-step (free-run) refinement per epoch against the series-parallel epoch
(a benchmark, not a test).

Data: ``collect_wide(120, seed=0)`` (the surrogate training recipe; about 10,000 samples) on the
paper preset. Model: the linear+tansig network with lags 1 (r = 5 regressors, 4 outputs).
For each hidden size, one series-parallel fit (``NarxModel.fit_dataset``) and refinements of the
same start over windows of H steps (open loop, and closed loop with the LSVF on the predictions),
each forced to run ``EPOCHS`` epochs (``min_grad=0``, ``max_fail`` large). Time per epoch is
``(t_N - t_1) / (N - 1)`` from the ``progress`` callback's timestamps, so epoch 0's set-up is left
out, best of two runs; an epoch is the damped solve(s), trial evaluation, normal equations and validation pass.
The series-parallel epoch forms J'J from packed products without J; the refinement forms J by
forward sensitivities (each window's H steps carry an O x P sensitivity through the fed-back
regressors) and accumulates J'J block by block on two threads.

    python benchmarks/bench_surrogate.py            # about two minutes
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_base, table  # noqa: E402

from servo_pendulum.identify import NarxModel, collect_wide  # noqa: E402

EPOCHS = 12


def per_epoch(run, repeats: int = 2) -> tuple[float, int]:
    """Best over ``repeats`` runs of the time per epoch (noise on a shared VM only adds time)."""
    best, n = float("inf"), 0
    for _ in range(repeats):
        stamps: list[float] = []

        def progress(epoch, *rest):
            stamps.append(time.perf_counter())
            return True

        run(progress)
        n = len(stamps)
        best = min(best, (stamps[-1] - stamps[0]) / max(n - 1, 1))
    return best, n


def main() -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = collect_wide(120.0, seed=0)
    info = machine_base()
    print(f"machine: {info['cpu']}, {info['logical_cpus']} logical CPUs")
    print(f"data: collect_wide(120, seed=0): {len(data)} samples in {data.n_episodes} episodes\n")
    rows = []
    for hidden in (10, 30):
        fit = dict(
            input_lags=1,
            output_lags=1,
            hidden=hidden,
            structure="linear+tansig",
            normalization="standard",
            min_grad=0.0,
            max_fail=10**6,
        )
        sp, n_sp = per_epoch(lambda cb: NarxModel.fit_dataset(data, max_epochs=EPOCHS, progress=cb, **fit))
        base = NarxModel.fit_dataset(data, max_epochs=20, **fit)
        rows.append(
            [f"hidden {hidden} (P = {base.n_params}): series-parallel", f"{sp * 1e3:.2f}", "1.0", str(n_sp - 1)]
        )
        for horizon, closed in ((10, False), (50, False), (50, True)):
            kw = dict(horizon=horizon, max_epochs=EPOCHS, min_grad=0.0, max_fail=10**6, closed_loop=closed)
            t, n = per_epoch(lambda cb: base.refine_dataset(data, progress=cb, **kw))
            loop = "closed" if closed else "open"
            rows.append(
                [
                    f"hidden {hidden}: refinement H = {horizon} ({loop} loop)",
                    f"{t * 1e3:.2f}",
                    f"{t / sp:.1f}",
                    str(n - 1),
                ]
            )
    print(table(["what", "ms per epoch", "x series-parallel", "epochs timed"], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
