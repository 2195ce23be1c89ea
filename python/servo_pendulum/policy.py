"""One policy interface for every controller the tools run: a batch of observations to volts.

A :class:`Policy` maps observations ``(n, 4)`` ``[x m, x_dot m/s, theta rad, theta_dot rad/s]``
to voltages ``(n,)`` [V], before the amplifier's clipping. Three implementations:

- :class:`LinearStateFeedback`: the LSVF ``V = -K obs`` (pole placement, or any gain);
- :class:`SB3Policy`: a saved stable-baselines3 model (:func:`load_sb3`), deterministic, with the
  observation statistics it was trained with (:class:`ObservationStats`, ``obs_normalization.npz``),
  its ``[-1, 1]`` actions scaled to volts;
- :class:`FunctionPolicy`: any plain callable of the same signature.

``servo-pendulum compare`` (:mod:`servo_pendulum.identify.compare`) and ``rl eval``
(:func:`servo_pendulum.rl.evaluate`) both act through this interface. Neither Gymnasium nor
stable-baselines3 is imported here until an SB3 model is loaded.

No code runs from a file unless asked: :func:`load_sb3` rebuilds SB3's pickled objects itself
and reads the observation statistics from a plain ``.npz``; only ``trust_pickle=True`` lets SB3
unpickle the zip's objects and reads an old ``vecnormalize.pkl``, and unpickling a file runs any
code its author put in it.
"""

from __future__ import annotations

import json
import os
import pickle
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from servo_pendulum import _native
from servo_pendulum.errors import ConfigError, ModelFormatError
from servo_pendulum.sb3_files import LEGACY_OBS_STATS_FILE, OBS_STATS_FILE, ObservationStats, pickle_free_objects

#: The stable-baselines3 algorithms :func:`load_sb3` tries, in this order, when a zip does not name its own.
SB3_ALGOS = ("PPO", "SAC", "TD3", "A2C", "DDPG")


@runtime_checkable
class Policy(Protocol):
    """Observations ``(n, 4)`` -> voltages ``(n,)`` [V]; ``name`` short, ``description`` for reports."""

    @property
    def name(self) -> str: ...

    @property
    def description(self) -> str: ...

    def __call__(self, obs: np.ndarray) -> np.ndarray: ...


def _batch(obs: np.ndarray) -> np.ndarray:
    obs = np.asarray(obs)
    return obs[None] if obs.ndim == 1 else obs


class _Single:
    """``action(obs, excitation_V)``: one observation (4,) to one voltage [V], the excitation added."""

    def action(self, obs: np.ndarray, excitation_V: float = 0.0) -> float:
        return excitation_V + float(self(_batch(obs))[0])  # type: ignore[operator]


@dataclass(frozen=True)
class LinearStateFeedback(_Single):
    """``V = -K obs``, ``K`` (4,) [V/m, V s/m, V/rad, V s/rad]; clipped to ``+-max_voltage`` [V] if given."""

    gain: np.ndarray | Sequence[float]
    name: str = "lsvf"
    description: str = ""
    max_voltage: float | None = None

    def __post_init__(self) -> None:
        k = np.asarray(self.gain, dtype=np.float64)
        if k.shape != (4,) or not np.all(np.isfinite(k)):
            raise ConfigError(f"the LSVF gain must be 4 finite numbers, got {self.gain!r}", "gain")
        object.__setattr__(self, "gain", k)
        if not self.description:
            text = ", ".join(f"{v:.2f}" for v in k)
            object.__setattr__(self, "description", f"LSVF V = -K obs, K = [{text}] [V/m, V s/m, V/rad, V s/rad]")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        volts = -(np.asarray(_batch(obs), np.float64) @ self.gain)
        if self.max_voltage is not None:
            volts = np.clip(volts, -self.max_voltage, self.max_voltage)
        return volts


@dataclass(frozen=True)
class FunctionPolicy(_Single):
    """A plain callable ``fn(obs (n, 4)) -> volts (n,)`` as a :class:`Policy`."""

    fn: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    name: str = "callable"
    description: str = ""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = _batch(obs)
        return np.asarray(self.fn(obs), dtype=np.float64).reshape(len(obs))


def as_policy(policy: Policy | Callable[[np.ndarray], np.ndarray], name: str | None = None) -> Policy:
    """``policy`` if it is one, else a callable wrapped in a :class:`FunctionPolicy`."""
    if isinstance(policy, Policy):
        return policy
    if not callable(policy):
        raise TypeError(f"a policy is a callable of observations (n, 4) -> volts (n,), got {policy!r}")
    label = str(name or getattr(policy, "__name__", None) or "callable")
    return FunctionPolicy(policy, label, f"callable {label}")


