"""The settings of every ``servo-pendulum`` workflow as dataclasses, and the run manifest.

Each command line subcommand maps its arguments onto one of these and hands it to
:mod:`servo_pendulum.workflow`; the command line's defaults are read from here, so each is
spelled once. A ``None`` means "the library's default" (the function that runs it decides).
Every run folder gets ``manifest.json``::

    {"format": "servo-pendulum-run", "format_version": 1, "kind": "train",
     "package_version": "0.1.0", "config": {...}, "outputs": ["model.npz", ...]}

:func:`read_manifest` checks it, and :func:`config_from_manifest` rebuilds the config, so a run
can be repeated from its folder. Nothing here imports Gymnasium, the envs or stable-baselines3.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from servo_pendulum import _native
from servo_pendulum.errors import ConfigError

from .rl_envs import DEFAULT_REWARD

#: The Rust defaults of training and refinement (one spelling: ``servo_narx::FitOptions``,
#: ``RefineOptions``; a compiled module, so no import cost).
_FIT = _native.FitOptions()
_REFINE = _native.RefineOptions()

MANIFEST_FORMAT = "servo-pendulum-run"
MANIFEST_VERSION = 1
MANIFEST_NAME = "manifest.json"


class _Config:
    """JSON round trip of a config: paths as strings, sequences as lists."""

    #: Fields that hold a path (or None).
    PATHS: ClassVar[tuple[str, ...]] = ()
    #: The ``kind`` of its manifest.
    KIND: ClassVar[str] = ""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if isinstance(v, os.PathLike):
                v = os.fspath(v)
            elif isinstance(v, tuple):
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = set(data) - names
        if unknown:
            raise ConfigError(f"{cls.__name__}: unknown setting(s) {', '.join(sorted(unknown))}", sorted(unknown)[0])
        kwargs = {}
        for k, v in data.items():
            if k in cls.PATHS and v is not None:
                v = Path(v)
            elif isinstance(v, list):
                v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
            kwargs[k] = v
        return cls(**kwargs)

    def replace(self, **changes: Any):
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


@dataclass(frozen=True)
class CollectConfig(_Config):
    """``servo-pendulum collect``: the paper's experiment, or ``collect_wide``'s mixture (``wide``).
    ``None``: the recipe's default (duration 60 s / 120 s wide, 1 / 12 episodes, 5 V, 0.01 s hold,
    the preset's amplifier limit)."""

    KIND: ClassVar[str] = "collect"
    PATHS: ClassVar[tuple[str, ...]] = ("out",)

    wide: bool = False
    duration: float | None = None  # [s]
    episodes: int | None = None
    preset: str = "paper"
    noise_std: float | None = None  # [V]
    noise_hold: float | None = None  # [s]
    measurement_noise: float | tuple[float, ...] | None = None  # [m, m/s, rad, rad/s]
    quantization: tuple[float, ...] | None = None  # [m, m/s, rad, rad/s]
    dt: float = 0.01  # [s]
    max_voltage: float | None = None  # [V]
    seed: int = 0
    params: tuple[tuple[str, float], ...] = ()  # physical parameter overrides (name, value)
    #: A rig around the plant: "ip02", or a JSON file of RigConfig keywords (servo_pendulum.rig).
    rig: str | None = None
    out: Path = Path("runs/collect")
    plot: bool = True


@dataclass(frozen=True)
class NetworkOptions:
    """The paper network's training options, shared by ``train`` and ``sweep`` (both inherit
    these fields, so each is declared once)."""

    input_lags: int = _FIT.input_lags
    output_lags: int = _FIT.output_lags[0]
    division: str = _FIT.division
    normalization: str = _FIT.normalization
    epochs: int = _FIT.train.epochs
    model_seed: int = _FIT.seed
    solver: str = _FIT.train.solver


@dataclass(frozen=True)
class TrainConfig(NetworkOptions, _Config):
    """``servo-pendulum train``: data, candidates, selection (see :func:`servo_pendulum.workflow.train_surrogate`)."""

    KIND: ClassVar[str] = "train"
    PATHS: ClassVar[tuple[str, ...]] = ("data", "validation", "heldout", "out")
    STRUCTURES: ClassVar[tuple[str, ...]] = ("auto", "paper", "linear+tansig", "arx")

    structure: str = "auto"
    hidden: int = _FIT.hidden
    refine_steps: int = _REFINE.horizon  # [samples]; 0: no refined candidate
    refine_epochs: int = _REFINE.train.epochs
    refine_closed_loop: bool = False
    recipe: str = "wide"
    preset: str = "paper"
    measurement_noise: float | tuple[float, ...] | None = None
    quantization: tuple[float, ...] | None = None
    data: Path | None = None
    duration: float | None = None  # [s]; None: 120 wide, 60 paper
    noise_std: float = 5.0  # [V], the paper recipe's
    seed: int = 0
    validation: Path | None = None
    validation_duration: float = 60.0  # [s]
    heldout: Path | None = None
    heldout_duration: float = 20.0  # [s]
    progress: bool = True
    plot: bool = True
    out: Path = Path("runs/train")
    # --rig: the rig recipe (servo_pendulum.workflow_rig.train_rig) instead of the candidates.
    rig: str | None = None  # "ip02", "log" (a --data log's own rig) or a JSON file of RigConfig keywords
    members: int = 1  # > 1: an ensemble (the surrogate env's uncertainty)
    dt: float | None = None  # [s] of a collected rig log; None: workflow_rig.RIG_DT


