"""The paper's study: NARX networks of several hidden sizes on the same data (its Table 2),
regression plots (its Fig. 4) and actual-versus-network curves (its Fig. 5), beside a linear ARX.

Every network is judged two ways: one-step MSE on the training, validation and test samples (what
the paper reports), and the fit per state of a closed-loop free run on held-out data (what a
learned-model environment needs: the LSVF acting on the model's own predicted states, driven by
the held-out excitation ``w = u + K y``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_pendulum.errors import DataError

from . import metrics, stability
from ._files import save_figure, write_text
from .arx import ArxModel
from .dataset import Dataset
from .narx import NarxModel

STATE_NAMES = ["x", "x_dot", "theta", "theta_dot"]


@dataclass
class StudyRow:
    model: str
    hidden: int | None
    n_params: int
    epochs: int | None
    best_epoch: int | None
    stop_reason: str
    mse_train: float
    mse_validation: float
    mse_test: float
    free_run_fit: list[float]
    train_seconds: float
    spectral_radius: float = float("nan")
    extra: dict[str, Any] = field(default_factory=dict)


def _pooled_one_step(predict, dataset: Dataset, lag: int) -> tuple[np.ndarray, np.ndarray]:
    preds, targets = [], []
    for ep in dataset.episodes():
        if len(ep) > lag:
            preds.append(predict(ep.u, ep.y))
            targets.append(ep.y[lag:])
    return np.vstack(preds), np.vstack(targets)


def excitation(dataset: Dataset) -> np.ndarray:
    """The excitation ``w`` (T,) [V] of a single-gain dataset: the recorded one when the dataset
    has it, else ``u + K y`` (exact wherever the amplifier did not saturate)."""
    if dataset.w is not None:
        return dataset.w[:, 0].copy()
    k = np.asarray(dataset.metadata["gain"], dtype=np.float64)
    return dataset.u[:, 0] + dataset.y @ k


def episode_controls(data: Dataset) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each episode's ``(w (T, 1) excitation [V], K (4,) LSVF gain)``: the recorded excitation when
    the dataset has it, else ``u + K y`` (exact wherever the amplifier did not saturate)."""
    gains = data.episode_gains()
    if gains is None:
        raise DataError("closed-loop evaluation needs the LSVF gain of every episode (dataset metadata 'gain')", "gain")
    out = []
    for k, ep in zip(gains, data.episodes()):
        w = ep.w if ep.w is not None else ep.u + (ep.y @ k)[:, None]
        out.append((np.asarray(w, dtype=np.float64), np.asarray(k, dtype=np.float64)))
    return out


def free_run(model, heldout: Dataset) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Closed-loop free run on every held-out episode long enough: ``[(y, y_hat, u_hat), ...]``
    from ``L`` on, each episode with its own LSVF gain and excitation."""
    vmax = float(heldout.metadata.get("max_voltage", np.inf))
    out = []
    for ep, (w, k) in zip(heldout.episodes(), episode_controls(heldout)):
        if len(ep) <= model.max_lag:
            continue
        y_hat, u_hat = model.simulate_closed_loop(w, ep.y, ep.u, k, max_voltage=vmax)
        out.append((ep.y[model.max_lag :], y_hat, u_hat))
    return out


def free_run_fit(runs) -> list[float]:
    y = np.vstack([r[0] for r in runs])
    y_hat = np.vstack([r[1] for r in runs])
    if not np.all(np.isfinite(y_hat)):
        return [float("-inf")] * y.shape[1]
    return [float(v) for v in np.atleast_1d(metrics.fit_percent(y, y_hat))]


def _radius(model, heldout: Dataset) -> float:
    """Spectral radius of the model's closed loop at upright with the held-out data's (first) gain."""
    gains = heldout.episode_gains()
    return float("nan") if gains is None else stability.model_spectral_radius(model, gains[0])


def evaluate_narx(model: NarxModel, data: Dataset, heldout: Dataset, seconds: float) -> StudyRow:
    pred, target = _pooled_one_step(model.predict, data, model.max_lag)
    n = len(target)
    val, test = model.validation_indices, model.test_indices
    train = np.setdiff1d(np.arange(n), np.concatenate([val, test]))
    mse = lambda idx: float(np.mean((pred[idx] - target[idx]) ** 2)) if len(idx) else float("nan")  # noqa: E731
    return StudyRow(
        model=f"NARX {model.hidden}",
        hidden=model.hidden,
        n_params=model.n_params,
        epochs=int(model.history["epoch"][-1]),
        best_epoch=model.best_epoch,
        stop_reason=model.stop_reason,
        mse_train=mse(train),
        mse_validation=mse(val),
        mse_test=mse(test),
        free_run_fit=free_run_fit(free_run(model, heldout)),
        train_seconds=seconds,
        spectral_radius=_radius(model, heldout),
    )


def fit_arx(data: Dataset, input_lags: int = 2, output_lags=2) -> NarxModel:
    """The ARX baseline: least squares on the NARX regressors (no hidden neurons, never across an
    episode boundary), held as a :class:`NarxModel` like ``servo-pendulum train``'s ``arx``."""
    import warnings

    from .narx import RedundantRegressorWarning

    with warnings.catch_warnings():
        # The networks on the same regressors say it already; least squares takes the minimum-norm fit.
        warnings.simplefilter("ignore", RedundantRegressorWarning)
        return ArxModel.fit_dataset(data, input_lags=input_lags, output_lags=output_lags)


