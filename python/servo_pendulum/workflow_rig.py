"""``servo-pendulum train --rig``: a surrogate of a rig from what the rig measures (issue 12).

The rig's log (collected on a simulated rig, or ``--data`` a log of one) trains
:func:`~servo_pendulum.identify.fit_rig` (``--members`` > 1: an ensemble, whose disagreement the
surrogate env reports); held-out records judge it in closed loop beside least-squares ARX at the
same lags and, when the log names its preset, the datasheet simulator (the preset on the rig's
known sensors: no friction, delay or encoder zeros) and, for a simulated rig, the ceiling (the
rig's own equations with continuous positions). Judged on the true x and theta where the records
hold them (a simulated rig), else on the measured ones.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_pendulum.errors import ConfigError, DataError

from .workflow_config import TrainConfig, write_manifest

RIG_TABLE_FORMAT = "servo-pendulum-rig-train-table"
RIG_TABLE_VERSION = 1
#: The sample period of a collected rig log [s]: the Quanser rig's 500 Hz, at which fit_rig's
#: recipe was chosen (docs/rig.md).
RIG_DT = 0.002
#: Collected training logs come as this many episodes (the identification experiment's 3 x 60 s).
RIG_EPISODES = 3
#: Held-out records collected (each ``heldout_duration`` long, the first that stay up).
RIG_TEST_RECORDS = 3
RIG_DEFAULT_DURATION = 180.0  # [s]

#: ``train`` options that belong to the plant recipe, not to ``--rig``.
_PLANT_ONLY = {
    "structure": "auto",
    "recipe": "wide",
    "measurement_noise": None,
    "quantization": None,
    "refine_closed_loop": False,
    "validation": None,
}


def _log(text: str) -> None:
    print(text, file=sys.stderr)


@dataclass
class RigTrainRun:
    """What :func:`train_rig` made: the table (Markdown), the rows (model -> mean fit x / theta
    [%]), the wall time [s] and the files written."""

    table: str
    rows: dict[str, list[float]]
    wall_seconds: float
    out: Path
    outputs: list[Path] = field(default_factory=list)

    @property
    def model_path(self) -> Path:
        return self.out / "model.npz"


def _check(c: TrainConfig) -> None:
    for name, default in _PLANT_ONLY.items():
        if getattr(c, name) != default:
            raise ConfigError(
                f"--{name.replace('_', '-')} does not apply with --rig: the rig recipe (identify.fit_rig) fixes its "
                "structure, and the rig's own sensors are the measurement",
                name,
            )
    if c.rig == "log" and c.data is None:
        raise ConfigError("--rig log needs --data, the rig log to identify", "rig")
    if c.data is not None and c.rig not in ("log", None):
        raise ConfigError("with --data, give --rig log: the log records its own rig (or none, for a real rig)", "rig")
    if c.data is not None and c.dt is not None:
        raise ConfigError("--dt is the period of a collected log; a --data log has its own", "dt")
    if c.dt is not None and not c.dt > 0:
        raise ConfigError(f"--dt must be positive, got {c.dt}", "dt")


def _collect(c: TrainConfig, rig_cfg, duration: float, volts: float, seed: int, episodes: int, like=None):
    from servo_pendulum.identify import FallWarning, collect

    kwargs: dict[str, Any] = dict(preset=c.preset, dt=RIG_DT if c.dt is None else c.dt)
    if like is not None:  # the same rig as a log's: its preset, parameters, gain, sampling
        meta = like.metadata
        kwargs = dict(
            preset=meta["preset"], dt=like.dt, gain=meta["gain"], max_voltage=meta.get("max_voltage"),
            **meta.get("overrides", {}),
        )  # fmt: skip
        if "substeps" in meta:
            kwargs["substeps"] = meta["substeps"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FallWarning)  # falls are in the metadata
        return collect(duration, noise_std=volts, rig=rig_cfg, seed=seed, episodes=episodes, **kwargs)


def _records(c: TrainConfig, rig_cfg, like) -> list:
    """Held-out records of the log's rig: the first that stay up, seeds from ``seed + 1000``."""
    out = []
    for seed in range(c.seed + 1000, c.seed + 1030):
        d = _collect(c, rig_cfg, c.heldout_duration, c.noise_std, seed, 1, like)
        if not d.metadata["falls"]:
            out.append(d)
        if len(out) == RIG_TEST_RECORDS:
            return out
    raise DataError(
        f"no {RIG_TEST_RECORDS} held-out records of {c.heldout_duration:g} s stayed up at {c.noise_std:g} V: lower "
        "--noise-std or --heldout-duration",
        "noise_std",
    )