@dataclass(frozen=True)
class SweepConfig(NetworkOptions, _Config):
    """``servo-pendulum sweep``: one paper network per hidden size (the paper's Table 2)."""

    KIND: ClassVar[str] = "sweep"
    PATHS: ClassVar[tuple[str, ...]] = ("data", "heldout", "out")

    hidden: tuple[int, ...] = tuple(range(10, 101, 10))
    data: Path | None = None
    duration: float = 60.0  # [s]
    noise_std: float = 5.0  # [V]
    seed: int = 0
    heldout: Path | None = None
    heldout_duration: float = 20.0  # [s]
    progress: bool = True
    plot: bool = True
    out: Path = Path("runs/sweep")


@dataclass(frozen=True)
class CompareConfig(_Config):
    """``servo-pendulum compare``; ``None``: :func:`servo_pendulum.identify.compare.compare`'s default."""

    KIND: ClassVar[str] = "compare"
    PATHS: ClassVar[tuple[str, ...]] = ("model", "out")

    model: Path | None = None
    policy: str = "lsvf"
    episodes: int = 10
    steps: int | None = None
    noise_std: float | None = None  # [V]
    seed: int = 0
    tolerance: float = 0.01  # [rad]
    open_loop: bool = False
    progress: bool = True
    plot: bool = True
    out: Path = Path("runs/compare")
    trust_pickle: bool = False  # unpickle an SB3 policy's files (runs any code in them)


@dataclass(frozen=True)
class DemoConfig(_Config):
    """``servo-pendulum demo``: :class:`TrainConfig`'s defaults with ``preset`` and ``seed``, then a
    comparison (its settings as :class:`CompareConfig`'s, 20 episodes)."""

    KIND: ClassVar[str] = "demo"
    PATHS: ClassVar[tuple[str, ...]] = ("out",)

    preset: str = "paper"
    policy: str = "lsvf"
    episodes: int = 20
    steps: int | None = None
    noise_std: float | None = None  # [V]
    seed: int = 0
    tolerance: float = 0.01  # [rad]
    progress: bool = True
    plot: bool = True
    out: Path = Path("runs/demo")
    trust_pickle: bool = False  # unpickle an SB3 policy's files (runs any code in them)

    def train_config(self) -> TrainConfig:
        """The training stage: ``train``'s defaults, this preset and seed, into ``out/train``."""
        return TrainConfig(
            preset=self.preset, seed=self.seed, out=self.out / "train", plot=self.plot, progress=self.progress
        )


@dataclass(frozen=True)
class RlTrainConfig(_Config):
    """``servo-pendulum rl train``; ``n_envs`` None: :data:`servo_pendulum.rl.DEFAULT_N_ENVS`."""

    KIND: ClassVar[str] = "rl-train"
    PATHS: ClassVar[tuple[str, ...]] = ("model", "out")

    env: str = "true"
    model: Path | None = None
    algo: str = "ppo"
    steps: int = 500_000
    n_envs: int | None = None
    reward: str = DEFAULT_REWARD
    seed: int = 0
    hyperparams: tuple[tuple[str, Any], ...] = ()
    normalize_obs: bool = True
    eval_episodes: int = 20
    eval_seed: int = 1000
    progress: bool = True
    plot: bool = True
    out: Path = Path("runs/rl")


@dataclass(frozen=True)
class RlEvalConfig(_Config):
    """``servo-pendulum rl eval``; ``reward`` None: the policy's training reward; ``out`` None: the
    policy's folder (``runs/rl/lsvf`` for the LSVF)."""

    KIND: ClassVar[str] = "rl-eval"
    PATHS: ClassVar[tuple[str, ...]] = ("model", "out")

    policy: str = "lsvf"
    env: str = "true"
    model: Path | None = None
    episodes: int = 20
    seed: int = 0
    reward: str | None = None
    plot: bool = True
    out: Path | None = None
    trust_pickle: bool = False  # unpickle the policy's files (runs any code in them)