@dataclass(frozen=True)
class SB3Policy(_Single):
    """A saved stable-baselines3 model acting deterministically.

    ``agent``: the loaded algorithm; ``obs_stats``: its :class:`ObservationStats` or None, read
    from ``obs_stats_file``; ``volts_per_action`` [V]: the scale of its actions (``max_voltage`` for
    a ``[-1, 1]`` box, 1 for a box in volts); ``run``: the ``run.json`` of ``servo-pendulum rl
    train`` beside it, if any.
    """

    agent: Any = field(repr=False)
    name: str
    description: str
    algo: str
    path: Path
    volts_per_action: float
    normalized_actions: bool
    obs_stats: ObservationStats | None = field(default=None, repr=False)
    obs_stats_file: Path | None = None
    run: dict[str, Any] | None = field(default=None, repr=False)

    @property
    def reward(self) -> str | None:
        """The reward it was trained with (from ``run.json``), if known."""
        return None if self.run is None else self.run.get("reward")

    @property
    def model(self) -> str | None:
        """The surrogate model it was trained on (from ``run.json``), if any."""
        return None if self.run is None else self.run.get("model")

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The agent's deterministic actions ``(n, 1)`` for observations already normalised."""
        actions, _ = self.agent.predict(obs, deterministic=True)
        return actions

    def actions(self, obs: np.ndarray) -> np.ndarray:
        """The agent's actions ``(n, 1)`` for raw observations (normalised here by ``obs_stats``)."""
        seen = np.asarray(_batch(obs), np.float32)
        if self.obs_stats is not None:
            seen = self.obs_stats.normalize_obs(seen)
        return self.act(seen)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        a = np.asarray(self.actions(obs))
        return self.volts_per_action * a.reshape(len(a), -1)[:, 0].astype(np.float64)

    def scaled_to(self, max_voltage: float) -> SB3Policy:
        """The same policy with ``[-1, 1]`` actions meaning ``+-max_voltage`` [V] (an env's amplifier)."""
        if not self.normalized_actions:
            return self
        return replace(self, volts_per_action=float(max_voltage))


def policy_file(path: str | os.PathLike) -> Path:
    """``DIR/policy.zip`` for a folder, ``PATH.zip`` when SB3's suffix was left off, else ``path``."""
    p = Path(path)
    if p.is_dir():
        p = p / "policy.zip"
    elif not p.exists() and p.with_name(p.name + ".zip").is_file():
        p = p.with_name(p.name + ".zip")
    if not p.is_file():
        raise FileNotFoundError(f"no policy at {p} (expected the policy.zip written by 'servo-pendulum rl train')")
    return p


def _named_algo(path: Path) -> str | None:
    """The algorithm an SB3 zip names in its saved policy class, if one of :data:`SB3_ALGOS`."""
    try:
        with zipfile.ZipFile(path) as z:
            data = z.read("data").decode("utf-8", "replace")
    except (zipfile.BadZipFile, KeyError):
        return None
    for algo in SB3_ALGOS:
        if f"stable_baselines3.{algo.lower()}" in data:
            return algo
    return None


