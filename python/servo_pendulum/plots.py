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
        raise ImportError('plotting needs matplotlib: pip install "servo-pendulum[plot]"', name="matplotlib") from e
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
    from servo_pendulum.identify._files import save_figure

    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_free_run(panels, path: str | os.PathLike, *, band: tuple[float, float], members: int) -> None:
    """``servo-pendulum identify``'s plot: one column per record (estimation, test), one row per
    output: the measured output, the ensemble's free run (the members' median) with the members'
    ``band`` quantiles shaded, and ARX's free run, against time [s]. Each panel dict holds
    ``label``, ``dt`` [s], ``y`` (T, n_y), ``names``, ``ensemble`` = (L, free run (T - L, n_y),
    band (2, T - L, n_y) or None), ``arx`` = (L, free run) and the free-run RMSEs ``rmse``,
    ``arx_rmse`` (None where a run diverged)."""
    plt = _pyplot()
    n_y = panels[0]["y"].shape[1]
    fig, axes = plt.subplots(
        n_y,
        len(panels),
        figsize=(6.5 * len(panels), 1.0 + 2.6 * n_y),
        squeeze=False,
        sharex="col",
        constrained_layout=True,
    )

    def rmse(v):
        return "diverged" if v is None or not np.isfinite(v) else f"{v:.4g}"

    for j, p in enumerate(panels):
        y, dt = p["y"], p["dt"]
        t = np.arange(len(y)) * dt
        L, free, spread = p["ensemble"]
        La, arx = p["arx"]
        for i in range(n_y):
            ax = axes[i, j]
            ax.plot(t, y[:, i], lw=0.8, color="k", label="measured")
            if spread is not None:
                ax.fill_between(
                    t[L:],
                    spread[0, :, i],
                    spread[1, :, i],
                    color="tab:blue",
                    alpha=0.25,
                    lw=0,
                    label=f"members' {int(100 * band[0])}-{int(100 * band[1])} % band ({members} members)",
                )
            ax.plot(t[L:], free[:, i], lw=0.9, color="tab:blue", label=f"identify.fit (RMSE {rmse(p['rmse'][i])})")
            ax.plot(
                t[La:], arx[:, i], lw=0.7, color="tab:orange", ls="--", label=f"ARX (RMSE {rmse(p['arx_rmse'][i])})"
            )
            # A diverging ARX run must not squash the rest: the view is the measured range, widened.
            lo, hi = float(np.min(y[:, i])), float(np.max(y[:, i]))
            pad = 0.5 * (hi - lo) if hi > lo else 1.0
            ax.set_ylim(lo - pad, hi + pad)
            ax.set_ylabel(p["names"][i])
            ax.legend(loc="best", fontsize=7)
        axes[0, j].set_title(p["label"], fontsize=9)
        axes[-1, j].set_xlabel("time [s]")
    fig.suptitle("free run from the first L measured samples against the measured output")
    from servo_pendulum.identify._files import save_figure

    save_figure(fig, path, dpi=110)
    plt.close(fig)