def evaluate_arx(data: Dataset, heldout: Dataset, input_lags: int, output_lags) -> tuple[NarxModel, StudyRow]:
    start = time.perf_counter()
    arx = fit_arx(data, input_lags, output_lags)
    seconds = time.perf_counter() - start
    pred, target = _pooled_one_step(arx.predict, data, arx.max_lag)
    m = float(np.mean((pred - target) ** 2))
    row = StudyRow(
        "ARX (linear)",
        None,
        arx.n_params,
        None,
        None,
        "least squares",
        m,
        float("nan"),
        float("nan"),
        free_run_fit(free_run(arx, heldout)),
        seconds,
        _radius(arx, heldout),
        {"note": "one-step MSE over all samples"},
    )
    return arx, row


def run(
    data: Dataset,
    heldout: Dataset,
    hidden_sizes: list[int],
    *,
    input_lags: int = 2,
    output_lags=2,
    seed: int = 0,
    progress: bool = True,
    **fit_options: Any,
) -> tuple[list[StudyRow], dict[int, NarxModel], NarxModel]:
    """Fit one network per hidden size and the ARX baseline; evaluate all on ``heldout``."""
    rows, models = [], {}
    for h in hidden_sizes:
        start = time.perf_counter()
        model = NarxModel.fit_dataset(
            data, input_lags=input_lags, output_lags=output_lags, hidden=h, seed=seed, progress=progress, **fit_options
        )
        seconds = time.perf_counter() - start
        models[h] = model
        rows.append(evaluate_narx(model, data, heldout, seconds))
    arx, arx_row = evaluate_arx(data, heldout, input_lags, output_lags)
    rows.append(arx_row)
    return rows, models, arx


def _fmt_fit(v: float) -> str:
    return "diverged" if not np.isfinite(v) or v < -999 else f"{v:.2f}"


def table_markdown(rows: list[StudyRow], heldout_seconds: float, plant_radius: float | None = None) -> str:
    rho = "rho" if plant_radius is None else f"rho (plant {plant_radius:.4f})"
    head = (
        "| model | params | epochs (best) | stop | train MSE | val MSE | test MSE | "
        + " | ".join(f"free-run fit {s} %" for s in STATE_NAMES)
        + f" | {rho} | train s |\n"
    )
    head += "|" + "---|" * (9 + len(STATE_NAMES)) + "\n"
    lines = []
    for r in rows:
        epochs = "-" if r.epochs is None else f"{r.epochs} ({r.best_epoch})"
        fits = " | ".join(_fmt_fit(v) for v in r.free_run_fit)
        mse = " | ".join("-" if not np.isfinite(v) else f"{v:.3e}" for v in (r.mse_train, r.mse_validation, r.mse_test))
        lines.append(
            f"| {r.model} | {r.n_params} | {epochs} | {r.stop_reason} | {mse} | {fits} | {r.spectral_radius:.4f} "
            f"| {r.train_seconds:.1f} |"
        )
    note = (
        f"\nOne-step MSE in target units over all four states (trainlm's `perf`). Free-run fit: MATLAB "
        f"`compare` fit per state of a closed-loop free run (LSVF on the model's own states) over "
        f"{heldout_seconds:g} s of held-out data; 'diverged' when the run left the finite numbers. "
        "ARX: least squares on the same regressors; its one-step MSE is over all samples. rho: spectral "
        "radius of the model's closed loop linearised at upright (above 1: small errors grow in closed-loop "
        "free run), beside the sampled plant's.\n"
    )
    return head + "\n".join(lines) + "\n" + note