def load_sb3(
    path: str | os.PathLike,
    max_voltage: float = _native.EnvConfig().max_voltage,
    *,
    name: str | None = None,
    algos: Sequence[str] = SB3_ALGOS,
    trust_pickle: bool = False,
) -> SB3Policy:
    """A saved stable-baselines3 model as an :class:`SB3Policy`, for prediction.

    ``path``: a folder written by ``servo-pendulum rl train``, its ``policy.zip``, or any SB3 zip
    (the ``.zip`` may be left off). The algorithm comes from ``run.json`` beside it, else from the
    zip's saved policy class, else from the first of ``algos`` that loads it.
    ``obs_normalization.npz`` beside it (``rl train``'s observation statistics,
    :class:`ObservationStats`) is applied to every observation.
    ``max_voltage`` [V]: what an action of 1 means when the action box is ``[-1, 1]``.

    **Code execution.** An SB3 zip stores some objects (spaces, the policy class, schedules,
    buffers) as cloudpickle, and SB3's ``load`` unpickles them: unpickling runs any code the
    file's author put there. By default (``trust_pickle=False``) nothing is unpickled: those
    entries are rebuilt here and handed to SB3 as ``custom_objects`` (spaces from the readable
    bounds saved beside them, the algorithm's ``MlpPolicy`` after checking it is the saved class,
    constant schedules, no buffers), the network weights are read by ``torch.load`` with
    ``weights_only=True`` (tensors and plain containers only), and a model with any other pickled
    entry (custom policy classes, pickled ``policy_kwargs``) is refused with a ``ConfigError``
    (field ``trust_pickle``). An earlier version's ``vecnormalize.pkl`` (a pickle) without
    ``obs_normalization.npz`` is refused the same way. ``trust_pickle=True`` means the files are
    yours: SB3 loads the zip its own way (unpickling) and ``vecnormalize.pkl`` is unpickled.

    Raises ``FileNotFoundError`` for no file, ``ConfigError`` (a ``ValueError``) for one no
    algorithm loads, that needs ``trust_pickle``, or without stable-baselines3, and
    ``ModelFormatError`` for a damaged ``obs_normalization.npz``.
    """
    try:
        import stable_baselines3 as sb3
    except ImportError as e:
        raise ConfigError(
            f'policy {str(path)!r} needs stable-baselines3: pip install "servo-pendulum[rl]"', "policy"
        ) from e
    file = policy_file(path)
    run_file = file.parent / "run.json"
    run = None
    if run_file.is_file():
        try:
            run = json.loads(run_file.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ConfigError(f"{run_file}: not JSON ({e})", "policy") from None
        if not isinstance(run, dict):
            raise ConfigError(f"{run_file}: not a JSON object", "policy")
    named = str(run["algo"]).upper() if run is not None and "algo" in run else _named_algo(file)
    order = [named] if named is not None and named in SB3_ALGOS else list(algos)
    failures = []
    for algo in order:
        cls = getattr(sb3, algo)
        try:
            custom = None if trust_pickle else pickle_free_objects(file, cls)
            agent = cls.load(str(file), device="cpu", custom_objects=custom)
            break
        except Exception as e:  # the wrong algorithm fails somewhere while rebuilding its policy
            failures.append(e)
    else:
        # This module's own refusals (not a zip, needs trust_pickle) say it best when every
        # algorithm met one; otherwise the first failure of SB3 itself.
        ours = [e for e in failures if isinstance(e, ConfigError)]
        if len(ours) == len(failures):
            raise next((e for e in ours if e.field != "trust_pickle"), ours[0])
        first = next(e for e in failures if e not in ours)
        raise ConfigError(
            f"{file}: not a stable-baselines3 model that {', '.join(order)} loads ({type(first).__name__}: {first})",
            "policy",
        )
    obs_shape = getattr(agent.observation_space, "shape", None)
    act_shape = getattr(agent.action_space, "shape", None)
    if obs_shape != (4,) or act_shape != (1,):
        raise ConfigError(
            f"{file}: the policy maps observations {obs_shape} to actions {act_shape}; this env needs (4,) -> (1,)",
            "policy",
        )
    low, high = np.asarray(agent.action_space.low, np.float64), np.asarray(agent.action_space.high, np.float64)
    normalized = bool(np.allclose(low, -1.0) and np.allclose(high, 1.0))
    stats, stats_file = _observation_stats(file.parent, trust_pickle)
    if stats is None and run is not None and run.get("normalize_obs") is True:
        # Raw observations would give a policy trained on normalised ones a wrong action, silently.
        raise ConfigError(
            f"{file.parent}: run.json says the policy was trained on normalised observations, but "
            f"{OBS_STATS_FILE} (their statistics) is missing",
            "policy",
        )
    if stats is not None and stats.mean.shape != (4,):
        raise ModelFormatError(f"{stats_file}: statistics of {stats.mean.shape} observations, not (4,)", "mean")
    units = f"actions in [-1, 1] scaled to +-{max_voltage:g} V" if normalized else "actions in volts"
    normalised = f", observations normalised by {stats_file.name}" if stats_file is not None else ""
    label = type(agent).__name__
    if name is None:
        name = f"{label} ({run['env']} env)" if run is not None and "env" in run else f"{label} ({file})"
    return SB3Policy(
        agent,
        name,
        f"stable-baselines3 {label} from {path} (deterministic, {units}{normalised})",
        label.lower(),
        file,
        float(max_voltage) if normalized else 1.0,
        normalized,
        stats,
        stats_file,
        run,
    )


def _observation_stats(folder: Path, trust_pickle: bool) -> tuple[ObservationStats | None, Path | None]:
    """The observation statistics ``rl train`` saved in ``folder``: :data:`OBS_STATS_FILE`, else
    (``trust_pickle`` only) an earlier version's pickled ``VecNormalize``; (None, None) for none."""
    # The policy only makes sense on observations normalised the way it was trained.
    stats_file = folder / OBS_STATS_FILE
    if stats_file.is_file():
        return ObservationStats.load(stats_file), stats_file
    legacy = folder / LEGACY_OBS_STATS_FILE
    if not legacy.is_file():
        return None, None
    if not trust_pickle:
        raise ConfigError(
            f"{legacy}: observation statistics saved as a pickle by an earlier version; unpickling runs any code "
            f"the file's author put in it, so it is not read: pass trust_pickle=True (--trust-pickle) only for a "
            f"file you trust (ObservationStats.from_vecnormalize(...).save('{OBS_STATS_FILE}') converts it once)",
            "trust_pickle",
        )
    with open(legacy, "rb") as f:
        vec_normalize = pickle.load(f)  # the caller trusts this file (trust_pickle=True)
    return ObservationStats.from_vecnormalize(vec_normalize), legacy


__all__ = [
    "LEGACY_OBS_STATS_FILE",
    "OBS_STATS_FILE",
    "SB3_ALGOS",
    "ObservationStats",
    "FunctionPolicy",
    "LinearStateFeedback",
    "Policy",
    "SB3Policy",
    "as_policy",
    "load_sb3",
    "policy_file",
]
