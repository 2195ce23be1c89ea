"""The figures of :mod:`servo_pendulum.rl`: returns against training steps, evaluation box plots."""

from __future__ import annotations

import os

import numpy as np

from .rl_evaluation import Evaluation
from .rl_training import read_progress


def plot_returns(progress_csv: str | os.PathLike, path: str | os.PathLike, title: str = "") -> None:
    """Mean episode return and length against training steps, from ``progress.csv``."""
    from servo_pendulum.plots import _pyplot

    plt = _pyplot()
    data = read_progress(progress_csv)
    keep = np.isfinite(data["ep_return_mean"])
    steps = data["timesteps"][keep]
    # A row holds few episodes once they last 1000 steps: smooth over about 1/50 of the run,
    # weighting each row by its number of episodes.
    counts = np.diff(data["episodes"], prepend=0.0)[keep]
    window = max(1, len(steps) // 50)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True, constrained_layout=True)
    for ax, column, color, ylabel in (
        (top, "ep_return_mean", "tab:blue", "episode return (mean)"),
        (bottom, "ep_length_mean", "tab:green", "episode length [steps]"),
    ):
        values = data[column][keep]
        if window > 1:  # the raw rows faint behind their smoothed curve
            ax.plot(steps, values, lw=0.6, color=color, alpha=0.35)
        else:  # a short run: the rows themselves are the curve
            ax.plot(steps, values, lw=1.2, color=color, marker="o", ms=3)
        if window > 1:
            kernel = np.ones(window)
            smooth = np.convolve(values * counts, kernel)[: len(values)] / np.convolve(counts, kernel)[: len(values)]
            ax.plot(steps, smooth, lw=1.4, color=color, label=f"weighted mean of {window} rows")
            ax.legend(loc="lower right", fontsize=8)
        ax.set_ylabel(ylabel)
    bottom.set_xlabel("training steps")
    if title:
        top.set_title(title)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    from servo_pendulum.identify._files import save_figure

    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_evaluations(evaluations: list[Evaluation], path: str | os.PathLike) -> None:
    """Box plots of episode length and return, one box per evaluation."""
    from servo_pendulum.plots import _pyplot

    plt = _pyplot()
    labels = [f"{e.label}\non {e.kind}" for e in evaluations]
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 2.6 * len(evaluations) + 2), 4.2), constrained_layout=True)
    for ax, what, ylabel in ((axes[0], "lengths", "episode length [steps]"), (axes[1], "returns", "episode return")):
        ax.boxplot([getattr(e, what) for e in evaluations], showmeans=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, axis="y")
    episodes = ", ".join(sorted({str(e.episodes) for e in evaluations}))
    fig.suptitle(f"{episodes} seeded episodes each (deterministic actions)")
    from servo_pendulum.identify._files import save_figure

    save_figure(fig, path, dpi=110)
    plt.close(fig)
