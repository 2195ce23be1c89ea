"""The RL workflows of :mod:`servo_pendulum.workflow`: ``rl train`` and ``rl eval`` from their configs."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from servo_pendulum.errors import ConfigError
from servo_pendulum.policy import OBS_STATS_FILE

from .workflow_config import RlEvalConfig, RlTrainConfig, write_manifest

EVAL_FORMAT = "servo-pendulum-rl-eval"
EVAL_VERSION = 1


def _write_eval(evaluation, out: Path, plot: bool) -> list[Path]:
    """``out/eval-ENV.json`` and (``plot``) ``eval-ENV.png``; prints what it wrote."""
    from servo_pendulum import rl

    out.mkdir(parents=True, exist_ok=True)
    stem = f"eval-{evaluation.kind}"
    payload = {"format": EVAL_FORMAT, "format_version": EVAL_VERSION, **evaluation.to_json()}
    written = [out / f"{stem}.json"]
    from servo_pendulum.identify._files import write_text

    write_text(written[0], json.dumps(payload, indent=2) + "\n")
    if plot:
        rl.plot_evaluations([evaluation], out / f"{stem}.png")
        written.append(out / f"{stem}.png")
    print(f"wrote {out / (stem + '.json')}" + (f" and {stem}.png" if plot else ""))
    return written


@dataclass
class RlTrainRun:
    """What :func:`rl_train` made: SB3's :class:`~servo_pendulum.rl.TrainResult` and the evaluations."""

    result: Any
    evaluations: list = field(default_factory=list)


def rl_train(config: RlTrainConfig) -> RlTrainRun:
    """``servo-pendulum rl train``: train, then evaluate on the training env (and on the plant when
    that was the surrogate); writes what :func:`servo_pendulum.rl.train` does, eval-ENV.json/.png
    and manifest.json to ``config.out``."""
    from servo_pendulum import rl

    c = config
    if c.env == "surrogate" and c.model is None:
        raise ConfigError(
            "--env surrogate needs --model (the surrogate's .npz, e.g. runs/train/model.npz from 'servo-pendulum train')",
            "model",
        )
    if c.env == "true" and c.model is not None:
        raise ConfigError("--model applies to --env surrogate only", "model")
    if c.model is not None and not Path(c.model).exists():
        raise FileNotFoundError(f"no surrogate model at {c.model} (write one with 'servo-pendulum train --out DIR')")
    if c.eval_episodes < 0:
        raise ConfigError(f"--eval-episodes must be non-negative, got {c.eval_episodes}", "eval_episodes")
    print(f"training {c.algo.upper()} for {c.steps} steps on the {c.env} env ({c.reward} reward)", file=sys.stderr)
    result = rl.train(
        c.env,
        out=c.out,
        algo=c.algo,
        steps=c.steps,
        model=c.model,
        seed=c.seed,
        reward=c.reward,
        n_envs=c.n_envs,
        hyperparams=dict(c.hyperparams),
        normalize_obs=c.normalize_obs,
        progress=c.progress,
        plot=c.plot,
    )
    run = result.run
    print(f"trained in {run['wall_s']:.1f} s ({run['steps_per_s']:.0f} steps/s); wrote {c.out}/")
    outputs = [c.out / name for name in ("policy.zip", "progress.csv", "run.json", "sb3")]
    outputs += [c.out / OBS_STATS_FILE] * c.normalize_obs + [c.out / "returns.png"] * c.plot
    evaluations = []
    if c.eval_episodes:
        evaluations = [rl.evaluate(result.policy_path, c.env, c.eval_episodes, c.eval_seed, model=c.model)]
        if c.env == "surrogate":
            evaluations.append(rl.evaluate(result.policy_path, "true", c.eval_episodes, c.eval_seed))
        print()
        print(rl.markdown_table(evaluations))
        for ev in evaluations:
            outputs += _write_eval(ev, c.out, c.plot)
    write_manifest(c.out, c, outputs, {"wall_seconds": run["wall_s"]})
    return RlTrainRun(result, evaluations)


def rl_eval(config: RlEvalConfig):
    """``servo-pendulum rl eval``: seeded episodes of a saved policy or the LSVF; prints the table,
    writes eval-ENV.json/.png and manifest.json to ``config.out`` (default: the policy's folder)."""
    from servo_pendulum import rl

    c = config
    if c.env == "true" and c.model is not None:
        raise ConfigError("--model applies to --env surrogate only", "model")
    policy = rl.lsvf_policy() if c.policy == "lsvf" else rl.load_policy(c.policy, trust_pickle=c.trust_pickle)
    model = c.model
    if c.env == "surrogate" and model is None:
        trained_on = getattr(policy, "model", None)
        if trained_on is None:
            raise ConfigError(
                "--env surrogate needs --model (the surrogate's .npz): the policy was not trained on one", "model"
            )
        model = Path(trained_on)
        print(f"on the surrogate the policy was trained on: {model}", file=sys.stderr)
    if model is not None and not Path(model).exists():
        raise FileNotFoundError(f"no surrogate model at {model}")
    evaluation = rl.evaluate(policy, c.env, c.episodes, c.seed, model=model, reward=c.reward)
    print(rl.markdown_table([evaluation]))
    if c.out is not None:
        out = Path(c.out)
    elif c.policy == "lsvf":
        out = Path("runs/rl/lsvf")
    else:
        out = Path(c.policy) if Path(c.policy).is_dir() else Path(c.policy).parent
    written = _write_eval(evaluation, out, c.plot)
    # Beside rl train's own manifest, not over it.
    if not (out / "manifest.json").exists() or json.loads((out / "manifest.json").read_text()).get("kind") == "rl-eval":
        write_manifest(out, c.replace(model=model, out=out), written)
    return evaluation


__all__ = ["EVAL_FORMAT", "EVAL_VERSION", "RlTrainRun", "rl_eval", "rl_train"]
