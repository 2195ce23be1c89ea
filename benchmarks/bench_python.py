"""Side-by-side speed benchmark of servo-pendulum from Python (a benchmark, not a test).

What it measures, all in one run, each figure the median of several repeats timed with
``time.perf_counter`` (garbage collector off while timing, as ``timeit`` does); for the headline
ratios the best repeat is given too, since on a shared VM noise only ever adds time:

1. Gymnasium step rate: ``gym.make("ServoPendulum-v0")`` against ``gym.make("CartPole-v1")``,
   each driven by a fixed action (zero voltage ``np.zeros(1, np.float32)`` for ours, action 0 for
   CartPole) and reset whenever an episode terminates or truncates, the reset counted in the time
   for both. Ours is also measured with ``controller="lsvf"`` (the action is then excitation added
   to a stabilising controller, so episodes run the full 1000 steps). ``gym.make`` wraps CartPole
   in PassiveEnvChecker + OrderEnforcing + TimeLimit but ours in TimeLimit only (it is registered
   with both off), so CartPole is also measured with the same single wrapper; both ratios are shown.
   Repeats are interleaved (A, B, C, A, B, C, ...) so that load on the machine hits all cases alike.
   Target: ours / CartPole >= 8x.

2. Closed-loop data collection: ``servo_pendulum.identify.collect(3600.0)`` (one simulated hour,
   360,000 samples at dt = 0.01 s: LSVF plus 5 V Gaussian noise, +-24 V saturation, RK4 with two
   substeps) against the same loop written in numpy/Python. The reference (``reference_numpy``)
   is what a numpy user would write: a Python for-loop over samples, the state a numpy array,
   ``K @ s`` for the controller, array arithmetic for RK4, ``math`` for the scalar trigonometry.
   A leaner pure-Python version (floats and ``math`` only, no numpy inside the loop;
   ``reference_python``) is shown as well, as the strongest plain-Python baseline. The references
   are timed on a shorter duration (60 s, 10 s with --quick) and scaled linearly to one hour,
   which is sound because their per-sample cost does not grow with the run. The three are timed
   in interleaved rounds, like the envs above. Target: >= 100x.
   A sanity check runs both references and ``collect(10.0, noise_std=0.0,
   initial_state=[0, 0, 0.02, 0])`` from the same state with no noise and prints the largest
   absolute difference in the states and voltages: ~1e-12 or less shows it is the same computation.

3. Raw costs per step: ``env.unwrapped.step(a)`` (no Gymnasium wrapper) and the bare native
   ``servo_pendulum._native.EnvCore.step``, for ours, to show where the time of a step goes.

Run (from the repository root, in the venv with the package installed)::

    python benchmarks/bench_python.py            # full run, about a minute
    python benchmarks/bench_python.py --quick    # fewer, shorter repeats: about 10 s
    python benchmarks/bench_python.py --json results.json   # also write the figures as JSON

Written and first run on a 2-core Intel Xeon (KVM guest, Python 3.11, numpy 2.4, Gymnasium 1.4);
every run prints its own machine at the top. Absolute rates vary with the machine and its load
(a concurrent compile on 2 cores shows); the ratios are the point.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace

import gymnasium as gym
import numpy as np
from _collect_reference import (  # noqa: E402  (benchmarks/ is on sys.path)
    DT,
    MAX_VOLTAGE,
    SUBSTEPS,
    THETA_LIMIT,
    X_LIMIT,
    reference_numpy,
    reference_python,
    sanity_check,
)
from _common import machine_base, run_env, table, timed  # noqa: E402  (benchmarks/ is on sys.path)

import servo_pendulum
import servo_pendulum.envs  # registers ServoPendulum-v0
from servo_pendulum import _native
from servo_pendulum.envs import lsvf_gain, resolve_params
from servo_pendulum.identify import collect

HOUR_S = 3600.0
EPISODE = 1000  # ServoPendulum-v0's TimeLimit


# --- timing helpers ---------------------------------------------------------------------------


def summary(times: list[float], work: float) -> dict:
    """Median, fastest and slowest of the repeats, and the rate of `work` units at the median and
    at the fastest. On a shared VM noise only ever adds time, so the best is shown beside the
    median as the other honest estimate of the intrinsic cost."""
    med, best = statistics.median(times), min(times)
    return {
        "median_s": med,
        "min_s": best,
        "max_s": max(times),
        "repeats": len(times),
        "rate_per_s": work / med,
        "best_rate_per_s": work / best,
    }


def machine() -> dict:
    return {
        **machine_base(),
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
        "servo_pendulum": servo_pendulum.__version__,
    }


# --- 1. Gymnasium step rate -------------------------------------------------------------------


def bench_env_steps(n_steps: int, repeats: int) -> dict:
    zero_v = np.zeros(1, np.float32)
    # gym.make takes no order_enforce argument; a copy of the spec carries it.
    matched = replace(gym.spec("CartPole-v1"), order_enforce=False, disable_env_checker=True)
    cases = {
        "ServoPendulum-v0": (gym.make("ServoPendulum-v0"), zero_v),
        'ServoPendulum-v0 controller="lsvf"': (gym.make("ServoPendulum-v0", controller="lsvf"), zero_v),
        "CartPole-v1": (gym.make("CartPole-v1"), 0),
        "CartPole-v1, TimeLimit only": (gym.make(matched), 0),
    }
    for env, action in cases.values():  # warm up: first-call checks, caches, branch predictors
        run_env(env, action, min(n_steps, 5000))
    times: dict[str, list[float]] = {name: [] for name in cases}
    episodes: dict[str, int] = {}
    for _ in range(repeats):
        for name, (env, action) in cases.items():
            elapsed, ended = timed(lambda: run_env(env, action, n_steps))
            times[name].append(elapsed)
            episodes[name] = ended
    out = {}
    for name, (env, _) in cases.items():
        out[name] = summary(times[name], n_steps)
        out[name]["steps"] = n_steps
        out[name]["mean_episode_steps"] = n_steps / max(episodes[name], 1)
        out[name]["wrappers"] = str(env)
        env.close()
    return out


def bench_collect(ref_duration_s: float, rounds: int) -> dict:
    """collect(3600.0) and both references, one of each per round, so that a slow spell of the
    machine (a shared 2-core VM) falls on all three rather than on one side of the ratio."""
    params = resolve_params("paper")
    gain = lsvf_gain()
    samples_ref = int(ref_duration_s / DT + 1e-9)
    refs = {"numpy": reference_numpy, "python": reference_python}
    collect(HOUR_S)  # warm up (and fail early if an hour would fall)
    for ref in refs.values():
        ref(1.0, params, gain)
    times: dict[str, list[float]] = {"native": [], **{name: [] for name in refs}}
    for _ in range(rounds):
        elapsed, data = timed(lambda: collect(HOUR_S))
        assert len(data.u) == 360_000 and not data.metadata["falls"], "the benchmark hour must not fall"
        times["native"].append(elapsed)
        for name, ref in refs.items():
            elapsed, (u, _) = timed(lambda: ref(ref_duration_s, params, gain))
            assert len(u) == samples_ref, f"{name} reference fell during the timed run"
            times[name].append(elapsed)
    out = {"native": summary(times["native"], 360_000), "reference_duration_s": ref_duration_s}
    out["native"]["samples"] = 360_000
    for name in refs:
        r = summary(times[name], samples_ref)
        r["samples"] = samples_ref
        r["hour_s_scaled"] = r["median_s"] * HOUR_S / ref_duration_s
        r["speedup_native"] = r["hour_s_scaled"] / out["native"]["median_s"]
        out[name] = r
    return out


# --- 3. raw step costs ------------------------------------------------------------------------


def bench_raw_steps(n_steps: int, repeats: int) -> dict:
    """Per-step cost without wrappers, under the LSVF so that no episode ends early.

    Every loop restarts from the same state each `EPISODE` steps (the reset is amortised over
    them): left alone, the stabilised state decays into subnormal floats after ~35,000 steps,
    and every step then costs several times more, which is not what a step normally costs.
    """
    zero_v = np.zeros(1, np.float32)
    start = {"state": [0.0, 0.0, 0.02, 0.0]}
    n_episodes = max(n_steps // EPISODE, 1)
    env = gym.make("ServoPendulum-v0", controller="lsvf")
    raw = env.unwrapped
    params = resolve_params("paper")
    config = _native.EnvConfig(
        dt=DT,
        substeps=SUBSTEPS,
        max_voltage=MAX_VOLTAGE,
        x_limit=X_LIMIT,
        theta_limit=THETA_LIMIT,
        gain=[float(k) for k in lsvf_gain()],
        reward="alive",
    )
    core = _native.EnvCore(params, config)

    def wrapped() -> None:
        step = env.step
        for _ in range(n_episodes):
            env.reset(seed=0, options=start)
            for _ in range(EPISODE):
                step(zero_v)

    def unwrapped() -> None:
        step = raw.step
        for _ in range(n_episodes):
            raw.reset(seed=0, options=start)
            for _ in range(EPISODE):
                step(zero_v)

    def bare() -> None:
        step = core.step
        for _ in range(n_episodes):
            core.reset(start["state"])
            for _ in range(EPISODE):
                step(zero_v)

    def empty_loop() -> None:  # the loops themselves, to subtract mentally
        for _ in range(n_episodes):
            for _ in range(EPISODE):
                pass

    cases = {
        'gym.make(...) wrapped step (controller="lsvf")': wrapped,
        "env.unwrapped.step(a)": unwrapped,
        "_native.EnvCore.step(a)": bare,
        "empty Python for-loop": empty_loop,
    }
    for fn in cases.values():
        fn()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            times[name].append(timed(fn)[0])
    env.close()
    steps = n_episodes * EPISODE
    return {
        name: summary(t, steps) | {"steps": steps, "ns_per_step": 1e9 * statistics.median(t) / steps}
        for name, t in times.items()
    }


# --- report -----------------------------------------------------------------------------------


def fmt_rate(r: float) -> str:
    return f"{r:,.0f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer, shorter repeats (about 10 s)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures to PATH as JSON")
    args = parser.parse_args(argv)

    if args.quick:
        env_steps, env_repeats = 20_000, 9
        collect_rounds, ref_duration = 5, 10.0
        raw_steps, raw_repeats = 100_000, 5
    else:
        # Many short interleaved repeats rather than a few long ones: a slow spell of the VM then
        # lands on every case alike and the median shrugs it off.
        env_steps, env_repeats = 50_000, 21
        collect_rounds, ref_duration = 11, 60.0
        raw_steps, raw_repeats = 200_000, 15

    info = machine()
    print("servo-pendulum Python benchmark" + (" (--quick)" if args.quick else ""))
    print(f"machine: {info['cpu']}, {info['logical_cpus']} logical CPUs; {info['platform']}")
    print(
        f"python {info['python']}, numpy {info['numpy']}, gymnasium {info['gymnasium']}, "
        f"servo_pendulum {info['servo_pendulum']}"
    )
    print("figures: median of the repeats (the best repeat where marked), time.perf_counter, gc off while timing\n")
    t_start = time.perf_counter()

    # 1
    envs = bench_env_steps(env_steps, env_repeats)
    cart = envs["CartPole-v1"]["rate_per_s"]
    cart_matched = envs["CartPole-v1, TimeLimit only"]["rate_per_s"]
    print(
        "1. Gymnasium steps/s, fixed action, reset on episode end included "
        f"({env_steps:,} steps x {env_repeats} repeats)"
    )
    rows = []
    for name, r in envs.items():
        rows.append(
            [
                name,
                fmt_rate(r["rate_per_s"]),
                f"{1e6 / r['rate_per_s']:.2f}",
                fmt_rate(r["best_rate_per_s"]),
                f"{r['mean_episode_steps']:.1f}",
                f"{r['rate_per_s'] / cart:.2f}x",
                f"{r['rate_per_s'] / cart_matched:.2f}x",
            ]
        )
    headers = ["env", "steps/s", "us/step", "best steps/s", "steps/episode", "vs CartPole"]
    print(table([*headers, "vs CartPole, TimeLimit only"], rows))
    for name, r in envs.items():
        print(f"   {name}: {r['wrappers']}")
    ours = envs["ServoPendulum-v0"]["rate_per_s"]
    ours_lsvf = envs['ServoPendulum-v0 controller="lsvf"']["rate_per_s"]
    best = {name: r["best_rate_per_s"] for name, r in envs.items()}
    best_ratio = best["ServoPendulum-v0"] / best["CartPole-v1"]
    best_ratio_lsvf = best['ServoPendulum-v0 controller="lsvf"'] / best["CartPole-v1"]
    print(
        f"   ratio ours/CartPole (both as gym.make gives them), medians: {ours / cart:.2f}x, "
        f'with controller="lsvf" {ours_lsvf / cart:.2f}x   (target >= 8x)'
    )
    print(f'   the same from the best repeats: {best_ratio:.2f}x, with controller="lsvf" {best_ratio_lsvf:.2f}x\n')

    # 2
    params = resolve_params("paper")
    gain = lsvf_gain()
    sanity = sanity_check(params, gain)
    col = bench_collect(ref_duration, collect_rounds)
    print("2. Closed-loop collection, one simulated hour (360,000 samples, dt 0.01 s, LSVF + 5 V noise, RK4 x2)")
    n = col["native"]
    rows = [
        [
            "servo_pendulum.identify.collect(3600.0)",
            f"{n['median_s']:.4f}",
            "measured",
            fmt_rate(n["rate_per_s"]),
            "-",
            f"{n['repeats']}",
        ]
    ]
    labels = {"numpy": "numpy/Python loop (reference_numpy)", "python": "pure-Python floats loop (reference_python)"}
    for key in ("numpy", "python"):
        r = col[key]
        rows.append(
            [
                labels[key],
                f"{r['hour_s_scaled']:.2f}",
                f"scaled from {ref_duration:g} s",
                fmt_rate(r["rate_per_s"]),
                f"{r['speedup_native']:.0f}x",
                f"{r['repeats']}",
            ]
        )
    print(table(["implementation", "s per hour", "how", "samples/s", "collect is faster by", "repeats"], rows))
    print(
        f"   the references were timed on {ref_duration:g} s of simulated time "
        f"({int(ref_duration / DT):,} samples) and scaled x{HOUR_S / ref_duration:g} to one hour"
    )
    best_speedup = {key: col[key]["min_s"] * HOUR_S / ref_duration / n["min_s"] for key in ("numpy", "python")}
    print(
        f"   speed-up collect vs numpy/Python, medians: {col['numpy']['speedup_native']:.0f}x   (target >= 100x); "
        f"vs pure-Python floats: {col['python']['speedup_native']:.0f}x"
    )
    print(
        f"   the same from the best rounds: vs numpy/Python {best_speedup['numpy']:.0f}x, "
        f"vs pure-Python floats {best_speedup['python']:.0f}x"
    )
    print(
        "   sanity, collect(10.0, noise_std=0.0, initial_state=[0, 0, 0.02, 0]) vs the references "
        f"(states up to {sanity['max_abs_state']:.3g} in magnitude):"
    )
    for key in ("numpy", "python"):
        s = sanity[key]
        print(
            f"     {key:6s}: {s['samples']} samples, max |state diff| = {s['max_abs_state_diff']:.3g}, "
            f"max |voltage diff| = {s['max_abs_voltage_diff']:.3g} V"
        )
    print()

    # 3
    raw = bench_raw_steps(raw_steps, raw_repeats)
    print(
        f"3. Raw cost of one step of ours, LSVF, restarted every {EPISODE} steps "
        f"({raw_steps:,} steps x {raw_repeats} repeats)"
    )
    rows = [[name, f"{r['ns_per_step']:.0f}", fmt_rate(r["rate_per_s"])] for name, r in raw.items()]
    print(table(["call", "ns/step", "steps/s"], rows))
    print("   for the bare Rust plant step, with no Python at all, see `cargo bench -p servo-plant`\n")

    print(f"total benchmark time {time.perf_counter() - t_start:.1f} s")

    if args.json:
        results = {
            "mode": "quick" if args.quick else "full",
            "machine": info,
            "env_steps": envs,
            "env_ratios": {
                "ours_vs_cartpole": ours / cart,
                "ours_lsvf_vs_cartpole": ours_lsvf / cart,
                "ours_vs_cartpole_timelimit_only": ours / cart_matched,
                "ours_lsvf_vs_cartpole_timelimit_only": ours_lsvf / cart_matched,
                "best_ours_vs_cartpole": best_ratio,
                "best_ours_lsvf_vs_cartpole": best_ratio_lsvf,
            },
            "collect": col,
            "collect_best_speedup": best_speedup,
            "collect_sanity": sanity,
            "raw_steps": raw,
        }
        with open(args.json, "w") as f:
            json.dump({"format": "servo-pendulum-bench-python", "format_version": 1, **results}, f, indent=2)
        print(f"figures written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
