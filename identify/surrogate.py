"""Surrogates that survive free run: candidates trained side by side, judged where RL needs them,
and the winner on closed-loop free-run validation chosen as the surrogate.

The paper's recipe (lags 2, raw errors, one-step training) fits one-step to 99.99 % and still
diverges in closed-loop free run on this plant (see ``stability``). The candidates here are:

- ``arx``: least squares on the regressors, lags 1 (the baseline every network must beat), held
  as a :class:`NarxModel` with a linear term and no hidden neurons, so it saves, loads and runs
  wherever a network does;
- ``paper``: the paper's NARX network (input and feedback delays 2, errors in target units);
- ``paper+refined``: that network refined on closed-loop windows (the LSVF on its predictions,
  the data's recorded excitation), as MATLAB retrains a closed-loop ``narxnet`` with trainlm,
  over a curriculum of horizons ending at ``refine_steps`` (:func:`curriculum`): its closed loop
  is far from stable, and long windows alone cannot get it started;
- ``linear+tansig``: a linear term in parallel with the tansig layer, lags 1, standardised
  errors, started at the ARX fit so it can only improve on it in training;
- ``linear+tansig+refined``: that network refined by trainlm on the free-run error over windows
  of ``refine_steps`` steps.

Every candidate gets the same report: one-step error, closed-loop free-run fit per state (the LSVF
on the model's own states, from each episode's start), k-step-ahead errors, and the spectral
radius of its closed loop at upright beside the plant's. The selection criterion is the closed-loop
free-run error on validation data collected with a seed of its own; the reported figures come from
test data of yet another seed.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from servo_pendulum import _native
from servo_pendulum.errors import ConfigError

from . import stability
from ._files import save_figure
from .arx import ArxModel
from .dataset import Dataset
from .narx import NarxModel
from .study import free_run, free_run_fit


def curriculum(horizon: int) -> list[int]:
    """Horizons for refining a model far from closed-loop stability: a tenth, two fifths, all
    of ``horizon`` (5, 20, 50 for 50)."""
    return sorted({max(1, horizon // 10), max(1, 2 * horizon // 5), horizon})


CANDIDATES = ("arx", "paper", "paper+refined", "linear+tansig", "linear+tansig+refined")
#: What ``servo-pendulum train`` compares by default: ``paper+refined`` is left out because its
#: curriculum adds about 17 s at hidden 10 here (the default run takes 34-40 s) and never wins.
AUTO_CANDIDATES = ("arx", "paper", "linear+tansig", "linear+tansig+refined")
K_STEPS = (1, 10, 50)


def closed_loop_fit(model, data: Dataset) -> list[float]:
    """Fit percent per state of the closed-loop free run of every episode, pooled (``-inf`` when
    a run left the finite numbers)."""
    return free_run_fit(free_run(model, data))


def k_step_rmse(model, data: Dataset, k: int) -> list[float]:
    """RMSE per state of the k-step-ahead predictions over every episode long enough."""
    errs = []
    for ep in data.episodes():
        if len(ep) >= model.max_lag + k:
            errs.append(ep.y[model.max_lag + k - 1 :] - model.k_step(ep.u, ep.y, k))
    if not errs:  # no episode is long enough for this horizon
        return [float("nan")] * model.n_outputs
    e = np.vstack(errs)
    if not np.all(np.isfinite(e)):
        return [float("inf")] * e.shape[1]
    return [float(v) for v in np.sqrt(np.mean(e**2, axis=0))]


def criterion(fits: Iterable[float]) -> float:
    """Selection criterion: mean over states of ``100 - fit`` [%] (lower is better; inf if diverged)."""
    fits = list(fits)
    return float("inf") if not all(np.isfinite(fits)) else float(np.mean([100.0 - f for f in fits]))


@dataclass
class Candidate:
    """A trained candidate and its report."""

    name: str
    model: Any
    train_seconds: float
    report: dict[str, Any] = field(default_factory=dict)

    @property
    def n_params(self) -> int:
        return int(self.model.n_params)


def train_candidates(
    data: Dataset,
    *,
    names: Iterable[str] = CANDIDATES,
    hidden: int = _native.FitOptions().hidden,
    epochs: int = _native.FitOptions().train.epochs,
    refine_steps: int = _native.RefineOptions().horizon,
    refine_epochs: int = _native.RefineOptions().train.epochs,
    refine_closed_loop: bool = False,
    seed: int = 0,
    progress: bool = True,
    paper_options: dict[str, Any] | None = None,
) -> list[Candidate]:
    """Train the named candidates (see the module docstring) on ``data``.

    ``paper_options`` overrides the paper network's :meth:`NarxModel.fit` options (lags,
    division, normalization, solver, ...)."""
    names = list(names)
    unknown = set(names) - set(CANDIDATES)
    if unknown:
        raise ConfigError(f"unknown candidate(s) {sorted(unknown)}; known: {list(CANDIDATES)}", "names")
    out: list[Candidate] = []
    if "arx" in names:
        start = time.perf_counter()
        arx = ArxModel.fit_dataset(data, input_lags=1, output_lags=1)
        out.append(Candidate("arx", arx, time.perf_counter() - start))
    if "paper" in names or "paper+refined" in names:
        start = time.perf_counter()
        import warnings

        from .narx import RedundantRegressorWarning

        with warnings.catch_warnings():
            # The paper's lags are redundant on full-state data; that is the point of this row.
            warnings.simplefilter("ignore", RedundantRegressorWarning)
            options = {"input_lags": 2, "output_lags": 2, **(paper_options or {})}
            m = NarxModel.fit_dataset(data, hidden=hidden, seed=seed, max_epochs=epochs, progress=progress, **options)
        paper_seconds = time.perf_counter() - start
        if "paper" in names:
            out.append(Candidate("paper", m, paper_seconds))
        if "paper+refined" in names:
            start = time.perf_counter()
            refined = m.refine_dataset(
                data,
                closed_loop=True,
                horizon=curriculum(refine_steps),
                max_epochs=refine_epochs,
                seed=seed,
                min_grad=0.0,
                progress=progress,
            )
            out.append(Candidate("paper+refined", refined, paper_seconds + time.perf_counter() - start))
    if "linear+tansig" in names or "linear+tansig+refined" in names:
        start = time.perf_counter()
        base = NarxModel.fit_dataset(
            data,
            input_lags=1,
            output_lags=1,
            hidden=hidden,
            seed=seed,
            structure="linear+tansig",
            normalization="standard",
            max_epochs=epochs,
            min_grad=0.0,
            progress=progress,
        )
        base_seconds = time.perf_counter() - start
        if "linear+tansig" in names:
            out.append(Candidate("linear+tansig", base, base_seconds))
        if "linear+tansig+refined" in names:
            start = time.perf_counter()
            refined = base.refine_dataset(
                data,
                closed_loop=refine_closed_loop,
                horizon=refine_steps,
                max_epochs=refine_epochs,
                seed=seed,
                min_grad=0.0,
                progress=progress,
            )
            out.append(Candidate("linear+tansig+refined", refined, base_seconds + time.perf_counter() - start))
    return out


def evaluate(
    candidates: list[Candidate],
    *,
    validation: Dataset,
    test_closed_loop: Dataset,
    test_wide: Dataset | None = None,
    preset: str = "paper",
    overrides: dict[str, float] | None = None,
) -> float:
    """Fill each candidate's ``report``; returns the plant's closed-loop spectral radius at upright."""
    gain = np.asarray(test_closed_loop.metadata.get("gain"), dtype=np.float64)
    plant_rho = stability.plant_spectral_radius(preset, gain, test_closed_loop.dt, **(overrides or {}))
    for c in candidates:
        m = c.model
        val_fit = closed_loop_fit(m, validation)
        test_fit = closed_loop_fit(m, test_closed_loop)
        pred, target = [], []
        for ep in validation.episodes():
            if len(ep) > m.max_lag:
                pred.append(m.predict(ep.u, ep.y))
                target.append(ep.y[m.max_lag :])
        report = {
            "structure": c.name,
            "n_params": c.n_params,
            "train_seconds": c.train_seconds,
            "one_step_mse_validation": float(np.mean((np.vstack(pred) - np.vstack(target)) ** 2)),
            "closed_loop_fit_validation": val_fit,
            "criterion": criterion(val_fit),
            "closed_loop_fit_test": test_fit,
            "spectral_radius": stability.model_spectral_radius(m, gain),
            "plant_spectral_radius": plant_rho,
        }
        if test_wide is not None:
            report["k_step_rmse_wide"] = {str(k): k_step_rmse(m, test_wide, k) for k in K_STEPS}
            report["closed_loop_fit_wide"] = closed_loop_fit(m, test_wide)
        if c.name == "arx" or not isinstance(m, NarxModel):
            report.update(epochs=None, best_epoch=None, stop_reason="least squares")
        else:
            report.update(
                epochs=int(m.history["epoch"][-1]) if len(m.history.get("epoch", [])) else 0,
                best_epoch=m.best_epoch,
                stop_reason=m.stop_reason,
            )
        c.report = report
    return plant_rho


def select(candidates: list[Candidate]) -> Candidate:
    """The candidate with the lowest closed-loop free-run validation criterion (ties: fewer parameters)."""
    return min(candidates, key=lambda c: (c.report["criterion"], c.n_params))


def _fmt_fit(v: float) -> str:
    return "diverged" if not np.isfinite(v) or v < -999 else f"{v:.3f}"


def table_markdown(
    candidates: list[Candidate], chosen: str, plant_rho: float, seconds: dict[str, float], test_volts: float = 5.0
) -> str:
    """The side-by-side table of every candidate (one row each)."""
    states = ["x", "x_dot", "theta", "theta_dot"]
    wide = any("k_step_rmse_wide" in c.report for c in candidates)
    head = ["model", "params", "epochs (best)", "stop", "val criterion %", f"rho (plant {plant_rho:.4f})"]
    head += [f"closed-loop fit {s} %" for s in states]
    if wide:
        head += [f"{k}-step RMSE theta [rad]" for k in K_STEPS[1:]] + [
            f"{k}-step RMSE theta_dot [rad/s]" for k in K_STEPS[1:]
        ]
        head += ["wide closed-loop fit theta %"]
    head += ["train s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in candidates:
        r = c.report
        epochs = "-" if r["epochs"] is None else f"{r['epochs']} ({r['best_epoch']})"
        name = f"**{c.name}** (chosen)" if c.name == chosen else c.name
        cells = [
            name,
            str(c.n_params),
            epochs,
            r["stop_reason"],
            "inf" if not np.isfinite(r["criterion"]) else f"{r['criterion']:.4f}",
            f"{r['spectral_radius']:.4f}",
        ]
        cells += [_fmt_fit(v) for v in r["closed_loop_fit_test"]]
        if wide:
            ks = r["k_step_rmse_wide"]
            cells += [f"{ks[str(k)][2]:.2e}" for k in K_STEPS[1:]] + [f"{ks[str(k)][3]:.2e}" for k in K_STEPS[1:]]
            cells += [_fmt_fit(r["closed_loop_fit_wide"][2])]
        cells += [f"{r['train_seconds']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    note = (
        f"\nval criterion: mean over states of 100 - fit [%] of the closed-loop free run (LSVF on the model's "
        f"own states) on validation data ({seconds['validation']:g} s, its own seed); the chosen model has the "
        f"lowest. rho: spectral radius of the model's closed loop linearised at upright (below 1: errors die "
        f"out), beside the sampled plant's. Closed-loop fit: MATLAB `compare` fit per state over "
        f"{seconds['test']:g} s of test data at {test_volts:g} V excitation (independent seed)."
    )
    if wide:
        note += (
            f" k-step RMSE: k-step-ahead predictions (restarted from measured data at every sample) on "
            f"{seconds['wide']:g} s of wide-range test data (angles to the termination limit, saturated voltages); "
            "wide closed-loop fit: the closed-loop free run of that data, each episode with its own gain."
        )
    return "\n".join(lines) + "\n" + note + "\n"


def plot_k_step(candidates: list[Candidate], data: Dataset, path, ks=(1, 2, 5, 10, 20, 50, 100)) -> None:
    """Error growth: k-step-ahead RMSE of theta and theta_dot against k, one line per candidate."""
    from servo_pendulum.plots import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for c in candidates:
        rmse = np.array([k_step_rmse(c.model, data, k) for k in ks])
        for ax, i in zip(axes, (2, 3)):
            ax.loglog(ks, np.where(np.isfinite(rmse[:, i]), rmse[:, i], np.nan), "o-", label=c.name)
    for ax, name in zip(axes, ("theta [rad]", "theta_dot [rad/s]")):
        ax.set_xlabel("steps ahead k (dt each)")
        ax.set_ylabel(f"k-step RMSE, {name}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Error growth with horizon on wide-range test data")
    save_figure(fig, path, dpi=100)
    plt.close(fig)