def train_rig(config: TrainConfig) -> RigTrainRun:
    """``servo-pendulum train --rig``: log (or load), fit, judge, and write ``out/model.npz``,
    ``out/models/arx.npz``, ``out/table.md`` and ``.json``, ``out/validation.png`` and the
    manifest."""
    from servo_pendulum import rig as rigs
    from servo_pendulum.control import resolve_params
    from servo_pendulum.identify import Dataset, NarxModel, fit_rig, rig_replay
    from servo_pendulum.identify._files import write_text

    from .workflow import rig_option

    c = config
    _check(c)
    start = time.perf_counter()
    if c.data is not None:
        data = Dataset.load(c.data)
        recorded = data.metadata.get("rig")
        rig_cfg = rigs.rig_config(recorded, "rig") if recorded else None
    else:
        rig_cfg = rig_option(c.rig)
        duration = c.duration or RIG_DEFAULT_DURATION
        _log(f"logging {duration:g} s of the rig ({RIG_EPISODES} episodes at {c.noise_std:g} V, seed {c.seed})")
        data = _collect(c, rig_cfg, duration / RIG_EPISODES, c.noise_std, c.seed, RIG_EPISODES)
    meta = data.metadata
    if "gain" not in meta:
        raise DataError("a rig log needs metadata['gain'] (the LSVF that ran) to be simulated in closed loop", "gain")
    gain = np.asarray(meta["gain"], dtype=np.float64)
    vmax = float(meta.get("max_voltage") or 24.0)
    simulated = "preset" in meta and data.truth is not None
    if c.heldout is not None:
        tests = [Dataset.load(c.heldout)]
    elif simulated:
        tests = _records(c, rig_cfg, data)
    else:
        raise ConfigError("--heldout is needed: the log is not of a rig this project simulates", "heldout")
    for t in tests:
        if t.w is None:
            raise DataError("a held-out record needs its excitation w to be replayed in closed loop", "heldout")

    _log(
        f"fitting the rig surrogate on {len(data)} samples ({len(data) * data.dt:.0f} s; fit_rig, {c.members} member(s))"
    )
    lags = 6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = fit_rig(data, gain, max_voltage=vmax, members=c.members, seed=c.model_seed, progress=c.progress)
        arx = NarxModel.fit_dataset(
            data, input_lags=lags, output_lags=lags, hidden=0, structure="linear+tansig", division="none",
            max_epochs=0,
        )  # fmt: skip
    fit_seconds = time.perf_counter() - start

    def learned(m):
        def run(test):
            return closed_loop_surrogate(m, test, gain, vmax)

        return run

    def simulator(params, sensing):
        def run(test):
            start_state = test.truth[0] if test.truth is not None else test.y[0]
            states, _, _ = rig_replay.closed_loop(
                params, sensing, gain, test.w[:, 0], start_state, dt=test.dt, max_voltage=vmax
            )
            return states

        return run

    models: dict[str, Any] = {}
    if simulated and rig_cfg is not None:
        true_params = resolve_params(meta["preset"], **meta.get("overrides", {}))
        models["ceiling: the rig's equations, continuous positions"] = simulator(
            true_params, rig_replay.exact_positions(rig_cfg)
        )
    if "preset" in meta:
        known = rigs.sensors_only(rig_cfg) if rig_cfg is not None else None
        models["datasheet (the preset, no friction, no delay)"] = simulator(resolve_params(meta["preset"]), known)
    models[f"ARX, lags {lags} (least squares)"] = learned(arx)
    models[f"NARX surrogate (identify.fit_rig{f', {c.members} members' if c.members > 1 else ''})"] = learned(model)
    rows: dict[str, list[float]] = {}
    runs: dict[str, np.ndarray] = {}
    for name, run in models.items():
        fits = []
        for i, test in enumerate(tests):
            states = run(test)
            if i == 0:
                runs[name] = states
            fits.append(rig_replay.judge(test, states))
        rows[name] = [float(np.mean([f[0] for f in fits])), float(np.mean([f[1] for f in fits]))]
    wall = time.perf_counter() - start
    against = "true" if all(t.truth is not None for t in tests) else "measured"
    seconds = sum(len(t) for t in tests) * tests[0].dt
    lines = [
        f"Closed-loop fit [%] of the {against} x and theta on {len(tests)} held-out record(s) ({seconds:.0f} s), "
        f"the LSVF acting on each model's output, the records' excitation; trained on {len(data) * data.dt:.0f} s "
        f"of log in {fit_seconds:.0f} s.",
        "",
        "| model | fit x [%] | fit theta [%] |",
        "|---|---|---|",
        *(f"| {name} | {fx:.1f} | {ft:.1f} |" for name, (fx, ft) in rows.items()),
    ]
    table = "\n".join(lines) + "\n"
    out = c.out
    (out / "models").mkdir(parents=True, exist_ok=True)
    model.save(out / "model.npz")
    arx.save(out / "models" / "arx.npz")
    outputs = [out / "model.npz", out / "models" / "arx.npz", out / "table.md", out / "table.json"]
    if c.data is None:  # the log this run made, so that `--rig log --data DIR/log.npz` repeats it
        data.save(out / "log.npz")
        outputs.append(out / "log.npz")
    write_text(out / "table.md", table)
    payload = {
        "format": RIG_TABLE_FORMAT,
        "format_version": RIG_TABLE_VERSION,
        "judged_on": against,
        "rows": rows,
        "members": c.members,
        "fit_seconds": fit_seconds,
        "wall_seconds": wall,
        "n_samples": len(data),
        "data": meta,
        "disagreement": getattr(model, "provenance", {}).get("disagreement"),
    }
    write_text(out / "table.json", json.dumps(payload, indent=2, default=float))
    if c.plot:
        _plot(tests[0], runs, out / "validation.png")
        outputs.append(out / "validation.png")
    write_manifest(out, c, outputs, {"wall_seconds": wall})
    return RigTrainRun(table, rows, wall, out, outputs)


