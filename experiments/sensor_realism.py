"""How the surrogate recipe fares on measured rather than true states (the figures in
docs/surrogates.md, "With a real sensor"). An experiment, not a test; about 3 minutes on 2 cores.

Training data: ``collect_wide(120, seed=0)`` with the sensor model of ``collect`` (the LSVF acts on
the measured state, which is what is recorded): the Quanser IP02's encoder quantisation
(22.75 um, 2 pi/4096 rad), white noise on the velocities (1 mm/s, 0.01 rad/s), or both. Test
data: ``collect(20, seed=1000)`` at 5 V with the true state, so every model is judged against
the plant. Reported: closed-loop free-run fit per state [%] of least-squares ARX (lags 1), the
linear+tansig network (lags 1, standardised errors, 300 epochs), and that network refined over
50-step windows open loop, closed loop, and closed loop over the curriculum 5, 20, 50 (40 epochs
a stage, no validation stop), with the spectral radius of the refined model's closed loop.

    python experiments/sensor_realism.py
"""

from __future__ import annotations

import warnings

from servo_pendulum.identify import IP02_ENCODER_QUANTIZATION, NarxModel, collect, collect_wide, stability
from servo_pendulum.identify.surrogate import closed_loop_fit

SENSORS = {
    "IP02 encoders": dict(quantization=IP02_ENCODER_QUANTIZATION),
    "velocity noise 1 mm/s, 0.01 rad/s": dict(measurement_noise=[0.0, 1e-3, 0.0, 1e-2]),
    "both": dict(quantization=IP02_ENCODER_QUANTIZATION, measurement_noise=[0.0, 1e-3, 0.0, 1e-2]),
}


def main() -> int:
    warnings.simplefilter("ignore")
    test = collect(20.0, seed=1000)
    gain = test.metadata["gain"]
    fmt = lambda fits: " / ".join(f"{v:.2f}" for v in fits)  # noqa: E731
    print("| sensor | model | closed-loop fit x / x_dot / theta / theta_dot % | rho |")
    print("|---|---|---|---|")
    for label, sensor in SENSORS.items():
        data = collect_wide(120.0, seed=0, **sensor)
        arx = NarxModel.fit_dataset(
            data, input_lags=1, output_lags=1, hidden=0, structure="linear+tansig", division="none", max_epochs=0
        )
        net = NarxModel.fit_dataset(
            data,
            input_lags=1,
            output_lags=1,
            hidden=10,
            structure="linear+tansig",
            normalization="standard",
            min_grad=0.0,
            max_epochs=300,
        )
        rows = [("ARX", arx), ("linear+tansig", net)]
        for name, horizon, closed in (
            ("refined open loop H=50", 50, False),
            ("refined closed loop H=50", 50, True),
            ("refined closed loop 5, 20, 50", (5, 20, 50), True),
        ):
            rows.append(
                (
                    name,
                    net.refine_dataset(
                        data, horizon=horizon, closed_loop=closed, max_epochs=40, min_grad=0.0, max_fail=1000
                    ),
                )
            )
        for name, m in rows:
            rho = stability.model_spectral_radius(m, gain)
            print(f"| {label} | {name} | {fmt(closed_loop_fit(m, test))} | {rho:.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
