"""RL on the surrogate, tested on the rig: the table in docs/rig.md ("RL on the surrogate, tested on the rig").

The hidden rig of ``experiments/rig_identification.py`` (``CASES["ip02"]``: ``rig.true_rig(seed=1)`` on
``rig.IP02``, dt = 0.002 s, the LSVF designed on the nominal preset), its amplifier limited to
``--max-voltage`` = 1.5 V (``MAX_VOLTAGE``; the rig's own limit is 24 V). The script

1. logs the rig as that experiment does (3 x 60 s at 5 V of excitation, seed 3, at the rig's 24 V)
   and learns the NARX surrogate from the log alone (``identify.fit_rig``, default recipe), saved
   as OUT/surrogate/model.npz;
2. trains PPO (``rl.train``, ``HYPERPARAMS`` below) on the surrogate env only (A) and on the rig
   env directly (B), both at +-1.5 V, the same hyperparameters, budget (``STEPS`` = 600,000) and
   seed (0), both residual policies: ``controller="lsvf"`` with the nominal gain, so the action
   is an excitation added to the LSVF's voltage (the sum saturated at 1.5 V) and a zero action is
   the LSVF;
3. evaluates on the RIG at +-1.5 V over ``--episodes`` seeded starts (episode i: reset seeded
   ``--eval-seed + i``, 10000..10999; the envs' default starts, each state uniform in +-0.05),
   10 s episodes (5000 steps), deterministic: the nominal LSVF (zero action), A, B, and two
   ceiling estimates: the LSVF designed on the rig's TRUE parameters (same poles), and a stiffer
   LSVF on the true parameters (``STIFF_POLES``, picked on probe starts); and the fraction of the
   starts inside the linearised recoverability bound of the true plant at +-1.5 V.

Reward "alive" (1 per step held) for training and for the reported returns: here falls happen,
so the held fraction and the return rank the controllers.

Why +-1.5 V (probes, never the evaluation starts: the rig, starts seeded 50000.., deterministic;
held 10 s by the nominal LSVF / the true-parameter LSVF / inside the linearised bound). At the
default +-24 V the nominal LSVF holds every start (the previous run, below), so nothing can beat
it. Over 300 probe starts: 24, 6, 4 and 3 V 100 / 100 / 100 %; 2 V 99.7 / 100 / 100 %; 1.75 V
95.0 % (nominal); 1.5 V 80.0 / 86.0 / 100 %; 1.25 V 0.0 % (nominal); 1 V 0.0 / 0.0 / 92.7 %.
1.5 V is the limit where the nominal LSVF loses a fifth of the starts and a better controller
exists: over 200 probe starts (50000..50199) the nominal LSVF holds 80.5 %, the true-parameter
LSVF 85.5 %, and stiffer poles (-2 +- 2j with, in place of -6 and -8) on the true / nominal
parameters: -7, -10 90.5 % (true); -8, -12 91.5 / 90.5 %; -10, -14 92.5 / 91.5 %; -12, -18
92.5 / 92.5 %; -15, -25 93.0 / 92.5 % (the ``STIFF_POLES`` row); slower ones fall (-1.5 +- 1.5j,
-6, -8: 70.0 %; -2 +- 2j, -5, -6: 0.0 %; -1 +- 1j: 0.0 %; -3 +- 3j, -6, -8: 81.5 %; -2.5 +- 2.5j,
-8, -12: 86.5 %). The falls at 1.5 V are the angle's, not the track's (failed episodes' largest
|x| median 0.107 m of 0.4; median fall after 930 steps, 1.9 s): a growing oscillation of the
saturated loop with the rig's dry friction, from starts well inside the linear bound (which
ignores friction: 100 %, an upper bound far from tight). Wider starts were not needed, and the
envs draw autoreset starts in Rust, which a wrapper would have to override on every reset.

The surrogate's training data. Logging the rig at 1.5 V is hopeless: the loop falls within
seconds under excitation (3 x 60 s at 0.5 V of excitation: 18 s logged before three falls; at
2 V: 5 s). The standard log (24 V, 5 V of excitation, 180 s, no falls) covers the task's states:
its observations span theta -0.195..0.190 rad, theta_dot +-1.5 rad/s, x_dot -1.08..1.19 m/s
(the true |x| up to 0.30 m), its commands -21.5..21.1 V; the loop at 1.5 V (the short logs
above) reaches theta's limit 0.21 rad (inside the domain's margin of 10 % of the span) with
theta_dot within +-0.9 rad/s and x_dot within +-0.16 m/s. On the surrogate env the
nominal LSVF at 1.5 V holds 84.5 % of 200 probe starts (the rig: 80.5 %), 95.0 % at 1.75 V (rig
95.5 %), 99.0 % at 2 V (rig 99.7 % of 300), 67.0 % at 1.25 V (rig 0.0 %), no episode truncated out of
the domain at 1.5 V and above: the surrogate has the rig's cliff, shifted slightly towards lower
voltages.

Hyperparameters: the project's PPO defaults (``rl.DEFAULT_HYPERPARAMS``, 8 envs, observations
normalised) but five, ``HYPERPARAMS``: gamma 0.998 (a 1 s horizon at dt = 0.002 s), gae_lambda
0.99, clip_range 0.05, the learning rate decaying from 1e-4, the initial action standard
deviation exp(-3) = 0.05 (0.075 V at 1.5 V); and ``rl.train``'s ``reward_scale`` = 1 - gamma =
0.002 (``REWARD_SCALE``). Measured in probes on the rig env at 1.5 V ("alive", 200 probe starts,
nominal LSVF 80.5 %; seed 0 unless said; held %), gamma 0.998 and std 0.05 in all:

- lr 3e-5, 200k steps: 82.5; lr 3e-4 with std 0.14, 200k: 60.5; lr 1e-4, 300k: 85.0, the same with
  seed 1: 0.0; lr 2e-4, 300k: 84.5; lr 1e-4 with 32 envs and minibatches of 1024, 300k: 67.5
  (3,746 steps/s, the fastest); on the surrogate env, lr 1e-4, 300k: 70.0 on the rig (79.5 on the
  surrogate, whose own LSVF holds 84.5), lr 3e-5: 0.0.
- The critic learnt next to nothing in those: explained variance mostly within +-0.2 (the
  32-env run reached 0.5-0.6), value loss 220-330. Under "alive" at gamma 0.998 the value targets are ~500 and the
  critic's output starts near 0; at these learning rates it does not get there, so the
  advantages are noise plus "an episode ends soon" (falls and the 10 s truncations alike).
  ``reward_scale`` 0.002 (targets ~1): explained variance mostly 0.95-0.99 from the first updates. It
  alone did not make PPO reliable: lr 1e-4 0.0, lr 3e-4 76.5, lr 3e-5 0.0 (300k). In these
  collapses the training episodes shortened from 5000 to 1000-2000 steps at about 90k steps.
- gae_lambda 0.99 (GAE's horizon 0.95 is 20 steps, 40 ms, at 500 Hz; a fall builds over
  seconds), scaled, seed 1, 300k: clip_range 0.2 0.0 (although many of its last training
  episodes lasted 10 s), clip_range 0.05 83.0. With clip_range 0.05, 600k steps (the budget
  chosen), seed 0: on the rig env 81.5, on the surrogate env 85.5 on the rig; chosen. The final
  run repeats these two (same seed, budget and hyperparameters) and evaluates them on the
  evaluation starts.
- Not exploration-dependent: adding the training noise (0.075 V Gaussian) at evaluation leaves
  the nominal LSVF at 79.0, the collapsed policies at 0.0 and the 85.0 one at 84.5.

Every probe is one training seed; across seeds and settings the outcome ranged from 0 to 85.5 %
held, so a single run per side ranks the policies only coarsely: a difference of a few points on
200 probe starts is within the noise of training (and the 1000 evaluation starts' own standard
error is ~1.3 points at 80 %). After the hyperparameters were fixed, a 20-episode smoke test of
the script (``--steps 4096 --episodes 20``) ran on evaluation seeds 10000..10019; nothing was
changed after it.

Result (the full run, 1000 evaluation starts): the nominal LSVF 80.3 %, A 86.3 %, B 81.8 %, the
true-parameter LSVF 86.9 %, the stiffer LSVF 91.3 %, the linear bound 99.9 %. Paired on the
starts, each set of held starts contains the next: A holds every start B holds and 45 more, B
every start the nominal LSVF holds and 15 more. Issue 12's target reads "within 1 point of the
rig-trained policy and above the nominal LSVF": above the nominal LSVF, yes (+6.0 points); within
1 point of B, no: A is 4.5 points ABOVE B. Not worse than the rig-trained policy by more than a
point, which is what the target guards against, it is; but with one training seed per side
and the probes' spread (the same settings gave 81.5 % on the rig env and 85.5 % on the
surrogate env over the probe starts), that A beat B is one draw, not a property of the surrogate.
A second training seed, run afterwards with the same surrogate (``--out runs/rig_rl_seed1 --reuse
--seed 1``, 396 s): A 82.6 %, B 82.9 %, the nominal LSVF 80.3 %: within 1 point and above the
nominal LSVF, the target to the letter. Over the two seeds A 84.5 %, B 82.4 %.

The previous run of this script (+-24 V, reward "quadratic", lr 3e-5, gae_lambda 0.95,
clip_range 0.2, no reward scale, 3,000,000 steps per side; 1357 s): the nominal LSVF held 100.0 %
of the 1000 evaluation starts, A 0.0 %, B 0.6 %; its 200,000-step probes (rig env, 50 of the
evaluation starts, held / mean quadratic return, nominal 100 % / 4970): the defaults 0 % / 1423,
gamma 0.998 0 % / 1140, std 0.14 lr 3e-4 100 % / 4838, std 0.14 lr 3e-5 0 % / 3480 ("alive"
100 % / 4648), std 0.05 lr 3e-5 100 % / 4758. ``--max-voltage 24 --reward quadratic
--learning-rate linear:3e-5 --reward-scale 1 --steps 3000000``, with gae_lambda and clip_range
taken out of ``HYPERPARAMS``, repeats it.

Budget: measured on this 2-core machine (shared with another engineer, load ~4 throughout),
PPO ran 1,050-1,450 steps/s per process with two probes side by side and 2,200-2,500 alone;
the surrogate's fit took 300 s. ``STEPS`` = 600,000 per side is the budget probed. Measured:
774 s in the script, 777 s by /usr/bin/time (surrogate 318 s, training 206 s and 209 s at
2,910 and 2,872 steps/s, the five evaluations 32 s).

    python experiments/rig_rl.py --out runs/rig_rl                # everything (777 s here)
    python experiments/rig_rl.py --out runs/rig_rl --reuse        # re-evaluate the saved policies only
    python experiments/rig_rl.py --steps 50000 --episodes 100     # a quick check

Writes OUT/table.md and OUT/results.json beside the run folders (OUT/A-surrogate, OUT/B-rig).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import rig_identification as ri  # noqa: E402

import servo_pendulum.envs  # noqa: E402, F401
from servo_pendulum import control, identify, rl  # noqa: E402

CASE = "ip02"
TRUTH, TRUE_RIG = ri.CASES[CASE]
EPISODE_STEPS = 5000  # 10 s at dt = 0.002 s
#: The project's PPO defaults but these five (see the module docstring).
HYPERPARAMS = {
    "gamma": 0.998,
    "gae_lambda": 0.99,
    "clip_range": 0.05,
    "learning_rate": "linear:1e-4",
    "policy_kwargs": {"log_std_init": -3.0},
}
STEPS = 600_000
N_ENVS = 8
#: The learner's rewards times 1 - gamma: value targets about 1, not 500 (``rl.train``'s ``reward_scale``).
REWARD_SCALE = 0.002
#: The task's amplifier limit [V] (the rig's own is 24 V; see the module docstring).
MAX_VOLTAGE = 1.5
#: Poles of the stiffer LSVF row (the best of the pole sets tried on the probe starts at 1.5 V).
STIFF_POLES = (-2 + 2j, -2 - 2j, -15.0, -25.0)


def rig_env_kwargs(gain, max_voltage: float = MAX_VOLTAGE) -> dict:
    """The rig env: the hidden true parameters on the IP02-like rig, the LSVF ``gain`` inside,
    the amplifier limited to ``max_voltage`` [V]."""
    return dict(
        preset="quanser-ip02", dt=ri.DT, rig=TRUE_RIG, controller="lsvf", lsvf_gain=[float(k) for k in gain],
        max_episode_steps=EPISODE_STEPS, max_voltage=float(max_voltage), **TRUTH,
    )  # fmt: skip


def zero_action(obs: np.ndarray) -> np.ndarray:
    """No excitation: the LSVF inside the env alone."""
    return np.zeros(len(obs))


def recoverable(episodes: int, seed: int, max_voltage: float = MAX_VOLTAGE) -> float:
    """Fraction of the starts (true states after reset seeded ``seed + i``) inside the
    +-``max_voltage`` recoverability bound of the rig's TRUE linearised plant (no delay, friction or encoders:
    an upper bound on what any controller can hold)."""
    A, B = control.linearize("quanser-ip02", **TRUTH)
    lam, left = np.linalg.eig(A.T)
    k = int(np.argmax(lam.real))
    w = left[:, k].real
    reach = abs(w @ B[:, 0]) * max_voltage / lam[k].real
    env = gym.make("ServoPendulum-v0", **rig_env_kwargs(ri.GAIN, max_voltage))
    starts = []
    for i in range(episodes):
        env.reset(seed=seed + i)
        starts.append(np.array(env.unwrapped.state, dtype=np.float64))
    env.close()
    return float(np.mean(np.abs(np.array(starts) @ w) < reach))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("--out", type=Path, default=Path("runs/rig_rl"))
    p.add_argument("--steps", type=int, default=STEPS, help="PPO training steps of each policy")
    p.add_argument("--seed", type=int, default=0, help="training seed (SB3 and the sub-envs' starts)")
    p.add_argument("--reward", choices=["quadratic", "alive"], default="alive", help="training and eval reward")
    p.add_argument("--max-voltage", type=float, default=MAX_VOLTAGE, help="amplifier limit [V] of every env")
    p.add_argument(
        "--learning-rate", default=HYPERPARAMS["learning_rate"], help="PPO learning rate (a number or 'linear:START')"
    )
    p.add_argument("--n-envs", type=int, default=N_ENVS, help="PPO sub-envs")
    p.add_argument(
        "--reward-scale", type=float, default=REWARD_SCALE, help="the learner's rewards times this (rl.train)"
    )
    p.add_argument("--episodes", type=int, default=1000, help="evaluation episodes per row")
    p.add_argument("--eval-seed", type=int, default=10_000, help="seed of evaluation episode 0")
    p.add_argument("--reuse", action="store_true", help="reuse OUT's surrogate and policies; evaluate only")
    p.add_argument("--progress", action="store_true", help="progress bars while training")
    args = p.parse_args(argv)

    start_all = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    model = args.out / "surrogate" / "model.npz"
    falls = None
    if not (args.reuse and model.exists()):
        t = time.perf_counter()
        train_log = ri.log(CASE, 60.0, 5.0, seed=3, episodes=3)
        falls = len(train_log.metadata["falls"])
        narx = identify.fit_rig(train_log, ri.GAIN)
        model.parent.mkdir(parents=True, exist_ok=True)
        narx.save(model)
        timings["surrogate_s"] = time.perf_counter() - t
        print(f"surrogate: {len(train_log)} samples, {falls} falls, fit in {timings['surrogate_s']:.0f} s", flush=True)

    vmax = float(args.max_voltage)
    hyperparams = dict(HYPERPARAMS, learning_rate=args.learning_rate)
    residual = dict(
        controller="lsvf", lsvf_gain=[float(k) for k in ri.GAIN], max_episode_steps=EPISODE_STEPS, max_voltage=vmax
    )
    runs: dict[str, rl.TrainResult] = {}
    for name, kind in (("A-surrogate", "surrogate"), ("B-rig", "true")):
        folder = args.out / name
        if args.reuse and (folder / "run.json").exists():
            run = json.loads((folder / "run.json").read_text())
            runs[name] = rl.TrainResult(folder, folder / "policy.zip", folder / "progress.csv", run, None)
            continue
        env_kwargs = residual if kind == "surrogate" else rig_env_kwargs(ri.GAIN, vmax)
        print(f"training {name}: PPO, {args.steps} steps, seed {args.seed}", flush=True)
        result = rl.train(
            kind, out=folder, algo="ppo", steps=args.steps, model=model if kind == "surrogate" else None,
            seed=args.seed, reward=args.reward, hyperparams=hyperparams, progress=args.progress, n_envs=args.n_envs,
            reward_scale=args.reward_scale, **env_kwargs,
        )  # fmt: skip
        timings[f"train_{name}_s"] = result.run["wall_s"]
        print(f"  {result.run['wall_s']:.0f} s ({result.run['steps_per_s']:.0f} steps/s)", flush=True)
        runs[name] = result

    true_gain = control.lsvf_gain("quanser-ip02", **TRUTH)
    stiff_gain = control.lsvf_gain("quanser-ip02", poles=STIFF_POLES, **TRUTH)
    stiff = ", ".join(f"{p:g}" for p in STIFF_POLES).replace("(", "").replace(")", "")
    rows = [
        ("nominal LSVF (zero action)", zero_action, ri.GAIN, None),
        ("A: PPO trained on the surrogate", runs["A-surrogate"].policy_path, ri.GAIN, runs["A-surrogate"]),
        ("B: PPO trained on the rig", runs["B-rig"].policy_path, ri.GAIN, runs["B-rig"]),
        ("ceiling estimate: LSVF designed on the true parameters", zero_action, true_gain, None),
        (f"ceiling estimate: stiffer LSVF (poles {stiff}), true parameters", zero_action, stiff_gain, None),
    ]
    evaluations = []
    t = time.perf_counter()
    for label, policy, gain, _ in rows:
        # trust_pickle: our own files (policy_kwargs is pickled in the zip, which the safe loader refuses).
        ev = rl.evaluate(
            policy, "true", args.episodes, args.eval_seed, reward=args.reward, label=label, trust_pickle=True,
            **rig_env_kwargs(gain, vmax),
        )  # fmt: skip
        assert ev.max_steps == EPISODE_STEPS, ev.max_steps  # evaluate() counts against the truncation given
        evaluations.append(ev)
    timings["evaluate_s"] = time.perf_counter() - t
    ceiling = recoverable(args.episodes, args.eval_seed, vmax)
    total = time.perf_counter() - start_all

    lines = [
        f"| policy (residual on the LSVF) | held 10 s | return ({args.reward}) | length [steps] | RMS V [V] "
        "| max abs x [m] | training wall [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for ev, (_, _, _, run) in zip(evaluations, rows):
        s = ev.summary()
        wall = f"{run.run['wall_s']:.0f}" if run is not None else "-"
        lines.append(
            f"| {ev.label} | {100 * ev.full_fraction:.1f} % | {s['return_mean']:.1f} ± {s['return_std']:.1f} "
            f"| {s['length_mean']:.0f} | {s['rms_voltage_mean']:.2f} | {s['max_abs_x_mean']:.4f} | {wall} |"
        )
    table = "\n".join(lines) + "\n"
    note = (
        f"On the rig (hidden true parameters, IP02-like rig, +-{vmax:g} V), {args.episodes} episodes of {EPISODE_STEPS} steps "
        f"from seeds {args.eval_seed}..{args.eval_seed + args.episodes - 1}, deterministic. PPO {args.steps} steps "
        f"per policy, seed {args.seed}, {args.reward} reward (the learner's times {args.reward_scale:g}), {args.n_envs} envs, hyperparameters: defaults with {hyperparams}. "
        f"Linearised recoverability bound (true plant, +-{vmax:g} V): {100 * ceiling:.1f} % of the starts. "
        f"Timings [s]: {json.dumps({k: round(v) for k, v in timings.items()})}; whole run {total:.0f} s wall.\n"
    )
    (args.out / "table.md").write_text(table + "\n" + note)
    (args.out / "results.json").write_text(
        json.dumps(
            {
                "format": "servo-pendulum-rig-rl",
                "rows": [ev.to_json() for ev in evaluations],
                "runs": {k: r.run for k, r in runs.items()},
                "surrogate": str(model),
                "training_log_falls": falls,
                "recoverable_fraction": ceiling,
                "max_voltage": vmax,
                "hyperparameters": hyperparams,
                "timings_s": timings,
                "wall_s": total,
                "argv": sys.argv[1:],
            },
            indent=1,
            default=str,
        )
        + "\n"
    )
    print()
    print(table)
    print(note)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
