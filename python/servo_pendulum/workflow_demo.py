"""``servo-pendulum compare`` and ``demo``: the surrogate env against the true env, and the
quickstart's main job (train, then compare, then one report). Also reachable as
``servo_pendulum.workflow.compare_surrogate`` / ``demo``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from servo_pendulum.errors import ConfigError

from . import workflow
from .workflow import DEMO_FORMAT, DEMO_VERSION, TrainRun, _log
from .workflow_config import CompareConfig, DemoConfig, TrainConfig, write_manifest

# compare and demo -------------------------------------------------------------------------------


def compare_surrogate(config: CompareConfig, *, model: Path | None = None):
    """``servo-pendulum compare``: the :class:`~servo_pendulum.identify.compare.Comparison`, its
    report.md/.json and (``plot``) PNGs in ``config.out``. ``model`` overrides ``config.model``."""
    from servo_pendulum.identify.compare import compare

    c = config
    path = model if model is not None else c.model
    if path is None:
        raise ConfigError("compare needs a model (the .npz from 'servo-pendulum train')", "model")
    result = compare(
        path,
        policy=c.policy,
        episodes=c.episodes,
        steps=c.steps,
        noise_std=c.noise_std,
        seed=c.seed,
        open_loop=c.open_loop,
        tolerance=c.tolerance,
        progress=c.progress,
        trust_pickle=c.trust_pickle,
    )
    outputs = result.write(c.out, plots=c.plot)
    write_manifest(c.out, c.replace(model=Path(path)), outputs, {"wall_seconds": result.wall_seconds})
    return result


@dataclass
class DemoRun:
    """What :func:`demo` made: the training run, the comparison, the wall times [s]."""

    train: TrainRun
    comparison: Any
    walls: dict[str, float]
    out: Path


def demo(config: DemoConfig) -> DemoRun:
    """``servo-pendulum demo``: :func:`train_surrogate` with ``train``'s defaults (``preset`` and
    ``seed`` passed on), then :func:`compare_surrogate` of its model; out/train/, out/compare/,
    out/report.md and out/report.json (wall times)."""
    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401  (registers the envs)
    from servo_pendulum.identify import compare as cmp

    c = config
    start = time.perf_counter()
    # Fail now rather than after training.
    cmp.check_policy(c.policy)
    if cmp.SURROGATE_ID not in gym.registry:
        raise ValueError(f"{cmp.SURROGATE_ID} is not registered in this installation")
    train_config = c.train_config()
    argv = train_argv(train_config)
    _log(f"[1/2] servo-pendulum {' '.join(argv)}")
    run = workflow.train_surrogate(train_config)  # through the module: tests stand in for it
    train_wall = time.perf_counter() - start
    _log(f"[2/2] compare {run.chosen} with the true env: {c.episodes} episodes, policy {c.policy}")
    compare_config = CompareConfig(
        model=run.model_path,
        policy=c.policy,
        episodes=c.episodes,
        steps=c.steps,
        noise_std=c.noise_std,
        seed=c.seed,
        tolerance=c.tolerance,
        progress=c.progress,
        plot=c.plot,
        out=c.out / "compare",
        trust_pickle=c.trust_pickle,
    )
    result = compare_surrogate(compare_config)
    wall = time.perf_counter() - start
    walls = {"total": wall, "train": train_wall, "compare": wall - train_wall}
    from servo_pendulum.identify._files import write_text

    write_text(c.out / "report.md", _demo_report(argv, run, result, walls, plots=c.plot))
    payload = {
        "format": DEMO_FORMAT,
        "format_version": DEMO_VERSION,
        "wall_seconds": walls,
        "train": {
            "chosen": run.chosen,
            "n_params": run.n_params,
            "table": "train/table.json",
            "model": "train/model.npz",
        },
        "compare": {
            "report": "compare/report.json",
            **{k: v for k, v in result.to_dict().items() if k not in ("episodes", "format", "format_version")},
        },
    }
    write_text(c.out / "report.json", json.dumps(payload, indent=2))
    write_manifest(
        c.out,
        c,
        [c.out / "report.md", c.out / "report.json", c.out / "train", c.out / "compare"],
        {"wall_seconds": walls},
    )
    return DemoRun(run, result, walls, c.out)


def train_argv(config: TrainConfig) -> list[str]:
    """The ``servo-pendulum train`` arguments of ``demo``'s training stage (what its report prints)."""
    argv = ["train", "--preset", config.preset, "--seed", str(config.seed), "--out", str(config.out)]
    return argv + ["--no-plot"] * (not config.plot) + ["--no-progress"] * (not config.progress)


def _demo_report(train_argv: list[str], run: TrainRun, result, walls: dict[str, float], *, plots: bool) -> str:
    """DIR/report.md of ``demo``: both stages, linking each stage's own report and plots."""
    lines = [
        "# servo-pendulum demo: a surrogate trained, then checked against the plant",
        "",
        f"Wall time {walls['total']:.1f} s: training {walls['train']:.1f} s, comparison {walls['compare']:.1f} s.",
        "",
        "## 1. Training",
        "",
        f"`servo-pendulum {' '.join(train_argv)}` (train's defaults): candidates trained side by side, the one "
        f"best in closed-loop free run on validation data kept. Chosen: **{run.chosen}** ({run.n_params} parameters), "
        "saved as [train/model.npz](train/model.npz); the full table is [train/table.md](train/table.md).",
        "",
        run.table.rstrip(),
        "",
    ]
    if plots:
        lines += [
            "Plots: [one-step regression](train/regression.png), [closed-loop free run on test data]"
            "(train/validation.png), [k-step error growth](train/kstep.png).",
            "",
        ]
    lines += [
        "## 2. Surrogate env against true env",
        "",
        "The full report, with every episode, is [compare/report.md](compare/report.md).",
        "",
        result.summary_markdown().rstrip(),
        "",
    ]
    if plots:
        lines += [
            "![true against surrogate](compare/trajectories.png)",
            "",
            "![error growth with horizon](compare/error_growth.png)",
            "",
        ]
    return "\n".join(lines)
