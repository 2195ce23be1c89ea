"""Speed of the learned-model env beside the true env, both through ``gym.make`` (a benchmark, not a test).

What it measures, each figure the median of several interleaved repeats (A, B, A, B, ...; the
garbage collector off while timing):

1. ``gym.make("ServoPendulumSurrogate-v0", model=M)`` against ``gym.make("ServoPendulum-v0")``
   (25 repeats of 50,000 steps, the order reversed every other repeat; besides the ratio of
   medians, the median of each repeat's back-to-back ratio, the robust figure on a noisy VM),
   the same wrappers (TimeLimit only: both are registered with the checker and order enforcer
   off), driven by a fixed zero voltage and reset whenever an episode ends, resets counted; then
   both with ``controller="lsvf"`` (full 1000-step episodes). The surrogate twice: the default
   (the vector env's portable ``tanh``) and ``portable_math=False`` (libm's).
2. Where a step's time goes: ``env.unwrapped.step`` and the bare native core's ``step``, with
   the LSVF from a start it recovers from, 0.5 V excitation, no resets.
3. The native vector forms, ``gym.make_vec(..., vectorization_mode="vector_entry_point")``, of
   both at n = 64 and 1,024 with the LSVF and 0.5 V excitation (sub-env steps per second).

The surrogate is the default one of ``servo-pendulum train`` (linear+tansig, 10 hidden neurons,
lags 1): pass ``--model DIR/model.npz``, or let the script train one first (about 20-40 s).

Run from the repository root, in the venv with the package installed::

    python benchmarks/bench_surrogate_env.py [--model runs/train/model.npz] [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
from _common import machine_base, run_env, table, timed  # noqa: E402  (benchmarks/ is on sys.path)

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum.identify import NarxModel

# 0.5 V excitation for the raw costs: zero excitation under the LSVF decays the true plant's state
# into subnormal floats within minutes simulated, which costs ten times a normal step.
EXCITATION = [a for a in np.random.default_rng(0).normal(0.0, 0.5, (1024, 1)).astype(np.float32)]


def raw(step, steps: int) -> None:
    for k in range(steps):
        step(EXCITATION[k & 1023])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="surrogate model (.npz); default: train one")
    parser.add_argument("--quick", action="store_true", help="fewer, shorter repeats")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    args = parser.parse_args(argv)

    if args.model is None:
        from servo_pendulum.cli import main as cli

        out = Path(tempfile.mkdtemp(prefix="bench_surrogate_env_"))
        print(f"training the default surrogate into {out} ...", file=sys.stderr)
        if cli(["train", "--out", str(out), "--no-plot", "--no-progress"]) != 0:
            return 1
        args.model = out / "model.npz"
    model = NarxModel.load(args.model)

    steps, repeats = (50_000, 3) if args.quick else (50_000, 25)
    cases = {}
    # Per repeat, true time / surrogate time: the two ran back to back, so a slow spell of the
    # machine hits both; their median is the robust ratio on a noisy VM.
    pair_ratios: dict[str, list[float]] = {}
    for controller in (None, "lsvf"):
        envs = {
            "true": gym.make("ServoPendulum-v0", controller=controller),
            "surrogate": gym.make("ServoPendulumSurrogate-v0", model=model, controller=controller),
            # libm's tanh: NarxModel.simulate bit for bit (the default before issue 15).
            "surrogate (libm tanh)": gym.make(
                "ServoPendulumSurrogate-v0", model=model, controller=controller, portable_math=False
            ),
        }
        times: dict[str, list[float]] = {name: [] for name in envs}
        for r in range(repeats):
            names = list(envs) if r % 2 == 0 else list(reversed(envs))  # ABC, CBA, ...
            for name in names:
                env = envs[name]
                times[name].append(timed(lambda env=env: run_env(env, np.zeros(1, np.float32), steps))[0])
        label = "zero voltage" if controller is None else "LSVF"
        for name in envs:
            cases[f"{name}, {label}"] = steps / statistics.median(times[name])
            if name != "true":
                pair_ratios[f"{name}, {label}"] = [t / u for t, u in zip(times["true"], times[name])]
    for name, env in (
        ("true", gym.make("ServoPendulum-v0", controller="lsvf")),
        ("surrogate", gym.make("ServoPendulumSurrogate-v0", model=model, controller="lsvf")),
    ):
        # A start the LSVF recovers from (seed 0's falls), so no step leaves the envs' normal path.
        env.reset(options={"state": [0.0, 0.0, 0.01, 0.0]})
        unwrapped = [timed(lambda: raw(env.unwrapped.step, steps))[0] for _ in range(repeats)]
        core = [timed(lambda: raw(env.unwrapped._core.step, steps))[0] for _ in range(repeats)]
        cases[f"{name}: env.unwrapped.step"] = steps / statistics.median(unwrapped)
        cases[f"{name}: native core step"] = steps / statistics.median(core)

    vec_steps = 200 if args.quick else 1000
    for n in (64, 1024):
        acts = [np.random.default_rng(k).normal(0.0, 0.5, (n, 1)).astype(np.float32) for k in range(16)]
        for name, env_id, kw in (
            ("true", "ServoPendulum-v0", {}),
            ("surrogate", "ServoPendulumSurrogate-v0", {"model": model}),
        ):
            envs = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", controller="lsvf", **kw)
            envs.reset(seed=0)

            def run(envs=envs, acts=acts):
                for k in range(vec_steps):
                    envs.step(acts[k & 15])

            cases[f"make_vec {name}, n = {n}"] = (
                n * vec_steps / statistics.median([timed(run)[0] for _ in range(repeats)])
            )

    machine = machine_base()
    print(f"machine: {machine['cpu']}, {machine['logical_cpus']} logical CPUs; model: {model!r}")
    rows = [[name, f"{rate / 1e6:.3f}", f"{1e9 / rate:.0f}"] for name, rate in cases.items()]
    print(table(["case (gym.make unless named)", "M steps/s", "ns/step"], rows))
    for label in ("zero voltage", "LSVF"):
        for name in ("surrogate", "surrogate (libm tanh)"):
            ratio = cases[f"{name}, {label}"] / cases[f"true, {label}"]
            pairs = pair_ratios[f"{name}, {label}"]
            spread = statistics.quantiles(pairs, n=4) if len(pairs) > 1 else [pairs[0]] * 3
            print(
                f"{name} / true through gym.make, {label}: {ratio:.2f} (median of {len(pairs)} back-to-back "
                f"pairs {statistics.median(pairs):.3f}, quartiles {spread[0]:.3f}-{spread[2]:.3f})"
            )
    for n in (64, 1024):
        ratio = cases[f"make_vec surrogate, n = {n}"] / cases[f"make_vec true, n = {n}"]
        print(f"surrogate / true through make_vec, n = {n}: {ratio:.2f}")
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "format": "servo-pendulum-bench-surrogate-env",
                    "format_version": 1,
                    "machine": machine,
                    "model": repr(model),
                    "steps_per_second": cases,
                    "gym_make_pair_ratios": pair_ratios,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
