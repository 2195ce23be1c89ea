"""stable-baselines3 files read and written without unpickling (issue 13: no code from data).

- :class:`ObservationStats`: what SB3's ``VecNormalize`` needs to normalise observations, saved by
  ``servo-pendulum rl train`` as ``obs_normalization.npz`` (plain arrays) instead of a pickle;
- :func:`pickle_free_objects`: ``custom_objects`` for SB3's ``load`` that replace every pickled
  entry of a model zip, so that SB3 unpickles nothing.

:func:`servo_pendulum.policy.load_sb3` uses both; ``trust_pickle=True`` there is the only way
to unpickle (which runs any code the file's author put in it).
"""

from __future__ import annotations

import io
import json
import math
import os
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from servo_pendulum.errors import ConfigError, ModelFormatError

#: The observation statistics ``servo-pendulum rl train`` saves beside ``policy.zip`` (plain arrays).
OBS_STATS_FILE = "obs_normalization.npz"
#: What earlier versions saved instead: SB3's pickled ``VecNormalize``, read only with ``trust_pickle=True``.
LEGACY_OBS_STATS_FILE = "vecnormalize.pkl"
OBS_STATS_FORMAT = "servo-pendulum-obs-normalization"
OBS_STATS_VERSION = 1
# A statistics file holds a few vectors of the observation's size: anything larger is not one.
_OBS_STATS_MAX_BYTES = 1 << 20
_OBS_STATS_SCALARS = ("count", "clip_obs", "epsilon", "ret_mean", "ret_var", "ret_count", "clip_reward", "gamma")
_OBS_STATS_FLAGS = ("norm_obs", "norm_reward")
# (lower bound, strict) of the scalars; gamma is also at most 1, ret_mean any finite number.
_OBS_STATS_LOW = {
    "count": (0.0, True),
    "clip_obs": (0.0, True),
    "epsilon": (0.0, False),
    "ret_var": (0.0, False),
    "ret_count": (0.0, True),
    "clip_reward": (0.0, True),
    "gamma": (0.0, False),
}


