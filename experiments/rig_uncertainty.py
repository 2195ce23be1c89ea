"""What the surrogate env's ensemble uncertainty says on a rig: the figures behind
``uncertainty_limit`` (docs/rig.md, "The ensemble's uncertainty").

The hidden IP02 rig of ``experiments/rig_identification.py`` (``CASES["ip02"]``) is logged as there
(3 x 60 s at 5 V, seed 3) and ``identify.fit_rig(members=5)`` learns an ensemble from the log. Then,
on validation records (20 s, seeds 201.., never the identification experiment's test seeds) at
excitations inside the training range (3 and 5 V) and beyond it (8 and 12 V), the ensemble runs
as ``ServoPendulumSurrogate-v0`` (the LSVF inside, started from each record's first samples,
driven by its excitation, no uncertainty limit) and the script reports, per excitation, the
distribution of ``info["uncertainty"]``, the steps until the first out-of-domain exit, and the
closed-loop fit [%] of the env's x and theta against the rig's TRUE x and theta over the steps it
ran. Then exploration as an RL agent's: the LSVF plus white noise of 1.2 V (PPO's action noise
at ``log_std_init=-3``), 5, 10 and 24 V (std 1 on the 24 V scale), 2 s from 5 seeded rig starts,
the rig and the surrogate driven by the same actions: the uncertainty, the steps until either
ends (the surrogate's domain, the rig's limits), and the largest error of the surrogate's x and
theta against the rig's true ones. A limit is useful if it sits above what in-range data show.

    python experiments/rig_uncertainty.py [--members 5] [--model runs/rig_ens5.npz] [--json F]

The five fits took 3386 s on 2 cores shared with PPO training (about 15 minutes alone); with
``--model`` an existing file is reused and the rest takes about a minute.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import rig_identification as ri  # noqa: E402

import servo_pendulum.envs  # noqa: E402, F401
from servo_pendulum import identify  # noqa: E402
from servo_pendulum.identify import metrics  # noqa: E402

CASE = "ip02"
LEVELS_V = (3.0, 5.0, 8.0, 12.0)
RECORDS = 3
EXPLORATION_V = (1.2, 5.0, 10.0, 24.0)
EXPLORATION_STEPS = 1000  # 2 s at 500 Hz


def validation_records(volts: float, n: int = RECORDS, first_seed: int = 201, tries: int = 30):
    """Up to ``n`` 20 s records at ``volts`` [V] that stay up (seeds from ``first_seed``)."""
    out = []
    for seed in range(first_seed, first_seed + tries):
        d = ri.log(CASE, 20.0, volts, seed)
        if not d.metadata["falls"]:
            out.append(d)
        if len(out) == n:
            break
    return out


def run_env(model, record) -> dict:
    """The surrogate env driven by ``record``'s excitation from its first samples: uncertainty per
    step, steps run, and the fit of x and theta against the record's truth."""
    env = gym.make(
        "ServoPendulumSurrogate-v0", model=model, preset="quanser-ip02", dt=ri.DT, controller="lsvf",
        lsvf_gain=[float(k) for k in ri.GAIN], uncertainty_limit=float("inf"), max_episode_steps=None,
        x_limit=float("inf"), theta_limit=float("inf"),
    )  # fmt: skip
    n = env.unwrapped.history_len
    env.reset(options={"history": {"y": record.y[:n], "u": record.u[: n - 1, 0]}})
    states, spread = [], []
    for k in range(n - 1, len(record.w) - 1):
        _, _, _, truncated, info = env.step(np.array([record.w[k, 0]], dtype=np.float32))
        if "out_of_domain" in info:
            break
        states.append(env.unwrapped.state.copy())
        spread.append(info["uncertainty"])
    env.close()
    states = np.array(states).reshape(-1, 4)
    truth = record.truth[n : n + len(states)]
    fits = [float(metrics.fit_percent(truth[:, c], states[:, c])) for c in (0, 2)] if len(states) > 10 else [None] * 2
    return {"steps": len(states), "of": len(record.w) - n, "uncertainty": np.array(spread), "fit": fits}


