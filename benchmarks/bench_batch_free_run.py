"""Many closed-loop free runs of a NARX surrogate at once: the Rust batch kernel against the same
network evaluated by torch at the same batch size (a benchmark, not a test).

Workload: B = 1,024 rollouts of the LSVF closed loop on the model's own predictions,
``u = sat(-K y_hat + w)``, T = 1,000 steps each (T - L predicted), every rollout with its own
excitation ``w`` (white, 5 V standard deviation, as the training data's) and its own start near
upright; K and the 24 V saturation are the training data's. Model: ``--model`` (a ``.npz`` written
by ``servo-pendulum train``), else the default one trained first (about 30 s).

Rows:
- Rust batch (``NarxModel.simulate_closed_loop_many``): blocks of 16 rollouts in vector lanes, one
  thread; with the portable tanh (the default) and with libm's (one call per value);
- torch, "the forward passes alone": per step only the network (normalise, Linear, tanh, Linear,
  plus the linear term, denormalise), the LSVF feedback and the delay-line shift, on (B, .)
  tensors on the CPU under ``torch.no_grad()``, float64 and float32, 2 threads (the machine's
  cores) and 1; its rollout is checked against the Rust one (largest absolute difference);
- Rust scalar loop: B sequential ``simulate_closed_loop`` calls, for reference.

Figures: rollout-steps per second (B (T - L) per run) and ns per rollout-step, median of
``--repeats`` runs. The Rust calls include the binding's argument checks and copies.

    python benchmarks/bench_batch_free_run.py --model /tmp/batch_model/model.npz [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_base, table, timed  # noqa: E402

from servo_pendulum.identify import NarxModel  # noqa: E402


def load_model(path: str | None) -> NarxModel:
    if path:
        return NarxModel.load(path)
    from servo_pendulum.cli import main as cli

    out = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    print(f"training the default model into {out} ...", file=sys.stderr)
    cli(["train", "--out", str(out)])
    return NarxModel.load(out / "model.npz")


def workload(model: NarxModel, batch: int, steps: int, seed: int = 0):
    """``(w (B, T, 1) [V], y_init (B, L, 4), u_init (B, L, 1) [V], K (1, 4), max_voltage [V])``."""
    dataset = model.provenance["dataset"]
    gain = np.atleast_2d(np.asarray(dataset["nominal_gain"], dtype=np.float64))
    max_voltage = float(dataset.get("max_voltage", 24.0))
    rng = np.random.default_rng(seed)
    lag = model.max_lag
    w = rng.normal(0.0, 5.0, size=(batch, steps, model.n_inputs))
    # Starts near upright, inside the training data's range: x [m], x_dot [m/s], theta [rad],
    # theta_dot [rad/s]. (From 0.05 rad and 0.2 rad/s the default surrogate's closed loop diverges.)
    spread = np.array([0.01, 0.03, 0.01, 0.05])
    y_init = rng.uniform(-1.0, 1.0, size=(batch, lag, model.n_outputs)) * spread
    u_init = np.zeros((batch, lag, model.n_inputs))
    return w, y_init, u_init, gain, max_voltage


class TorchLoop:
    """The model's closed loop in torch tensors: the regressor vector ``x`` (B, r) normalised, shifted
    each step by one gather, as the Rust kernel's delay lines are."""

    def __init__(self, model: NarxModel, dtype) -> None:
        import torch

        self.torch, self.dtype = torch, dtype
        st = model._net.state()
        r, s, o = len(model.regressor_sources), model.hidden, model.n_outputs
        wts = np.asarray(st["weights"])
        width = s + 1 + (r if model.linear else 0)
        hidden = wts[: s * (r + 1)].reshape(s, r + 1)
        out = wts[s * (r + 1) :].reshape(o, width)
        t = lambda a: torch.tensor(np.ascontiguousarray(a), dtype=dtype)  # noqa: E731
        self.w1, self.b1 = t(hidden[:, :r].T), t(hidden[:, r])  # (r, S), (S,)
        self.w2, self.b2 = t(out[:, :s].T), t(out[:, s])  # (S, O), (O,)
        self.lin = t(out[:, s + 1 :].T) if model.linear else None  # (r, O)

        def gain_offset(lo, hi):
            lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
            span = hi - lo
            ok = (span > 0) & np.isfinite(span)
            g = np.where(ok, 2.0 / np.where(ok, span, 1.0), 1.0)
            return g, np.where(ok, -1.0 - g * lo, 0.0)

        self.gu, self.ou = (t(v) for v in gain_offset(st["input_min"], st["input_max"]))
        self.gy, self.oy = (t(v) for v in gain_offset(st["output_min"], st["output_max"]))
        self.gy_np, self.oy_np = gain_offset(st["output_min"], st["output_max"])
        self.gu_np, self.ou_np = gain_offset(st["input_min"], st["input_max"])
        # Shift: the next regressor vector is cat([x, u_n(k), y_n(k)])[:, src].
        sources = model.regressor_sources
        nu = model.n_inputs
        src = []
        for kind, delay, ch in sources:
            if delay == 1:
                src.append(r + ch if kind == "u" else r + nu + ch)
            else:
                src.append(sources.index((kind, delay - 1, ch)))
        self.src = torch.tensor(src, dtype=torch.long)
        self.sources, self.lag, self.increment = sources, model.max_lag, model.increment
        self.last = torch.tensor([sources.index(("y", 1, c)) for c in range(o)]) if model.increment else None

    def start(self, y_init: np.ndarray, u_init: np.ndarray):
        """The regressor vectors at k = L from the first L rows (physical)."""
        lag = self.lag
        yn = self.gy_np * y_init[:, :lag] + self.oy_np
        un = self.gu_np * u_init[:, :lag] + self.ou_np
        cols = [(un if kind == "u" else yn)[:, lag - delay, ch] for kind, delay, ch in self.sources]
        return self.torch.tensor(np.stack(cols, axis=1), dtype=self.dtype)

    def run(self, w, x, gain, max_voltage: float):
        """``w`` (B, T, n_u) tensor; returns ``(y (B, T - L, n_y), u (B, T - L, n_u))`` tensors."""
        torch = self.torch
        batch, steps, nu = w.shape
        lag = self.lag
        y_out = torch.empty((batch, steps - lag, self.b2.shape[0]), dtype=self.dtype)
        u_out = torch.empty((batch, steps - lag, nu), dtype=self.dtype)
        kt = gain.T.contiguous()
        with torch.no_grad():
            for k in range(lag, steps):
                a = torch.tanh(torch.addmm(self.b1, x, self.w1))
                yn = torch.addmm(self.b2, a, self.w2)
                if self.lin is not None:
                    yn = yn.addmm_(x, self.lin)
                if self.increment:
                    yn += x[:, self.last]
                y = (yn - self.oy) / self.gy
                u = torch.clamp(w[:, k] - y @ kt, -max_voltage, max_voltage)
                y_out[:, k - lag] = y
                u_out[:, k - lag] = u
                x = torch.cat([x, self.gu * u + self.ou, yn], dim=1)[:, self.src]
        return y_out, u_out


