"""The outcome of ``servo-pendulum compare``: per-state errors, parting horizons, returns, speed,
and their reports (Markdown, terminal text, ``report.json``) and figures.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import metrics
from ._files import save_figure, write_text
from .rollouts import EpisodeComparison

STATE_NAMES = ("x", "x_dot", "theta", "theta_dot")
STATE_UNITS = ("m", "m/s", "rad", "rad/s")
TRUE_ID = "ServoPendulum-v0"
REPORT_FORMAT = "servo-pendulum-compare"
REPORT_VERSION = 1
#: Quantiles [%] of the band in the error-growth plot.
BAND = (10.0, 90.0)
#: Episodes drawn in the trajectory plot.
PLOTTED_EPISODES = 3


def _finite(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def _finite_list(values) -> list[float | None]:
    return [_finite(v) for v in values]


def _jsonable(obj):
    """``obj`` with every float that is not finite replaced by ``None`` (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return _finite(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


@dataclass
class Comparison:
    """The outcome of :func:`compare`: ``settings`` (what was run), one :class:`EpisodeComparison`
    per episode, and ``wall_seconds`` [s]. Render with :meth:`markdown`, :meth:`text`,
    :meth:`to_dict`; write everything with :meth:`write`."""

    settings: dict[str, Any]
    episodes: list[EpisodeComparison]
    wall_seconds: float = 0.0
    _pooled: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    # Numbers ------------------------------------------------------------------------------------

    def _pool(self) -> tuple[np.ndarray, np.ndarray]:
        if self._pooled is None:
            true = [e.true.states[1 : e.overlap + 1] for e in self.episodes]
            sur = [e.surrogate.states[1 : e.overlap + 1] for e in self.episodes]
            self._pooled = (np.vstack(true), np.vstack(sur))
        return self._pooled

    @property
    def compared_steps(self) -> int:
        """Steps compared over all episodes (both alive)."""
        return sum(e.overlap for e in self.episodes)

    @property
    def rmse(self) -> np.ndarray:
        """RMSE per state (4,) [m, m/s, rad, rad/s], pooled over the compared steps (NaN if none)."""
        true, sur = self._pool()
        if len(true) == 0:
            return np.full(4, np.nan)
        with np.errstate(over="ignore", invalid="ignore"):
            return np.sqrt(np.mean((sur - true) ** 2, axis=0))

    @property
    def fit_percent(self) -> np.ndarray:
        """Fit per state (4,) [%], MATLAB ``compare``'s, pooled over the compared steps (NaN if none)."""
        true, sur = self._pool()
        if len(true) == 0:
            return np.full(4, np.nan)
        with np.errstate(over="ignore", invalid="ignore"):
            return np.atleast_1d(metrics.fit_percent(true, sur))

    @property
    def parting_steps(self) -> list[int | None]:
        return [e.parting_step for e in self.episodes]

    def parting_summary(self) -> dict[str, Any]:
        """How many episodes parted, and the median and smallest parting step ("never" counted as
        later than any step: the median is ``None`` when half the episodes or more never part)."""
        steps = self.parting_steps
        parted = sorted(s for s in steps if s is not None)
        ranked = parted + [float("inf")] * (len(steps) - len(parted))
        median = float(np.median(ranked)) if ranked else float("inf")
        return {
            "tolerance_rad": self.settings["tolerance_rad"],
            "parted": len(parted),
            "episodes": len(steps),
            "median_step": _finite(median),
            "min_step": parted[0] if parted else None,
        }

    def out_of_domain(self) -> list[dict[str, Any]]:
        """The surrogate's out-of-domain endings: episode, the refused step (1-based) and message."""
        return [
            {"episode": e.index, "step": e.surrogate.length + 1, "message": e.surrogate.out_of_domain}
            for e in self.episodes
            if e.surrogate.end == "out_of_domain"
        ]

    def speed(self) -> dict[str, float]:
        """Calls of ``step`` and wall time inside it [s] of each env, and steps per second."""
        out: dict[str, float] = {}
        for side in ("true", "surrogate"):
            n = sum(getattr(e, side).step_calls for e in self.episodes)
            s = sum(getattr(e, side).step_seconds for e in self.episodes)
            out.update(
                {f"{side}_steps": n, f"{side}_step_seconds": s, f"{side}_steps_per_s": n / s if s > 0 else float("nan")}
            )
        return out

    def returns(self) -> dict[str, float]:
        """Means over episodes of each env's return and length and of their differences."""

        def mean(f):
            return float(np.mean([f(e) for e in self.episodes]))

        return {
            "true_return_mean": mean(lambda e: e.true.ret),
            "surrogate_return_mean": mean(lambda e: e.surrogate.ret),
            "return_difference_mean": mean(lambda e: e.return_difference),
            "true_length_mean": mean(lambda e: e.true.length),
            "surrogate_length_mean": mean(lambda e: e.surrogate.length),
            "length_difference_mean": mean(lambda e: e.length_difference),
        }

    def error_quantiles(self, quantiles: Sequence[float] = (BAND[0], 50.0, BAND[1])) -> tuple[np.ndarray, np.ndarray]:
        """``(q (len(quantiles), steps, 4), alive (steps,))``: quantiles [%] over episodes of the
        absolute error per state at each step [m, m/s, rad, rad/s], among the ``alive`` episodes
        that still have both states there."""
        n = max((e.overlap for e in self.episodes), default=0)
        stack = np.full((len(self.episodes), n, 4), np.nan)
        for i, e in enumerate(self.episodes):
            stack[i, : e.overlap] = np.abs(e.errors())
        alive = np.sum(np.isfinite(stack[:, :, 2]), axis=0) if n else np.zeros(0, int)
        if n == 0:
            return np.zeros((len(quantiles), 0, 4)), alive
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # steps where every error is NaN (diverged)
            return np.nanpercentile(stack, list(quantiles), axis=0), alive

    # Rendering ----------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Everything as JSON-able values (the report.json schema)."""
        return _jsonable(
            {
                "format": REPORT_FORMAT,
                "format_version": REPORT_VERSION,
                "settings": self.settings,
                "states": [
                    {"name": n, "unit": u, "rmse": _finite(r), "fit_percent": _finite(f)}
                    for n, u, r, f in zip(STATE_NAMES, STATE_UNITS, self.rmse, self.fit_percent)
                ],
                "compared_steps": self.compared_steps,
                "parting": self.parting_summary(),
                "returns": self.returns(),
                "out_of_domain": self.out_of_domain(),
                "speed": self.speed(),
                "wall_seconds": self.wall_seconds,
                "episodes": [e.to_dict() for e in self.episodes],
            }
        )

    def _headline(self) -> str:
        s = self.settings
        mode = (
            "open loop: the surrogate replays the true env's applied voltages"
            if s["open_loop"]
            else "closed loop: the policy acts on each env's own observation"
        )
        return (
            f"Model `{s['model']}` ({s['model_summary']}) against `{TRUE_ID}` (preset {s['preset']}"
            + (f", overrides {s['overrides']}" if s["overrides"] else "")
            + f"). Policy: {s['policy_description']}; "
            f"excitation: Gaussian, std {s['noise_std_V']:g} V, one value per sample; {s['episodes']} episodes of up to "
            f"{s['steps']} steps (dt {s['dt_s']:g} s), starts from true-env seeds {s['seed']}..{s['seed'] + s['episodes'] - 1}; "
            f"{mode}."
        )

    def _state_rows(self) -> list[list[str]]:
        return [
            [f"{n} [{u}]", _fmt_num(r), _fmt_fit(f)]
            for n, u, r, f in zip(STATE_NAMES, STATE_UNITS, self.rmse, self.fit_percent)
        ]

    def _parting_line(self) -> str:
        p = self.parting_summary()
        if p["parted"] == 0:
            return f"never parted (|theta error| <= {p['tolerance_rad']:g} rad over every step of all {p['episodes']} episodes)"
        median = "never" if p["median_step"] is None else f"step {p['median_step']:g}"
        dt = self.settings["dt_s"]
        return (
            f"parted in {p['parted']} of {p['episodes']} episodes (|theta error| > {p['tolerance_rad']:g} rad, or one "
            f"episode went on alone); earliest at step {p['min_step']} ({p['min_step'] * dt:g} s), median {median}"
        )

    def _episode_rows(self) -> list[list[str]]:
        rows = []
        for e in self.episodes:
            rows.append(
                [
                    str(e.index),
                    str(e.seed),
                    f"{e.true.ret:g}",
                    str(e.true.length),
                    e.true.end,
                    f"{e.surrogate.ret:g}",
                    str(e.surrogate.length),
                    e.surrogate.end,
                    f"{e.return_difference:+g}",
                    f"{e.length_difference:+d}",
                    "never" if e.parting_step is None else str(e.parting_step),
                ]
            )
        return rows

    _EPISODE_HEAD = [
        "episode",
        "seed",
        "true return",
        "true length",
        "true end",
        "surrogate return",
        "surrogate length",
        "surrogate end",
        "return diff",
        "length diff",
        "parts at step",
    ]

    def _speed_rows(self) -> list[list[str]]:
        sp = self.speed()
        return [
            [name, str(sp[f"{side}_steps"]), f"{sp[f'{side}_step_seconds']:.3f}", f"{sp[f'{side}_steps_per_s']:,.0f}"]
            for name, side in ((TRUE_ID, "true"), (self.settings["surrogate_id"], "surrogate"))
        ]

    def summary_markdown(self) -> str:
        """The headline, the per-state table, parting, returns, out-of-domain count and speed, in
        Markdown without headings (the demo's report embeds it)."""
        ood = self.out_of_domain()
        lines = [
            self._headline(),
            "",
            f"Over the {self.compared_steps} steps at which both episodes are alive:",
            "",
            *_md_table(["state", "RMSE", "fit %"], self._state_rows()),
            "",
            f"- Parting horizon: {self._parting_line()}.",
            f"- {self._returns_line()}",
            f"- Out-of-domain endings: {len(ood)} of {len(self.episodes)} surrogate episodes.",
            "- Speed (inside `step`): " + "; ".join(f"{row[0]} {row[3]} steps/s" for row in self._speed_rows()) + ".",
        ]
        return "\n".join(lines) + "\n"

    def markdown(self, images: bool = True) -> str:
        """The report as Markdown (``images``: link trajectories.png and error_growth.png)."""
        lines = [
            "# Surrogate against plant",
            "",
            self._headline(),
            "",
            f"## Per state, over the {self.compared_steps} steps at which both episodes are alive",
            "",
            *_md_table(["state", "RMSE", "fit %"], self._state_rows()),
            "",
            "Fit: MATLAB `compare`'s, 100 (1 - ||error|| / ||true - mean(true)||), pooled over episodes; "
            "'diverged' when not finite or below -999 %.",
            "",
            "## Parting horizon",
            "",
            self._parting_line() + ".",
            "",
            "## Returns and lengths",
            "",
            self._returns_line(),
            "",
            *_md_table(self._EPISODE_HEAD, self._episode_rows()),
            "",
            "Differences are surrogate minus true. Parts at step: the first step after which |theta error| "
            "exceeds the tolerance, or at which only one episode goes on.",
            "",
            "## Out-of-domain endings",
            "",
        ]
        ood = self.out_of_domain()
        lines += [
            f"{len(ood)} of {len(self.episodes)} surrogate episodes left the model's training domain"
            + (":" if ood else "."),
            "",
        ]
        lines += [f"- episode {o['episode']}, step {o['step']}: {o['message']}" for o in ood]
        lines += [
            "",
            "## Speed",
            "",
            *_md_table(["env", "steps", "s in step()", "steps/s"], self._speed_rows()),
            "",
            f"Timed inside `step` only; the whole comparison took {self.wall_seconds:.1f} s of wall time.",
        ]
        if images:
            lines += [
                "",
                "## Plots",
                "",
                "![true against surrogate](trajectories.png)",
                "",
                "![error growth with horizon](error_growth.png)",
            ]
        return "\n".join(lines) + "\n"

    def _returns_line(self) -> str:
        r = self.returns()
        return (
            f"Mean return: true {r['true_return_mean']:g}, surrogate {r['surrogate_return_mean']:g} "
            f"(difference {r['return_difference_mean']:+g}); mean length: true {r['true_length_mean']:g}, "
            f"surrogate {r['surrogate_length_mean']:g} steps (difference {r['length_difference_mean']:+g})."
        )

    def text(self, max_episodes: int = 10) -> str:
        """A terminal summary: the per-state table, parting, the first ``max_episodes`` episodes, speed."""
        out = [
            self._headline(),
            "",
            *_text_table(["state", "RMSE", "fit %"], self._state_rows()),
            "",
            self._parting_line(),
        ]
        ood = self.out_of_domain()
        if ood:
            out.append(
                f"{len(ood)} out-of-domain ending(s), first: episode {ood[0]['episode']} step {ood[0]['step']}: "
                f"{ood[0]['message']}"
            )
        rows = self._episode_rows()
        out += ["", *_text_table(self._EPISODE_HEAD, rows[:max_episodes])]
        if len(rows) > max_episodes:
            out.append(f"... {len(rows) - max_episodes} more in report.md")
        out += ["", *_text_table(["env", "steps", "s in step()", "steps/s"], self._speed_rows())]
        return "\n".join(out)

    def write(self, out: str | os.PathLike, *, plots: bool = True) -> list[Path]:
        """Write ``report.md``, ``report.json`` and (``plots``) ``trajectories.png`` and
        ``error_growth.png`` into ``out``; returns the paths written."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / "report.md", out / "report.json"]
        write_text(paths[0], self.markdown(images=plots))
        write_text(paths[1], json.dumps(self.to_dict(), indent=2))
        if plots:
            paths += [out / "trajectories.png", out / "error_growth.png"]
            self.plot_trajectories(paths[2])
            self.plot_error_growth(paths[3])
        return paths

    # Figures ------------------------------------------------------------------------------------

    def plot_trajectories(self, path: str | os.PathLike, episodes: int = PLOTTED_EPISODES) -> None:
        """The four states and the applied voltage against time, true (solid) and surrogate (dashed),
        for the first ``episodes`` episodes; a dotted line where each pair parts."""
        from servo_pendulum.plots import _pyplot

        plt = _pyplot()
        dt = self.settings["dt_s"]
        fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
        for j, e in enumerate(self.episodes[:episodes]):
            color = f"C{j}"
            for side, style in ((e.true, "-"), (e.surrogate, "--")):
                t = np.arange(len(side.states)) * dt
                for i in range(4):
                    axes[i].plot(t, side.states[:, i], style, color=color, lw=0.9)
                axes[4].plot(np.arange(len(side.voltage)) * dt, side.voltage, style, color=color, lw=0.6)
            if e.parting_step is not None:
                for ax in axes:
                    ax.axvline(e.parting_step * dt, color=color, ls=":", lw=0.8)
            axes[0].plot([], [], "-", color=color, label=f"episode {e.index}: true")
            axes[0].plot([], [], "--", color=color, label="surrogate")
        shown = self.episodes[:episodes]
        for i, (ax, name, unit) in enumerate(zip(axes, STATE_NAMES, STATE_UNITS)):
            ax.set_ylabel(f"{name} [{unit}]")
            # Scaled to the true trajectories: a diverging surrogate would flatten them otherwise.
            lo = min(e.true.states[:, i].min() for e in shown)
            hi = max(e.true.states[:, i].max() for e in shown)
            span = max(hi - lo, 1e-12)
            ax.set_ylim(lo - 0.5 * span, hi + 0.5 * span)
        axes[4].set_ylabel("V [V] (applied)")
        axes[4].set_xlabel("time [s]")
        axes[0].legend(fontsize=7, ncol=2, loc="upper right")
        s = self.settings
        fig.suptitle(
            f"True env (solid) against surrogate (dashed), policy {s['policy']}, "
            f"{'open' if s['open_loop'] else 'closed'} loop; dotted: parting (|theta error| > {s['tolerance_rad']:g} rad)",
            fontsize=10,
        )
        save_figure(fig, path, dpi=100)
        plt.close(fig)

    def plot_error_growth(self, path: str | os.PathLike) -> None:
        """Absolute error per state against the step, median over episodes and a
        :data:`BAND` percentile band, on a log scale."""
        from servo_pendulum.plots import _pyplot

        plt = _pyplot()
        q, alive = self.error_quantiles()
        steps = np.arange(1, q.shape[1] + 1)
        fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True, constrained_layout=True)
        for i, ax in enumerate(axes.flat):
            lo, med, hi = (np.where(q[j, :, i] > 0, q[j, :, i], np.nan) for j in range(3))
            ax.fill_between(steps, lo, hi, color="tab:blue", alpha=0.25, lw=0, label=f"{BAND[0]:g}-{BAND[1]:g} %")
            ax.plot(steps, med, color="tab:blue", lw=1.0, label="median")
            if i == 2:
                ax.axhline(self.settings["tolerance_rad"], color="tab:red", ls="--", lw=0.8, label="tolerance")
            if np.any(np.isfinite(med)) or np.any(np.isfinite(hi)):
                ax.set_yscale("log")
            ax.set_ylabel(f"|error| {STATE_NAMES[i]} [{STATE_UNITS[i]}]")
            ax.grid(True, which="both", alpha=0.3)
        for ax in axes[1]:
            ax.set_xlabel(f"step (dt = {self.settings['dt_s']:g} s)")
        axes[0, 0].legend(fontsize=8)
        n = len(self.episodes)
        first_short = int(np.argmax(alive < n)) + 1 if len(alive) and np.any(alive < n) else None
        note = "" if first_short is None else f"; from step {first_short} fewer than all episodes remain"
        fig.suptitle(f"Error growth, surrogate minus true, over {n} episodes{note}", fontsize=10)
        save_figure(fig, path, dpi=100)
        plt.close(fig)


def _fmt_num(v: float) -> str:
    return "diverged" if not np.isfinite(v) else f"{v:.3e}"


def _fmt_fit(v: float) -> str:
    return "diverged" if not np.isfinite(v) or v < -999 else f"{v:.3f}"


def _md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


def _text_table(head: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(c) for c in col) for col in zip(head, *rows)]
    return ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in [head, *rows]]