def explore(model, std: float, seed: int) -> dict:
    """The rig and the surrogate from the rig's start ``seed``, the LSVF plus the same white
    actions of ``std`` [V]: steps run, the uncertainty, and the surrogate's largest error."""
    truth, true_rig = ri.CASES[CASE]
    common = dict(preset="quanser-ip02", dt=ri.DT, controller="lsvf", lsvf_gain=[float(k) for k in ri.GAIN])
    sur = gym.make(
        "ServoPendulumSurrogate-v0", model=model, uncertainty_limit=float("inf"),
        max_episode_steps=EXPLORATION_STEPS + 1, **common,
    )  # fmt: skip
    plant = gym.make("ServoPendulum-v0", rig=true_rig, max_episode_steps=EXPLORATION_STEPS + 1, **common, **truth)
    obs, _ = plant.reset(seed=seed)
    sur.reset(options={"state": [float(v) for v in obs]})
    spread, error, ended = [], [], "ran to the end"
    for a in np.random.default_rng(seed).normal(0.0, std, EXPLORATION_STEPS):
        _, _, t1, tr1, info = sur.step(np.array([a], dtype=np.float32))
        _, _, t2, tr2, _ = plant.step(np.array([a], dtype=np.float32))
        if t1 or tr1 or t2 or tr2:
            ended = "surrogate left its domain" if "out_of_domain" in info else "the rig or the model fell"
            break
        spread.append(info["uncertainty"])
        error.append(np.abs(sur.unwrapped.state[[0, 2]] - plant.unwrapped.state[[0, 2]]))
    sur.close()
    plant.close()
    e = np.array(error).reshape(-1, 2)
    return {
        "steps": len(spread),
        "ended": ended,
        "uncertainty_median": float(np.median(spread)) if spread else None,
        "uncertainty_max": float(np.max(spread)) if spread else None,
        "max_error_x_m": float(e[:, 0].max()) if len(e) else None,
        "max_error_theta_rad": float(e[:, 1].max()) if len(e) else None,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--members", type=int, default=5)
    p.add_argument("--model", type=Path, default=None, help="reuse a saved ensemble instead of fitting one")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    if args.model is not None and args.model.exists():
        ens = identify.load_model(args.model)
        train = None
    else:
        train = ri.log(CASE, 60.0, 5.0, seed=3, episodes=3)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ens = identify.fit_rig(train, ri.GAIN, members=args.members)
        if args.model is not None:
            ens.save(args.model)
    fit_s = time.perf_counter() - t0
    print(f"ensemble of {ens.n_members} in {fit_s:.0f} s; on its log: {ens.provenance.get('disagreement')}")
    rows = {}
    for volts in LEVELS_V:
        recs = validation_records(volts)
        if not recs:
            rows[f"{volts:g} V"] = {"records": 0}
            print(f"{volts:g} V: no 20 s record stayed up on the rig", flush=True)
            continue
        runs = [run_env(ens, r) for r in recs]
        u = np.concatenate([r["uncertainty"] for r in runs]) if runs else np.zeros(0)
        one_step = np.concatenate([ens.disagreement(r.u, r.y) for r in recs]) if recs else np.zeros(0)
        row = {
            "records": len(recs),
            "steps": [f"{r['steps']}/{r['of']}" for r in runs],
            "fit_x_theta": [r["fit"] for r in runs],
            "env_uncertainty": {q: float(np.percentile(u, v)) for q, v in (("median", 50), ("p99", 99))}
            | {"max": float(u.max()) if len(u) else None},
            "data_disagreement": {"median": float(np.median(one_step)), "p99": float(np.percentile(one_step, 99))}
            if len(one_step)
            else None,
        }
        rows[f"{volts:g} V"] = row
        print(f"{volts:g} V: {json.dumps(row)}", flush=True)
    exploration = {}
    for std in EXPLORATION_V:
        runs = [explore(ens, std, 500 + i) for i in range(5)]
        exploration[f"{std:g} V"] = runs
        print(f"explore {std:g} V: {json.dumps(runs)}", flush=True)
    limit = 2.0 * ens.provenance["disagreement"]["max"]
    print(f"default limit (2 x the training log's max): {limit:.3g}")
    out = {
        "provenance": ens.provenance, "rows": rows, "exploration": exploration, "default_limit": limit,
        "wall_s": time.perf_counter() - t0, "fit_s": fit_s,
    }  # fmt: skip
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