def rate(times: list[float], n: int) -> dict:
    med = statistics.median(times)
    return {"median_s": med, "best_s": min(times), "steps_per_s": n / med, "ns_per_step": med / n * 1e9}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", help="model .npz (default: train the default one first)")
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scalar-repeats", type=int, default=3)
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)

    import torch

    model = load_model(args.model)
    w, y_init, u_init, gain, vmax = workload(model, args.batch, args.steps)
    n = args.batch * (args.steps - model.max_lag)
    info = {
        **machine_base(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "model": repr(model),
        "batch": args.batch,
        "steps": args.steps,
        "rollout_steps_per_run": n,
        "load_average_before": os.getloadavg(),
    }
    print(json.dumps(info))

    results: dict[str, dict] = {}
    rust = {}
    for tanh in ("portable", "libm"):

        def call(tanh=tanh):
            return model.simulate_closed_loop_many(w, y_init, u_init, gain, max_voltage=vmax, tanh=tanh)

        call()  # warm-up
        times, out = [], None
        for _ in range(args.repeats):
            dt, out = timed(call)
            times.append(dt)
        rust[tanh] = out
        results[f"Rust batch, {tanh} tanh"] = {**rate(times, n), "threads": 1, "dtype": "float64"}
    y_ref, u_ref = rust["portable"]
    results["Rust batch, libm tanh"]["max_abs_diff_y"] = float(np.abs(rust["libm"][0] - y_ref).max())
    results["Rust batch, portable tanh"]["max_abs_diff_y"] = 0.0
    finite = np.isfinite(y_ref).all()
    print(
        f"Rust rollouts finite: {finite}; largest |theta| {np.abs(y_ref[..., 2]).max():.4f} rad, "
        f"saturated fraction {np.mean(np.abs(u_ref) >= vmax):.3f}"
    )

    # The scalar loop: B calls.
    def scalar():
        return [
            model.simulate_closed_loop(w[b], y_init[b], u_init[b], gain, max_voltage=vmax) for b in range(args.batch)
        ]

    times = []
    for _ in range(args.scalar_repeats):
        dt, out = timed(scalar)
        times.append(dt)
    y_scalar = np.stack([o[0] for o in out])
    results["Rust scalar loop (B simulate_closed_loop calls)"] = {
        **rate(times, n),
        "threads": 1,
        "dtype": "float64",
        "max_abs_diff_y": float(np.abs(y_scalar - y_ref).max()),
    }

    for dtype, name in ((torch.float64, "float64"), (torch.float32, "float32")):
        loop = TorchLoop(model, dtype)
        wt = torch.tensor(w, dtype=dtype)
        x0 = loop.start(y_init, u_init)
        kt = torch.tensor(gain, dtype=dtype)
        for threads in (2, 1):
            torch.set_num_threads(threads)
            loop.run(wt, x0, kt, vmax)  # warm-up
            times = []
            for _ in range(args.repeats):
                dt, out = timed(lambda: loop.run(wt, x0, kt, vmax))
                times.append(dt)
            y_t = out[0].double().numpy()
            results[f"torch {name}, {threads} thread{'s' if threads > 1 else ''}"] = {
                **rate(times, n),
                "threads": threads,
                "dtype": name,
                "max_abs_diff_y": float(np.abs(y_t - y_ref).max()),
            }

    base = results["Rust batch, portable tanh"]["median_s"]
    rows = []
    for label, r in results.items():
        rows.append(
            [
                label,
                f"{r['median_s'] * 1e3:.1f}",
                f"{r['steps_per_s'] / 1e6:.2f}",
                f"{r['ns_per_step']:.1f}",
                f"{r['median_s'] / base:.2f}",
                f"{r['max_abs_diff_y']:.1e}",
            ]
        )
    headers = [
        "implementation",
        "ms per run",
        "M rollout-steps/s",
        "ns per rollout-step",
        "time / Rust batch",
        "max abs diff from Rust batch",
    ]
    info["load_average_after"] = os.getloadavg()
    print(
        f"\nload average before {info['load_average_before']}, after {info['load_average_after']}"
        " (a busy core stalls torch's 2-thread parallel regions: compare its 1-thread rows)"
    )
    print()
    print(table(headers, rows))
    print()
    print("| " + " | ".join(headers) + " |")
    print("|" + "---|" * len(headers))
    for row in rows:
        print("| " + " | ".join(row) + " |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "format": "servo-pendulum-bench-batch-free-run",
                    "format_version": 1,
                    "machine": info,
                    "results": results,
                },
                f,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