#: ``table.json`` of ``servo-pendulum sweep``: its format name and version.
TABLE_FORMAT = "servo-pendulum-sweep-table"
TABLE_VERSION = 1


def write(
    rows: list[StudyRow], out: Path, heldout_seconds: float, extra: dict[str, Any], plant_radius: float | None = None
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "table.md", table_markdown(rows, heldout_seconds, plant_radius))
    payload = {"format": TABLE_FORMAT, "format_version": TABLE_VERSION, "rows": [r.__dict__ for r in rows], **extra}
    write_text(out / "table.json", json.dumps(payload, indent=2, default=float))


# Figures --------------------------------------------------------------------------------------


def _pyplot():
    from servo_pendulum.plots import _pyplot as get

    return get()


def plot_regression(model: NarxModel, data: Dataset, path: Path, max_points: int = 3000) -> None:
    """Fig. 4 style: one-step network output against target per state, by data set, with R."""
    plt = _pyplot()
    pred, target = _pooled_one_step(model.predict, data, model.max_lag)
    n = len(target)
    sets = {
        "validation": model.validation_indices,
        "test": model.test_indices,
    }
    sets = {"training": np.setdiff1d(np.arange(n), np.concatenate(list(sets.values()))), **sets}
    colors = {"training": "tab:blue", "validation": "tab:green", "test": "tab:red"}
    rng = np.random.default_rng(0)
    fig, axes = plt.subplots(2, 2, figsize=(9, 8), constrained_layout=True)
    for i, ax in enumerate(axes.flat):
        for name, idx in sets.items():
            if len(idx) == 0:
                continue
            r = np.corrcoef(target[idx, i], pred[idx, i])[0, 1]
            show = idx if len(idx) <= max_points else rng.choice(idx, max_points, replace=False)
            label = f"{name}: R={r:.5f}, 1-R={1 - r:.1e}"  # R rounds to 1.00000 for good fits: 1-R tells them apart
            ax.scatter(target[show, i], pred[show, i], s=3, alpha=0.5, color=colors[name], label=label)
        lo, hi = target[:, i].min(), target[:, i].max()
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_title(STATE_NAMES[i])
        ax.set_xlabel("target")
        ax.set_ylabel("network output (one-step)")
        ax.legend(fontsize=7, markerscale=3)
    kind = "NARX" if not getattr(model, "linear", False) else f"{model.structure} NARX"
    fig.suptitle(f"Regression, {kind} {model.hidden} hidden ({model.n_params} parameters)")
    save_figure(fig, path, dpi=100)
    plt.close(fig)


_UNITS = ["x [m]", "x_dot [m/s]", "theta [rad]", "theta_dot [rad/s]"]