@dataclass(frozen=True)
class ObservationStats:
    """What SB3's ``VecNormalize`` needs to normalise observations at evaluation, without pickle.

    ``mean``/``var``: the running mean and variance of each observation component (in its units,
    squared for ``var``) over ``count`` observations; an observation becomes
    ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` in float32, exactly as
    ``VecNormalize.normalize_obs`` does (nothing when ``norm_obs`` is False). The return
    statistics (``ret_mean``, ``ret_var``, ``ret_count``, ``clip_reward``, ``gamma``,
    ``norm_reward``) are kept so that :meth:`to_vecnormalize` gives back the whole wrapper.
    :meth:`save` writes a ``.npz`` of plain arrays; :meth:`load` reads it with
    ``allow_pickle=False`` and checks every field.
    """

    mean: np.ndarray
    var: np.ndarray
    count: float
    clip_obs: float = 10.0
    epsilon: float = 1e-8
    norm_obs: bool = True
    norm_reward: bool = False
    ret_mean: float = 0.0
    ret_var: float = 1.0
    ret_count: float = 1e-4
    clip_reward: float = 10.0
    gamma: float = 0.99

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=np.float64)
        var = np.array(self.var, dtype=np.float64)
        if mean.ndim != 1 or mean.size == 0 or var.shape != mean.shape:
            raise ConfigError(f"mean and var must be vectors of one size, got {mean.shape} and {var.shape}", "var")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0)):
            raise ConfigError("mean must be finite and var finite and non-negative", "var")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "var", var)
        for name in _OBS_STATS_SCALARS:
            value = float(getattr(self, name))
            low, strict = _OBS_STATS_LOW.get(name, (-math.inf, False))
            if not (math.isfinite(value) and (value > low if strict else value >= low)) or (
                name == "gamma" and value > 1
            ):
                raise ConfigError(f"{name} = {value} is out of range", name)
            object.__setattr__(self, name, value)
        for name in _OBS_STATS_FLAGS:
            object.__setattr__(self, name, bool(getattr(self, name)))

    @classmethod
    def from_vecnormalize(cls, vec_normalize: Any) -> ObservationStats:
        """The statistics of an SB3 ``VecNormalize`` (a Box observation space)."""
        obs_rms, ret_rms = vec_normalize.obs_rms, vec_normalize.ret_rms
        if isinstance(obs_rms, dict):
            raise ConfigError("a dict observation space has no single observation statistics", "obs_rms")
        return cls(
            obs_rms.mean,
            obs_rms.var,
            obs_rms.count,
            vec_normalize.clip_obs,
            vec_normalize.epsilon,
            vec_normalize.norm_obs,
            vec_normalize.norm_reward,
            float(np.asarray(ret_rms.mean)),
            float(np.asarray(ret_rms.var)),
            ret_rms.count,
            vec_normalize.clip_reward,
            vec_normalize.gamma,
        )

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` (..., n) normalised as ``VecNormalize.normalize_obs`` does (a copy)."""
        obs = np.array(obs)
        if not self.norm_obs:
            return obs
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs).astype(
            np.float32
        )

    def to_vecnormalize(self, venv: Any) -> Any:
        """An SB3 ``VecNormalize`` around ``venv`` holding these statistics, frozen (``training=False``)."""
        from stable_baselines3.common.vec_env import VecNormalize

        wrapped = VecNormalize(
            venv,
            training=False,
            norm_obs=self.norm_obs,
            norm_reward=self.norm_reward,
            clip_obs=self.clip_obs,
            clip_reward=self.clip_reward,
            gamma=self.gamma,
            epsilon=self.epsilon,
        )
        obs_rms: Any = wrapped.obs_rms  # a Box space's: one RunningMeanStd
        obs_rms.mean, obs_rms.var, obs_rms.count = self.mean.copy(), self.var.copy(), self.count
        wrapped.ret_rms.mean, wrapped.ret_rms.var = np.float64(self.ret_mean), np.float64(self.ret_var)
        wrapped.ret_rms.count = self.ret_count
        return wrapped

    def save(self, path: str | os.PathLike) -> Path:
        """Write the statistics as a ``.npz`` of plain arrays (no pickle) and return its path."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.array(OBS_STATS_FORMAT),
            "format_version": np.array(OBS_STATS_VERSION, dtype=np.int64),
            "mean": self.mean,
            "var": self.var,
        }
        arrays.update({name: np.array(getattr(self, name), dtype=np.float64) for name in _OBS_STATS_SCALARS})
        arrays.update({name: np.array(getattr(self, name), dtype=np.bool_) for name in _OBS_STATS_FLAGS})
        from servo_pendulum.identify._files import atomic_write

        with atomic_write(path) as f:  # a failed write leaves the previous file, never half of one
            np.savez(f, **arrays)  # type: ignore[arg-type]
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ObservationStats:
        """Read what :meth:`save` wrote; ``ModelFormatError`` (its ``field`` the array at fault) for
        anything else. No pickle is read, and no array larger than the file is allocated."""
        path = Path(path)
        arrays = _read_plain_npz(path, _OBS_STATS_MAX_BYTES)

        def get(name: str, kind: str, shape: tuple[int, ...] | None = ()) -> Any:
            if name not in arrays:
                raise ModelFormatError(f"{path}: no {name!r} array (not an observation statistics file)", name)
            a = arrays[name]
            ok = {
                "f": a.dtype.kind in "fiu",
                "b": a.dtype.kind == "b",
                "i": a.dtype.kind in "iu",
                "U": a.dtype.kind == "U",
            }
            if not ok[kind] or (shape is not None and a.shape != shape) or (shape is None and a.ndim != 1):
                raise ModelFormatError(f"{path}: {name!r} has dtype {a.dtype} and shape {a.shape}", name)
            return a

        if str(get("format", "U")) != OBS_STATS_FORMAT:
            raise ModelFormatError(f"{path}: not an observation statistics file ({OBS_STATS_FORMAT})", "format")
        version = int(get("format_version", "i"))
        if version != OBS_STATS_VERSION:
            raise ModelFormatError(
                f"{path}: observation statistics version {version}; this version reads {OBS_STATS_VERSION}",
                "format_version",
            )
        values: dict[str, Any] = {"mean": get("mean", "f", None), "var": get("var", "f", None)}
        values.update({name: float(get(name, "f")) for name in _OBS_STATS_SCALARS})
        values.update({name: bool(get(name, "b")) for name in _OBS_STATS_FLAGS})
        try:
            return cls(**values)
        except ConfigError as e:
            raise ModelFormatError(f"{path}: {e}", e.field) from None


def _read_plain_npz(path: Path, max_bytes: int) -> dict[str, np.ndarray]:
    """The arrays of a small ``.npz`` of plain (non-object) arrays, each checked against its file
    size before it is allocated; ``ModelFormatError`` for anything else."""
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as z:
            members = z.infolist()
            if sum(m.file_size for m in members) > max_bytes:
                raise ModelFormatError(f"{path}: larger than {max_bytes} bytes unpacked", "file")
            for m in members:
                name = m.filename.removesuffix(".npy")
                raw = z.read(m)  # at most m.file_size bytes: zipfile stops there
                f = io.BytesIO(raw)
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise ModelFormatError(f"{path}: {name!r} is an npy file of version {version}", name)
                if dtype.hasobject or math.prod(shape) * dtype.itemsize > len(raw):
                    raise ModelFormatError(f"{path}: {name!r} is an object array or larger than its data", name)
                f.seek(0)
                arrays[name] = np.lib.format.read_array(f, allow_pickle=False)
    except ModelFormatError:
        raise
    # zipfile's own: NotImplementedError (an unknown compression), RuntimeError (encrypted), zlib.error.
    except (
        OSError,
        EOFError,
        ValueError,
        zipfile.BadZipFile,
        KeyError,
        NotImplementedError,
        RuntimeError,
        zlib.error,
    ) as e:
        if isinstance(e, FileNotFoundError):
            raise
        raise ModelFormatError(f"{path}: not a readable observation statistics file ({e})", "file") from None
    return arrays


#: Pickled entries of an SB3 zip's ``data`` that prediction does not use: :func:`~servo_pendulum.policy.load_sb3` sets them
#: to None (SB3 rebuilds buffers and counters when training resumes) instead of unpickling them.
_SB3_UNUSED = (
    "_last_obs",
    "_last_original_obs",
    "_last_episode_starts",
    "ep_info_buffer",
    "ep_success_buffer",
    "rollout_buffer_class",
    "replay_buffer_class",
    "action_noise",
)
#: Schedules (training only): a constant, the saved one's value where SB3 wrote it readably, else 0.
_SB3_SCHEDULES = ("learning_rate", "lr_schedule", "clip_range", "clip_range_vf")
#: Sizes of the training buffers SB3 allocates on load: one step each, as prediction needs none
#: (and a file's size cannot make the loader allocate gigabytes).
_SB3_BUFFER_SIZES = ("n_steps", "buffer_size")


def _pickle_needed(file: Path, key: str, why: str) -> ConfigError:
    return ConfigError(
        f"{file}: the model's {key!r} {why}, so it can only be unpickled; unpickling runs any code the file's "
        "author put in it: pass trust_pickle=True (--trust-pickle) only for a file you trust",
        "trust_pickle",
    )


def _box(file: Path, key: str, item: dict[str, Any]) -> Any:
    """A Box space rebuilt from the readable fields SB3 writes beside its pickle (dtype, shape, bounds)."""
    import gymnasium as gym

    try:
        shape = tuple(int(n) for n in item["_shape"])
        dtype = np.dtype(str(item["dtype"]))
        bounds = []
        for side in ("low", "high"):
            text = str(item[side])
            if "..." in text or not (text.startswith("[") and text.endswith("]")):
                raise _pickle_needed(file, key, f"has its {side} bound summarised ({text!r})")
            values = np.array([float(v) for v in text[1:-1].split()], dtype=np.float64)
            bounds.append(values.astype(dtype).reshape(shape))
    except ConfigError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise _pickle_needed(file, key, f"is not a Box with readable bounds ({e})") from None
    if not str(item.get(":type:", "")).endswith("gymnasium.spaces.box.Box'>") or dtype.kind != "f":
        raise _pickle_needed(file, key, f"is a {item.get(':type:')} of {dtype}, not a float Box")
    return gym.spaces.Box(bounds[0], bounds[1], shape, dtype)


def _constant(value: float) -> Callable[[float], float]:
    return lambda _progress_remaining: value


def _check_network_size(file: Path, data: dict[str, Any], weights_bytes: int) -> None:
    """Refuse a ``policy_kwargs["net_arch"]`` whose layers need more weights than ``policy.pth``
    holds: SB3 would allocate them before it finds the file's weights do not fit."""
    kwargs = data.get("policy_kwargs")
    arch = kwargs.get("net_arch") if isinstance(kwargs, dict) else None
    if arch is None:
        return  # SB3's default MlpPolicy: two layers of 64 or 256
    stacks = list(arch.values()) if isinstance(arch, dict) else [arch]
    shape = (
        data.get("observation_space", {}).get("_shape", [1]) if isinstance(data.get("observation_space"), dict) else [1]
    )
    inputs = math.prod(int(n) for n in shape) if all(isinstance(n, int) and n > 0 for n in shape) else 1
    weights = 0
    for stack in stacks:
        widths = stack if isinstance(stack, list) else [stack]
        if not all(isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in widths):
            raise ConfigError(
                f"{file}: policy_kwargs net_arch {arch!r} is not lists of positive layer widths", "policy"
            )
        previous = inputs
        for w in widths:
            weights += previous * w  # a lower bound: the biases and output layers come on top
            previous = w
    if 4 * weights > 2 * weights_bytes + (1 << 20):
        raise ConfigError(
            f"{file}: policy_kwargs net_arch {arch!r} needs at least {weights} weights; policy.pth holds {weights_bytes} bytes",
            "policy",
        )


def pickle_free_objects(file: Path, cls: Any) -> dict[str, Any]:
    """``custom_objects`` for ``cls.load(file)`` replacing every pickled entry of the zip's ``data``,
    so that SB3 unpickles nothing: the spaces from their readable fields, the policy class from the
    algorithm's ``MlpPolicy`` (after checking it is the saved one), schedules as constants (they
    matter for training only), counters and buffers as None, the training buffers one step long
    for one env. Raises ``ConfigError`` naming an entry it cannot rebuild, or for a network larger
    than the weights the zip holds (checked before SB3 allocates it). The ``.pth`` tensors SB3
    reads with ``torch.load(weights_only=True)``, which loads tensors and plain containers only."""
    try:
        with zipfile.ZipFile(file) as z:
            info = z.getinfo("data")
            if info.file_size > 64 << 20:
                raise ConfigError(f"{file}: its 'data' entry unpacks to {info.file_size} bytes", "policy")
            data = json.loads(z.read(info).decode("utf-8"))
            weights_bytes = sum(m.file_size for m in z.infolist() if m.filename == "policy.pth")
    except (
        zipfile.BadZipFile,
        KeyError,
        UnicodeDecodeError,
        json.JSONDecodeError,
        OSError,
        NotImplementedError,
        RuntimeError,
        zlib.error,
    ) as e:
        raise ConfigError(f"{file}: not a stable-baselines3 model ({type(e).__name__}: {e})", "policy") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{file}: not a stable-baselines3 model (its data is not an object)", "policy")
    policy_cls = cls.policy_aliases["MlpPolicy"]
    saved = data.get("policy_class")
    named = saved.get("__init__", "") if isinstance(saved, dict) else ""
    if not (isinstance(saved, dict) and str(named).startswith(f"<function {policy_cls.__name__}.__init__ ")):
        raise _pickle_needed(file, "policy_class", f"is not {cls.__name__}'s MlpPolicy ({policy_cls.__name__})")
    objects: dict[str, Any] = {"policy_class": policy_cls}
    objects.update({key: 1 for key in (*_SB3_BUFFER_SIZES, "n_envs") if key in data})
    _check_network_size(file, data, weights_bytes)
    for key, item in data.items():
        if key == "policy_class" or not (isinstance(item, dict) and ":serialized:" in item):
            continue
        if key in ("observation_space", "action_space"):
            objects[key] = _box(file, key, item)
        elif key in _SB3_UNUSED:
            objects[key] = None
        elif key in _SB3_SCHEDULES:
            text = str(item.get("value_schedule", ""))
            head, _, rest = text.partition("ConstantSchedule(val=")
            try:
                objects[key] = _constant(float(rest.rstrip(")"))) if not head and rest else _constant(0.0)
            except ValueError:
                objects[key] = _constant(0.0)
        elif key == "train_freq":
            from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

            objects[key] = TrainFreq(1, TrainFrequencyUnit.STEP)
        else:
            raise _pickle_needed(file, key, "is a pickled object this loader does not rebuild")
    return objects


__all__ = [
    "LEGACY_OBS_STATS_FILE",
    "OBS_STATS_FILE",
    "OBS_STATS_FORMAT",
    "OBS_STATS_VERSION",
    "ObservationStats",
    "pickle_free_objects",
]