@dataclass(frozen=True)
class IdentifyConfig(_Config):
    """``servo-pendulum identify``: :func:`servo_pendulum.identify.fit` on logged data from a file
    (see :func:`servo_pendulum.workflow_identify.identify_data`).

    ``data``/``test``: a CSV with a header row or a Dataset ``.npz``; ``input``/``output``: the
    columns (names, or 0-based indices), ``None`` for a Dataset's own u and y; ``test_input``/
    ``test_output`` ``None``: the same as ``input``/``output`` (given without ``test``, they pick
    the test record from ``data``'s file). ``dt`` [s] ``None``: the Dataset's (required for a CSV).
    ``members``, ``configs`` ((input lags, output lags, hidden) per member kind), ``curriculum``
    ((horizon [samples] or None for the full record, epochs) per stage) and ``workers`` ``None``:
    the recipe's (``quick``: a shrunken recipe for tests and quick looks). ``arx_lags`` (input,
    output) ``None``: the recipe's largest lags."""

    KIND: ClassVar[str] = "identify"
    PATHS: ClassVar[tuple[str, ...]] = ("data", "test", "out")

    data: Path | None = None
    test: Path | None = None
    input: tuple[str, ...] | None = None
    output: tuple[str, ...] | None = None
    test_input: tuple[str, ...] | None = None
    test_output: tuple[str, ...] | None = None
    dt: float | None = None  # [s]
    seed: int = 0
    members: int | None = None
    configs: tuple[tuple[int, int, int], ...] | None = None
    curriculum: tuple[tuple[int | None, int], ...] | None = None  # horizons [samples]
    workers: int | None = None
    quick: bool = False
    arx_lags: tuple[int, int] | None = None
    progress: bool = True
    plot: bool = True
    out: Path = Path("runs/identify")


@dataclass(frozen=True)
class CalibrateConfig(_Config):
    """``servo-pendulum calibrate``: :func:`servo_pendulum.identify.calibrate` on a rig log
    (a Dataset ``.npz``). ``None``: the calibration's defaults (``rig``: the log's own
    ``metadata["rig"]`` or the IP02-like rig; ``"ip02"`` or a JSON file of RigConfig keywords)."""

    KIND: ClassVar[str] = "calibrate"
    PATHS: ClassVar[tuple[str, ...]] = ("data", "out")

    data: Path | None = None
    preset: str | None = None
    rig: str | None = None
    window: float | None = None  # [s]
    stride: float | None = None  # [s]
    max_iter: int | None = None
    out: Path = Path("runs/calibrate")


CONFIGS: dict[str, type[_Config]] = {
    c.KIND: c
    for c in (
        CollectConfig,
        TrainConfig,
        SweepConfig,
        CompareConfig,
        DemoConfig,
        RlTrainConfig,
        RlEvalConfig,
        IdentifyConfig,
        CalibrateConfig,
    )
}


def write_manifest(
    out: str | os.PathLike,
    config: _Config,
    outputs: Sequence[str | os.PathLike],
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``out/manifest.json`` for a run of ``config`` that wrote ``outputs`` (paths relative to
    ``out``, or absolute ones inside it); returns its path."""
    from servo_pendulum import __version__

    out = Path(out)
    names = [Path(os.path.relpath(p, out)).as_posix() for p in outputs]
    payload = {
        "format": MANIFEST_FORMAT,
        "format_version": MANIFEST_VERSION,
        "kind": config.KIND,
        "package_version": __version__,
        "config": config.to_dict(),
        "outputs": names,
        **(extra or {}),
    }
    path = out / MANIFEST_NAME
    out.mkdir(parents=True, exist_ok=True)
    from servo_pendulum.identify._files import write_text

    write_text(path, json.dumps(payload, indent=2, default=str) + "\n")
    return path


def read_manifest(path: str | os.PathLike) -> dict[str, Any]:
    """The manifest of a run folder (or the file itself), its format and version checked."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST_NAME
    data = json.loads(path.read_text())
    if data.get("format") != MANIFEST_FORMAT:
        raise ConfigError(f"{path}: not a servo-pendulum run manifest (format {data.get('format')!r})", "format")
    if int(data.get("format_version", 0)) > MANIFEST_VERSION:
        raise ConfigError(
            f"{path}: manifest version {data['format_version']} is newer than this package reads "
            f"({MANIFEST_VERSION}); upgrade servo-pendulum",
            "format_version",
        )
    return data


def config_from_manifest(manifest: str | os.PathLike | Mapping[str, Any]):
    """The config a run was made with, from its manifest (a path or the dict of :func:`read_manifest`)."""
    data = manifest if isinstance(manifest, Mapping) else read_manifest(manifest)
    kind = data["kind"]
    if kind not in CONFIGS:
        raise ConfigError(f"unknown run kind {kind!r}: expected one of {', '.join(CONFIGS)}", "kind")
    return CONFIGS[kind].from_dict(data["config"])


__all__ = [
    "CONFIGS",
    "MANIFEST_FORMAT",
    "MANIFEST_NAME",
    "MANIFEST_VERSION",
    "CalibrateConfig",
    "CollectConfig",
    "CompareConfig",
    "DemoConfig",
    "IdentifyConfig",
    "NetworkOptions",
    "RlEvalConfig",
    "RlTrainConfig",
    "SweepConfig",
    "TrainConfig",
    "config_from_manifest",
    "read_manifest",
    "write_manifest",
]