def _plant_envelope(y: np.ndarray, margin: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Per state, the plant's range widened by ``margin`` of its span on each side: the axes'
    limits, and the band a free run is drawn in until it leaves it."""
    lo, hi = y.min(axis=0), y.max(axis=0)
    span = np.where(hi > lo, hi - lo, np.maximum(np.abs(hi), 1e-12))
    return lo - margin * span, hi + margin * span


def _envelope_exit(y_hat: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int | None:
    """First sample at which the run is outside the envelope in any state (or not finite), else None."""
    outside = ~np.isfinite(y_hat) | (y_hat < lo) | (y_hat > hi)
    rows = np.flatnonzero(outside.any(axis=1))
    return int(rows[0]) if len(rows) else None


def plot_validation(model, arx, heldout: Dataset, path: Path, label: str | None = None) -> None:
    """Fig. 5 style: per state and for the voltage, the held-out plant against the closed-loop free
    run (left) and the model's error (right). The axes follow the plant; a run that diverges is drawn
    until it leaves the plant's envelope (its range widened by half its span) and marked there."""
    plt = _pyplot()
    ep = next(heldout.episodes())
    assert ep.t is not None  # Dataset.__post_init__ fills it
    # Per run: name, colour, line style, time [s], measured (T, 5) and simulated (T, 5) states and voltage.
    runs = []
    styles = [(label or f"NARX {model.hidden}", model, "tab:red", "--"), ("ARX", arx, "tab:blue", ":")]
    for name, m, color, ls in styles:
        if m is None:
            continue
        y, y_hat, u_hat = free_run(m, heldout)[0]
        lag = m.max_lag  # ARX may have other lags than the model: each run from its own first sample
        runs.append((name, color, ls, ep.t[lag:], np.column_stack([y, ep.u[lag:, 0]]), np.column_stack([y_hat, u_hat])))
    t, meas = runs[0][3], runs[0][4]
    lo, hi = _plant_envelope(meas)
    fig, axes = plt.subplots(
        5, 2, figsize=(13, 11), sharex=True, constrained_layout=True, gridspec_kw={"width_ratios": [3, 2]}
    )
    for i in range(5):
        axes[i, 0].plot(t, meas[:, i], color="k", lw=1.0, label="plant (held out)")
    notes, inside_errors = [], []
    for name, color, ls, tr, yr, yr_hat in runs:
        k = _envelope_exit(yr_hat[:, :4], lo[:4], hi[:4])  # judged on the states; the voltage follows them
        end = len(tr) if k is None else k + 1  # with the first sample outside, so the line reaches the edge
        for i in range(5):
            axes[i, 0].plot(tr[:end], yr_hat[:end, i], color=color, lw=0.9, ls=ls, label=name)
            axes[i, 1].plot(
                tr[:end],
                yr_hat[:end, i] - yr[:end, i],
                color=color,
                lw=0.8,
                label=name,
                zorder=3 if name == runs[0][0] else 2,
            )  # the model's error above ARX's
            if k is not None:
                axes[i, 0].plot(tr[k], np.clip(yr_hat[k, i], lo[i], hi[i]), marker="X", color=color, ms=9)
                for ax in axes[i]:
                    ax.axvline(tr[k], color=color, lw=0.8, alpha=0.6)
        if k is not None:
            notes.append(f"{name} left the plant's envelope at t = {tr[k]:.2f} s (X) and is drawn up to there")
        else:
            inside_errors.append(np.abs(yr_hat - yr).max(axis=0))
    for i, unit in enumerate(_UNITS + ["V [V]"]):
        axes[i, 0].set_ylim(lo[i], hi[i])
        axes[i, 0].set_ylabel(unit)
        axes[i, 1].axhline(0.0, color="k", lw=0.5)
        axes[i, 1].set_ylabel("error " + unit)
        if notes:  # a diverging run's error would set the scale: the other runs' errors (or the plant's span) do
            top = 1.2 * max(e[i] for e in inside_errors) if inside_errors else hi[i] - lo[i]
            axes[i, 1].set_ylim(-top, top)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[0, 0].set_title("plant and model")
    axes[0, 1].set_title("model - plant")
    axes[4, 0].set_xlabel("time [s]")
    axes[4, 1].set_xlabel("time [s]")
    fig.suptitle("\n".join(["Closed-loop free run on held-out data (LSVF on the model's own states)"] + notes))
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def plot_sweep(rows: list[StudyRow], path: Path) -> None:
    """One-step test MSE and free-run theta fit against hidden size."""
    plt = _pyplot()
    narx = [r for r in rows if r.hidden is not None]
    arx = next((r for r in rows if r.hidden is None), None)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    hs = [r.hidden for r in narx]
    a.semilogy(hs, [r.mse_train for r in narx], "o-", label="train")
    a.semilogy(hs, [r.mse_validation for r in narx], "s-", label="validation")
    a.semilogy(hs, [r.mse_test for r in narx], "^-", label="test")
    if arx is not None:
        a.axhline(arx.mse_train, color="gray", ls="--", label="ARX (all samples)")
    a.set_xlabel("hidden neurons")
    a.set_ylabel("one-step MSE")
    a.legend()
    # A run the table calls diverged has no meaningful fit: marked on a floor below the others.
    fits = [r.free_run_fit[2] for r in narx]
    diverged = [_fmt_fit(f) == "diverged" for f in fits]
    floor = min([-100.0] + [f for f, d in zip(fits, diverged) if not d]) - 20.0
    kept = [(h, f) for h, f, d in zip(hs, fits, diverged) if not d]
    if kept:
        b.plot(*zip(*kept), "o-", label="NARX")
    if any(diverged):
        gone = [h for h, d in zip(hs, diverged) if d]
        b.plot(gone, [floor] * len(gone), "x", color="tab:red", ms=10, mew=2, ls="none", label="NARX, diverged")
    if arx is not None:
        b.axhline(arx.free_run_fit[2], color="gray", ls="--", label="ARX")
    b.set_xlabel("hidden neurons")
    b.set_ylabel("closed-loop free-run fit, theta [%]")
    b.legend()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
