"""Training on the surrogate, testing on the plant (the table in README.md and docs/rl.md).

Trains the default surrogate (``servo-pendulum train`` with its defaults, or loads ``--model``),
then with the same algorithm, hyperparameters, step budget and seed trains policy A on the
surrogate only and policy B on the true plant only, and evaluates on seeded episodes that no
training run started from (episode i: reset seeded ``--eval-seed + i``):

- A, B and the LSVF (the pole-placement reference controller) on the true plant;
- A, B and the LSVF on the surrogate (how well the surrogate predicts each policy's outcome).

Prints a markdown table (mean +- std episode length [steps] and return, fraction held for the
whole 1000 steps = 10 s, episodes the surrogate cut out of domain, mean RMS voltage [V] and
largest |x| [m] per episode, training wall time) and the
ceiling no controller can pass: the fraction of the evaluation starts inside the +-24 V
recoverability bound of the linearised plant (below). Returns are reported in ``--eval-reward``
("quadratic" by default, whatever the training reward: with "alive" the return would only
repeat the length, the quadratic one also scores how tightly x and theta are held and at what
voltage). It writes OUT/table.md, OUT/results.json, OUT/evaluation.png and each policy's run folder
(OUT/A-surrogate-seedS, OUT/B-true-seedS). Each policy is trained once per seed of ``--seeds``
(default 0, 1, 2) and every seed gets its rows: RL outcomes vary between seeds, and one run says
little. The defaults (PPO, 1 M steps, 1000 episodes a row) took 837 s on 2 cores.

    python experiments/surrogate_vs_plant_rl.py --out runs/surrogate_vs_plant            # defaults
    python experiments/surrogate_vs_plant_rl.py --model runs/train/model.npz --steps 200000 --seeds 0  # quicker
    python experiments/surrogate_vs_plant_rl.py --out runs/surrogate_vs_plant --reuse    # re-evaluate only
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from servo_pendulum import rl
from servo_pendulum.cli import main as cli_main


def recoverable(episodes: int, seed: int, max_voltage: float = 24.0) -> np.ndarray:
    """Which starts (episode i: reset seeded seed + i) any controller could hold, on the linearised plant.

    The unstable mode ``z = w . s`` (``w`` the left eigenvector of ``A`` for its eigenvalue
    ``lam = +5.45 1/s``) obeys ``z' = lam z + (w . B) V``: with ``|V| <= max_voltage`` it can be
    brought back only from ``|z| < |w . B| max_voltage / lam``. Beyond that it grows whatever the
    voltage, so the fraction of starts inside is the most any policy can hold (the nonlinearity
    at 0.05 rad is small: no evaluated policy has held a start beyond it).
    """
    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401
    from servo_pendulum.envs import linearize

    A, B = linearize("paper")
    lam, left = np.linalg.eig(A.T)
    k = int(np.argmax(lam.real))
    w = left[:, k].real
    reach = abs(w @ B[:, 0]) * max_voltage / lam[k].real
    env = gym.make("ServoPendulum-v0")
    starts = np.array([env.reset(seed=seed + i)[0] for i in range(episodes)], dtype=np.float64)
    return np.abs(starts @ w) < reach


def _seeds(text: str) -> list[int]:
    return [int(s) for s in text.split(",") if s.strip()]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument(
        "--model", type=Path, default=None, help="surrogate .npz (default: train one with 'servo-pendulum train')"
    )
    p.add_argument("--algo", choices=rl.ALGOS, default="ppo")
    p.add_argument("--steps", type=int, default=1_000_000, help="training steps of each policy")
    p.add_argument("--reward", choices=["quadratic", "alive"], default=rl.DEFAULT_REWARD, help="training reward")
    p.add_argument(
        "--eval-reward", choices=["quadratic", "alive"], default="quadratic", help="reward the returns are reported in"
    )
    p.add_argument("--seeds", type=_seeds, default=[0, 1, 2], help="training seeds, comma-separated")
    p.add_argument("--episodes", type=int, default=1000, help="evaluation episodes per row")
    p.add_argument(
        "--eval-seed", type=int, default=10_000, help="seed of evaluation episode 0 (far from training starts)"
    )
    p.add_argument("--out", type=Path, default=Path("runs/surrogate_vs_plant"))
    p.add_argument("--progress", action="store_true", help="progress bars while training")
    p.add_argument(
        "--reuse",
        action="store_true",
        help="evaluate the surrogate and policies already in OUT (from an earlier run with the same settings) "
        "instead of training them again; training wall times come from their run.json",
    )
    args = p.parse_args(argv)

    start_all = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    model = args.model
    surrogate_s = None
    if model is None and args.reuse and (args.out / "surrogate" / "model.npz").exists():
        model = args.out / "surrogate" / "model.npz"
    elif model is None:
        start = time.perf_counter()
        if cli_main(["train", "--out", str(args.out / "surrogate"), "--no-plot", "--no-progress"]) != 0:
            return 1
        surrogate_s = time.perf_counter() - start
        model = args.out / "surrogate" / "model.npz"

    runs: list[tuple[str, int, rl.TrainResult]] = []
    for seed in args.seeds:
        for name, kind in (("A", "surrogate"), ("B", "true")):
            folder = args.out / f"{name}-{kind}-seed{seed}"
            if args.reuse and (folder / "run.json").exists():
                run = json.loads((folder / "run.json").read_text())
                runs.append(
                    (name, seed, rl.TrainResult(folder, folder / "policy.zip", folder / "progress.csv", run, None))
                )
                continue
            print(
                f"training {name}: {args.algo.upper()} on the {kind} env, {args.steps} steps, seed {seed}",
                file=sys.stderr,
            )
            result = rl.train(
                kind,
                out=folder,
                algo=args.algo,
                steps=args.steps,
                model=model if kind == "surrogate" else None,
                seed=seed,
                reward=args.reward,
                progress=args.progress,
            )
            print(f"  {result.run['wall_s']:.0f} s ({result.run['steps_per_s']:.0f} steps/s)", file=sys.stderr)
            runs.append((name, seed, result))

    lsvf = rl.lsvf_policy()
    rows: list[tuple[rl.Evaluation, float | None]] = []
    for kind in ("true", "surrogate"):
        surrogate = model if kind == "surrogate" else None
        for name, seed, result in runs:
            label = f"{name}: trained on the {result.run['env']} env" + (
                f" (seed {seed})" if len(args.seeds) > 1 else ""
            )
            ev = rl.evaluate(
                result.policy_path,
                kind,
                args.episodes,
                args.eval_seed,
                model=surrogate,
                reward=args.eval_reward,
                label=label,
            )
            rows.append((ev, result.run["wall_s"]))
        rows.append(
            (
                rl.evaluate(
                    lsvf,
                    kind,
                    args.episodes,
                    args.eval_seed,
                    model=surrogate,
                    reward=args.eval_reward,
                    label="LSVF (pole placement)",
                ),
                None,
            )
        )

    lines = rl.markdown_table([ev for ev, _ in rows]).splitlines()
    lines[0] += " training wall [s] |"
    lines[1] += "---|"
    for i, (_, wall) in enumerate(rows):
        lines[i + 2] += f" {wall:.0f} |" if wall is not None else " - |"
    table = "\n".join(lines) + "\n"
    ceiling = recoverable(args.episodes, args.eval_seed)
    beyond = [ev.label for ev, _ in rows if ev.kind == "true" and np.any((ev.lengths >= ev.max_steps) & ~ceiling)]
    total = time.perf_counter() - start_all
    hyper = runs[0][2].run
    note = (
        f"Ceiling: {100 * ceiling.mean():.1f} % of these starts are inside the +-24 V recoverability bound of the "
        f"linearised plant"
        + (f" (held beyond it: {', '.join(beyond)})" if beyond else " (no policy held one beyond it)")
        + ".\n"
        f"{args.algo.upper()}, {args.steps} steps per policy, {hyper['n_envs']} envs, training reward {args.reward}, "
        f"returns in the {args.eval_reward} reward, "
        f"hyperparameters {json.dumps(hyper['hyperparameters'])}, observations normalised; "
        f"{args.episodes} episodes per row from seeds {args.eval_seed}..{args.eval_seed + args.episodes - 1}; "
        f"surrogate {model}"
        + (f" (trained in {surrogate_s:.0f} s)" if surrogate_s is not None else "")
        + (f"; evaluation only (--reuse): {total:.0f} s wall\n" if args.reuse else f"; whole run {total:.0f} s wall\n")
    )
    (args.out / "table.md").write_text(table + "\n" + note)
    (args.out / "results.json").write_text(
        json.dumps(
            {
                "format": "servo-pendulum-surrogate-vs-plant-rl",
                "format_version": 1,
                "rows": [{**ev.to_json(), "training_wall_s": wall} for ev, wall in rows],
                "runs": [r.run for _, _, r in runs],
                "surrogate": str(model),
                "surrogate_train_s": surrogate_s,
                "wall_s": total,
                "argv": sys.argv[1:],
                "recoverable_fraction": float(ceiling.mean()),
            },
            indent=2,
            default=str,
        )
        + "\n"
    )
    rl.plot_evaluations([ev for ev, _ in rows], args.out / "evaluation.png")
    print()
    print(table)
    print(note)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
