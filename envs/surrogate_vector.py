"""``ServoPendulumSurrogate-v0`` as a native vector env: one trained NARX model, n sub-envs in one Rust call."""

from __future__ import annotations

import secrets
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from servo_pendulum import _native, limits
from servo_pendulum.errors import ConfigError

from . import design, keywords, rendering
from .vector import _MODES, _NAMES, ServoPendulumVectorEnv


class ServoPendulumSurrogateVectorEnv(ServoPendulumVectorEnv):
    r"""
    ``num_envs`` ServoPendulumSurrogate-v0 environments stepped together in Rust: one trained
    NARX model, every sub-env its own episode of it.

    Sub-env ``i`` reset with ``seed`` repeats, bit for bit, a default single
    :class:`~servo_pendulum.envs.ServoPendulumSurrogateEnv` (``portable_math=True``) reset with
    ``seed + i`` given the same actions, autoresets and domain exits included (one made with
    ``portable_math=False``, ``libm``'s ``tanh``, to 1e-12 over 300 steps, tested: the two
    ``tanh`` functions differ by at most 5.6e-16). One step runs ``servo-narx``'s
    batch kernel, 16 sub-envs per block in SIMD lanes with the portable ``tanh``. Everything :class:`ServoPendulumVectorEnv` says about spaces, seeding, ``options``
    (``"state"``, ``"reset_mask"``), autoreset modes, infos and rendering holds, except:

    - Arguments are the single surrogate env's (but ``portable_math``: the batch's ``tanh`` is
      always the portable one) plus ``num_envs`` and the vector keywords, in the table below. A
      learned model has no physical parameters: per-sub-env parameters and ``randomize`` do not
      apply (``TypeError``).
    - A step that leaves the model's domain truncates that sub-env (its state, time and reward
      as the single env leaves them: unchanged, unchanged, 0) and the step's info has
      ``"out_of_domain"`` (object array of reasons, ``None`` elsewhere) with its mask
      ``"_out_of_domain"`` (in ``info["final_info"]`` with ``SAME_STEP``, where the ending
      step's info goes).
    - An explicit ``options["state"]`` outside the model's domain is a ``ValueError`` (nothing
      changes).

    ```python
    envs = gym.make_vec("ServoPendulumSurrogate-v0", num_envs=64, vectorization_mode="vector_entry_point",
                        model="runs/train/model.npz", controller="lsvf")
    ```

    | Argument            | Default      | Meaning                                                      |
    |---------------------|--------------|--------------------------------------------------------------|
    | `num_envs`          | 1            | number of sub-envs                                           |
    <keywords>
    """

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **kwargs: Any) -> None:
        from .surrogate import resolve

        kw, unexpected = keywords.take(keywords.SURROGATE_VECTOR, kwargs, "ServoPendulumSurrogateVectorEnv")
        if "randomize" in unexpected:
            raise TypeError("randomize does not apply to a learned model: it has no physical parameters")
        self.model, preset, overrides, dt = resolve(kw.model, kw.preset, kw.dt, unexpected)
        if hasattr(self.model, "members"):
            raise ConfigError(
                f"the vector surrogate env steps one network, and this model is an ensemble of "
                f"{self.model.n_members}: pass one member (model.members[i]), or use "
                'gym.make("ServoPendulumSurrogate-v0", model=...), which steps ensembles and reports their disagreement',
                "model",
            )
        n, max_episode_steps, mode, indices = self._check_common(num_envs, render_mode, kw)
        params = design.resolve_params(preset, **overrides)
        self._limits(design.PRESETS[preset], kw)
        gain = None
        if kw.controller == "lsvf":
            gain = self._gains(np.array([[params[k] for k in _NAMES]]), kw.lsvf_gain, kw.lsvf_poles, 1)[0]
        self.domain_margin = limits.real("domain_margin", kw.domain_margin)
        config = keywords.env_config(self, dt, kw.reward, gain=gain)
        self._core = _native.VectorCore.surrogate(
            self.model._net,
            n,
            self.domain_margin,
            config,
            max_episode_steps,
            _MODES[mode],
            secrets.randbits(62),
            limits.threads(kw.threads),
        )
        self.lsvf_gain = None if gain is None else np.broadcast_to(gain, (n, 4)).copy()
        self._pole_length = float(params["l"])
        self._finish_init(n, max_episode_steps, mode, render_mode, indices)

    def step(self, actions):
        obs, reward, terminated, truncated, info = super().step(actions)
        exits = self._core.out_of_domain()
        if exits is not None:
            why = np.full(self.num_envs, None, dtype=object)  # as SyncVectorEnv batches a str info
            mask = np.zeros(self.num_envs, np.bool_)
            for i, message in exits:
                why[i], mask[i] = message, True
            # As SyncVectorEnv batches the single env's info: with SAME_STEP the ending step's
            # info is the final one.
            target = info["final_info"] if self.autoreset_mode is AutoresetMode.SAME_STEP else info
            target["out_of_domain"], target["_out_of_domain"] = why, mask
        return obs, reward, terminated, truncated, info

    @staticmethod
    def _single_env_metadata() -> dict[str, Any]:
        from .surrogate import ServoPendulumSurrogateEnv

        return ServoPendulumSurrogateEnv.metadata

    def _drawer(self):
        states, volts = self._core.states, self._core.last_voltages
        return lambda i: rendering.draw(
            states[i, :4], self.x_limit, self._pole_length, float(volts[i]), self.max_voltage
        )

    @property
    def states(self) -> np.ndarray:
        """The exact observed states (num_envs, 4) [m, m/s, rad, rad/s] (float64, a copy)."""
        return self._core.states[:, :4].copy()

    @property
    def delay_lines(self) -> np.ndarray:
        """Each sub-env's whole episode state (num_envs, state_len): observed state, then delay lines."""
        return self._core.states

    @property
    def params(self):
        raise AttributeError("a learned model has no physical parameters (see the model's provenance)")

    @property
    def nominal_params(self):
        raise AttributeError("a learned model has no physical parameters (see the model's provenance)")

    @property
    def randomize(self) -> dict:
        return {}


keywords.document(ServoPendulumSurrogateVectorEnv, keywords.SURROGATE_VECTOR)

__all__ = ["ServoPendulumSurrogateVectorEnv"]
