"""stable-baselines3 over the native batch: ``ServoPendulumSB3VecEnv`` speaks SB3's ``VecEnv`` API.

Importing this module imports stable-baselines3 (the ``rl`` or ``test`` extra); ``import
servo_pendulum.envs`` does not, and ``servo_pendulum.envs.ServoPendulumSB3VecEnv`` imports it on
first use.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

try:
    from stable_baselines3.common.vec_env import VecEnv
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise gym.error.DependencyNotInstalled(
        'the stable-baselines3 adapter needs stable-baselines3: pip install "servo-pendulum[rl]"'
    ) from e

from servo_pendulum.errors import ConfigError

from .vector import ServoPendulumSurrogateVectorEnv, ServoPendulumVectorEnv


class ServoPendulumSB3VecEnv(VecEnv):
    """``num_envs`` ServoPendulum-v0 sub-envs as one stable-baselines3 ``VecEnv``, stepped in Rust.

    Takes every argument of :class:`ServoPendulumVectorEnv` (preset, parameters as numbers or
    per-sub-env arrays, ``randomize``, controller, reward, ``max_episode_steps``, ...) except
    ``autoreset_mode``; with ``model=`` (a NarxModel or its path), the sub-envs are
    ServoPendulumSurrogate-v0's instead (:class:`ServoPendulumSurrogateVectorEnv`'s arguments),
    and a sub-env that left the model's domain has ``infos[i]["out_of_domain"]`` (its episode was
    truncated). Otherwise ``autoreset_mode``: SB3 resets in the same step, so a sub-env whose episode ended returns the
    new episode's first observation, with ``infos[i]["terminal_observation"]`` (the last one)
    and ``infos[i]["TimeLimit.truncated"]`` (truncated and not terminated), as SB3's
    ``DummyVecEnv`` of single envs does. ``infos[i]`` also carries the step's ``"voltage"`` [V]
    and ``"time"`` [s]; rewards are float32, observations float32 (num_envs, 4), fresh each call.

    ``normalize_actions=True`` (default): the action space is ``Box(-1, 1, (1,), float32)``, as
    SB3's policies expect, and an action ``a`` is sent as ``a * max_voltage`` volts (beyond +-1 it
    saturates like any voltage beyond the amplifier's limit; under the LSVF it is the excitation
    added to ``-K s``). The env's own units stay volts: ``normalize_actions=False`` exposes the
    physical ``Box(-max_voltage, max_voltage)`` (SB3's checker then warns about the box).

    Use with ``PPO("MlpPolicy", env)``, ``SAC``, ``VecNormalize(env)``, and ``VecMonitor(env)``
    for episode statistics in the logs. ``seed()`` and ``set_options()`` apply at the next
    ``reset()`` as in every SB3 VecEnv (``set_options({"state": ...})`` starts there).
    ``get_attr`` returns the shared value for every index (``"params"``: each sub-env's
    parameter dict); the sub-envs are one native batch, so ``set_attr`` on some of them and
    ``env_method`` are refused.
    """

    def __init__(self, num_envs: int = 1, *, normalize_actions: bool = True, **env_kwargs: Any) -> None:
        if "autoreset_mode" in env_kwargs:
            raise ConfigError(
                "the SB3 adapter always resets in the same step (SB3's convention): drop autoreset_mode",
                "autoreset_mode",
            )
        # With a model: the surrogate's batch (ServoPendulumSurrogate-v0 sub-envs), else the plant's.
        kind = ServoPendulumSurrogateVectorEnv if "model" in env_kwargs else ServoPendulumVectorEnv
        self.venv = kind(num_envs, autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
        self._surrogate = kind is ServoPendulumSurrogateVectorEnv
        self.normalize_actions = bool(normalize_actions)
        self._action_scale = self.venv.max_voltage if self.normalize_actions else 1.0
        if self.normalize_actions:
            action_space: spaces.Space[Any] = spaces.Box(-1.0, 1.0, (1,), np.float32)
        else:
            action_space = self.venv.single_action_space
        self._actions: np.ndarray | None = None
        super().__init__(self.venv.num_envs, self.venv.single_observation_space, action_space)

    # The VecEnv API ---------------------------------------------------------------------------

    def reset(self) -> np.ndarray:
        n = self.num_envs
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        with_state = np.array(["state" in o for o in self._options], dtype=np.bool_)
        core = self.venv.core
        if with_state.any():
            states = np.zeros((n, 4))
            for i in np.flatnonzero(with_state):
                states[i] = np.asarray(self._options[i]["state"], dtype=np.float64)
            obs = core.reset(seeds, states, with_state)
            if not with_state.all():
                obs = core.reset(seeds, None, ~with_state)
        else:
            obs = core.reset(seeds, None, None)
        self.reset_infos = [{"voltage": 0.0, "time": 0.0} for _ in range(n)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions, self._actions = self._actions, None
        volts = np.asarray(actions, dtype=np.float64)
        if self.normalize_actions:
            volts = volts * self._action_scale
        obs, reward, terminated, truncated, voltage, time, final_obs, final_voltage, final_time = self.venv.core.step(
            volts
        )
        dones = terminated | truncated
        infos = [
            {"voltage": v, "time": t, "TimeLimit.truncated": False} for v, t in zip(voltage.tolist(), time.tolist())
        ]
        for i in np.flatnonzero(dones).tolist():
            info = infos[i]
            info["voltage"], info["time"] = float(final_voltage[i]), float(final_time[i])
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            info["terminal_observation"] = final_obs[i].copy()
            self.reset_infos[i] = {"voltage": 0.0, "time": 0.0}
        exits = self.venv.core.out_of_domain() if self._surrogate else None
        for i, why in exits or ():
            infos[i]["out_of_domain"] = why
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Frames of the sub-envs in ``render_envs`` (the first only, by default: SB3 tiles what
        it gets, and a thousand frames a step would dwarf the step)."""
        if self.venv.render_mode is None:
            return []
        indices = (0,) if self.venv.render_envs is None else self.venv.render_envs
        draw = self.venv._drawer()
        return [draw(i) for i in indices]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        targets = list(self._get_indices(indices))
        if attr_name == "params":
            table = self.venv.params
            return [{k: float(v[i]) for k, v in table.items()} for i in targets]
        value = getattr(self.venv, attr_name)
        return [value for _ in targets]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if sorted(self._get_indices(indices)) != list(range(self.num_envs)):
            raise ConfigError(
                "the sub-envs are one native batch: set attributes on all of them (indices=None)", "indices"
            )
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        raise NotImplementedError(
            f"env_method({method_name!r}): the sub-envs are one native batch, not separate env objects; "
            "use get_attr, or the vector env itself (.venv)"
        )

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        out = list(super()._get_indices(indices))
        bad = [i for i in out if not 0 <= i < self.num_envs]
        if bad:
            raise IndexError(f"sub-env index {bad[0]} out of range for num_envs={self.num_envs}")
        return out


__all__ = ["ServoPendulumSB3VecEnv"]
