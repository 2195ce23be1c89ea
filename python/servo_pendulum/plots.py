"""Plots written by the CLI (matplotlib, headless Agg backend)."""

from __future__ import annotations

import os

import numpy as np


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise SystemExit('plotting needs matplotlib: pip install "servo-pendulum[plot]"') from e
    return plt


def plot_dataset(dataset, path: str | os.PathLike, max_seconds: float | None = 20.0) -> None:
    """The four states and the applied voltage against time, one panel each, episodes in turn."""
    plt = _pyplot()
    names = dataset.metadata.get("output_names", [f"y{i}" for i in range(dataset.y.shape[1])])
    units = dataset.metadata.get("output_units", [""] * dataset.y.shape[1])
    n_panels = dataset.y.shape[1] + dataset.u.shape[1]
    fig, axes = plt.subplots(n_panels, 1, figsize=(9, 1.8 * n_panels), sharex=True, constrained_layout=True)
    offset = 0.0
    for episode in dataset.episodes():
        t = episode.t + offset
        keep = t <= max_seconds if max_seconds is not None else np.ones(len(t), bool)
        color = None  # one colour per episode in every panel, so an episode's voltage lines up with its states
        for i in range(dataset.y.shape[1]):
            (line,) = axes[i].plot(t[keep], episode.y[keep, i], lw=0.8, color=color)
            color = line.get_color()
        for j in range(dataset.u.shape[1]):
            axes[dataset.y.shape[1] + j].plot(t[keep], episode.u[keep, j], lw=0.6, color=color)
        offset = t[-1] + dataset.dt
        if max_seconds is not None and offset > max_seconds:
            break
    for i, (name, unit) in enumerate(zip(names, units)):
        axes[i].set_ylabel(f"{name} [{unit}]")
    axes[-1].set_ylabel("V [V]")
    axes[-1].set_xlabel("time [s] (episodes one after another)")
    meta = dataset.metadata
    # collect_wide mixes excitation levels, so it has no single noise_std to name.
    recipe = (
        "wide-range recipe"
        if str(meta.get("source", "")).endswith("collect_wide")
        else f"noise {meta.get('noise_std', '?')} V"
    )
    episodes = f"{dataset.n_episodes} episode" + ("s" if dataset.n_episodes != 1 else "")
    fig.suptitle(
        f"closed-loop data: preset {meta.get('preset', '?')}, {recipe}, {episodes}, "
        f"{len(dataset)} samples"
        + (
            f" (first {max_seconds:g} s shown)"
            if max_seconds is not None and len(dataset) * dataset.dt > max_seconds
            else ""
        )
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