def closed_loop_surrogate(model, test, gain: np.ndarray, max_voltage: float) -> np.ndarray:
    """``model`` (a NarxModel or an ensemble) in closed loop as the surrogate env steps it: the
    LSVF ``gain`` on its outputs, ``test``'s excitation added, started from its first samples;
    the record's first rows, then the predictions, (T, 4)."""
    from servo_pendulum import _native
    from servo_pendulum.envs.surrogate import networks

    config = _native.EnvConfig(
        dt=test.dt, max_voltage=max_voltage, x_limit=float("inf"), theta_limit=float("inf"),
        gain=[float(k) for k in gain],
    )  # fmt: skip
    core = _native.SurrogateCore(networks(model), config, float("inf"))
    n = core.history_len
    core.reset_history(np.ascontiguousarray(test.y[:n]), np.ascontiguousarray(test.u[: n - 1, 0]))
    out = [test.y[k] for k in range(n)]
    for k in range(n - 1, len(test.w) - 1):
        _, _, _, truncated, _ = core.step(float(test.w[k, 0]))
        if truncated:  # a non-finite prediction: the rest of the run is lost
            out += [np.full(4, np.nan)] * (len(test.w) - 1 - k)
            break
        out.append(core.state)
    return np.array(out)


def _plot(test, runs: dict[str, np.ndarray], path: Path) -> None:
    """x and theta of the first held-out record against each model's closed-loop run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reference = test.truth if test.truth is not None else test.y
    t = np.arange(len(reference)) * test.dt
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for ax, c, label in ((axes[0], 0, "x [m]"), (axes[1], 2, "theta [rad]")):
        ax.plot(t, reference[:, c], "k", lw=1.6, label="rig")
        for name, states in runs.items():
            ax.plot(t[: len(states)], states[:, c], lw=0.9, label=name.split(" (")[0].split(":")[0])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[1].set_xlabel("time [s]")
    axes[0].set_title("held-out rig record, closed loop: each model driven by the record's excitation")
    fig.tight_layout()
    from servo_pendulum.identify._files import atomic_write

    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)
