"""``ServoPendulum-v0`` as a native vector env: n sub-envs stepped in one Rust call."""

from __future__ import annotations

import operator
import secrets
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from servo_pendulum import _native
from servo_pendulum.errors import DataError

from . import design, rendering
from .design import ParameterError
from .servo_pendulum import ServoPendulumEnv

_NAMES: tuple[str, ...] = tuple(p[0] for p in _native.param_info())
_MODES = {
    AutoresetMode.NEXT_STEP: "next_step",
    AutoresetMode.SAME_STEP: "same_step",
    AutoresetMode.DISABLED: "disabled",
}
_U64 = 2**64


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    aliases = {"next_step": "NextStep", "same_step": "SameStep", "disabled": "Disabled"}
    try:
        return AutoresetMode(aliases.get(str(mode).lower(), mode))
    except ValueError:
        raise ValueError(
            f"autoreset_mode must be an AutoresetMode or one of {sorted(aliases)}, got {mode!r}"
        ) from None


def _per_env(name: str, value: Any, n: int) -> np.ndarray:
    """A scalar or a length-n array of one parameter, as float64 (n,)."""
    a = np.asarray(value, dtype=np.float64) if not isinstance(value, str) else None
    if a is None or a.ndim > 1 or (a.ndim == 1 and a.shape[0] != n):
        shape = None if a is None else a.shape
        raise ParameterError(
            f"parameter `{name}` must be a number or an array of length num_envs={n}, got {value!r}"
            + ("" if shape is None else f" (shape {shape})"),
            name,
        )
    return np.broadcast_to(a, (n,))


def _randomize_entries(randomize: Mapping[str, Any] | None) -> list[tuple[str, str, float, float]]:
    entries = []
    for name, spec in (randomize or {}).items():
        if isinstance(spec, (int, float, np.floating, np.integer)) and not isinstance(spec, bool):
            entries.append((str(name), "relative", float(spec), 0.0))
            continue
        try:
            lo, hi = (float(v) for v in spec)
        except (TypeError, ValueError):
            raise ParameterError(
                f"randomize[`{name}`] must be a range (lo, hi) in the parameter's unit or a relative "
                f"spread such as 0.1 (+-10 %), got {spec!r}",
                str(name),
            ) from None
        entries.append((str(name), "range", lo, hi))
    return entries


class ServoPendulumVectorEnv(VectorEnv):
    r"""
    ``num_envs`` ServoPendulum-v0 environments stepped together in Rust.

    Every sub-env is exactly :class:`ServoPendulumEnv` in a ``TimeLimit`` (same dynamics,
    saturation, optional LSVF, termination, rewards, starting box; see its docstring), and sub-env
    ``i`` reset with ``seed`` repeats, bit for bit, a single env made with ``portable_trig=True``
    and reset with ``seed + i`` given the same actions, autoresets included (a default single env,
    with ``libm``'s sine and cosine, to about 1e-16): ``gym.make_vec(..., vectorization_mode="sync",
    portable_trig=True)`` and this class return the same arrays. One ``step`` runs all sub-envs in one native call with
    the GIL released, four to sixteen sub-envs per instruction (AVX, AVX-512), and on every core
    from 16,384 sub-envs up (`servo_vector::PARALLEL_MIN_ENVS`, measured).

    ## Creating it

    ```python
    import gymnasium as gym
    import servo_pendulum.envs
    envs = gym.make_vec("ServoPendulum-v0", num_envs=1024, vectorization_mode="vector_entry_point")
    envs = gym.make_vec("ServoPendulum-v0", num_envs=8, M=np.linspace(0.8, 1.4, 8),
                        randomize={"Bm": (0.03, 0.08), "Ki": 0.1}, controller="lsvf")
    ```

    ``make_vec`` passes its keyword arguments and the registered ``max_episode_steps`` (1000)
    here; there is no ``TimeLimit`` wrapper in this mode, the class truncates itself.

    ## Spaces

    ``single_action_space`` is the single env's ``Box(-max_voltage, max_voltage, (1,), float32)``,
    ``action_space`` its batch ``(num_envs, 1)``; actions of shape ``(num_envs,)`` are accepted
    too. ``single_observation_space`` is the single env's; observations are float32
    ``(num_envs, 4)``, fresh arrays on every call (the exact float64 states are ``states``).

    ## Arguments

    Everything :class:`ServoPendulumEnv` takes, and:

    | Argument            | Default      | Meaning                                                      |
    |---------------------|--------------|--------------------------------------------------------------|
    | `num_envs`          | 1            | number of sub-envs                                           |
    | any parameter       | preset's     | a number, or an array of `num_envs` values (one per sub-env) |
    | `randomize`         | `None`       | `{name: (lo, hi)}` (uniform, in the parameter's unit) or `{name: s}` (uniform within +-s relative to each sub-env's value), redrawn at every reset of each sub-env |
    | `max_episode_steps` | 1000         | truncation; `None`: never                                    |
    | `autoreset_mode`    | `NEXT_STEP`  | `AutoresetMode.NEXT_STEP`, `SAME_STEP` or `DISABLED` (or `"next_step"`, ...) |
    | `render_envs`       | `(0,)`       | sub-envs `render()` draws (an index or a sequence)           |
    | `threads`           | 0            | worker threads for large batches (0: one per core)           |

    ``max_voltage``, ``x_limit``, ``theta_limit``, ``dt``, ``substeps``, ``reward`` and the
    controller are shared by all sub-envs (they define the spaces). With ``controller="lsvf"`` and
    no ``lsvf_gain``, each sub-env gets the pole-placement gain of its own parameters as
    constructed (the controller does not follow randomisation: it is designed on the nominal
    plant). ``lsvf_gain`` may be one gain (4,) or one per sub-env (num_envs, 4).

    ## Seeding and randomisation

    ``reset(seed=s)`` reseeds sub-env ``i`` with ``s + i`` (a list of ints or Nones seeds each
    sub-env, ``None`` continues every stream); a sub-env draws its starts from NumPy's
    ``PCG64(SeedSequence(s + i))``, as the single env does, and its randomised parameters from a
    separate ``ChaCha8`` seeded with ``s + i``, so randomisation never moves the starts. Draws are
    one uniform per randomised parameter, in the table order of ``PARAMETERS``, at every reset
    (explicit or automatic). Ranges are checked against each parameter's bound when the env is
    built.

    ``options``: ``"state"``, one state (4,) for all sub-envs or one per sub-env (num_envs, 4);
    ``"reset_mask"``, a bool array (num_envs,) to reset only some (Gymnasium's partial reset).

    ## Infos

    As Gymnasium's vector envs batch the single env's: ``{"voltage": (n,), "_voltage": mask,
    "time": (n,), "_time": mask}``, 0 for a sub-env reset in that step. With ``SAME_STEP``, a
    step that ended some sub-envs adds ``"final_obs"`` (object array, the ended episodes' last
    observations), ``"final_info"`` (their voltage and time) and the masks ``"_final_obs"``,
    ``"_final_info"``; the returned observation of such a sub-env is already the new episode's.

    Bad input (wrong action shape, NaN, unknown or out-of-range parameter, wrong-length
    parameter array, bad randomisation) raises a ``ValueError`` naming it (``ParameterError`` for
    parameters) and changes nothing.

    ## Rendering

    ``render_mode="rgb_array"``: ``render()`` returns a tuple with one (400, 600, 3) uint8 frame
    per sub-env in ``render_envs``. Gymnasium's vector rendering wrappers expect one frame per
    sub-env: pass ``render_envs=range(num_envs)`` for those (fine for a few sub-envs).
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": ServoPendulumEnv.metadata["render_fps"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        *,
        max_episode_steps: int | None = 1000,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        randomize: Mapping[str, Any] | None = None,
        render_envs: int | Sequence[int] = (0,),
        threads: int = 0,
        preset: str = "paper",
        dt: float = 0.01,
        substeps: int = 2,
        max_voltage: float | None = None,
        x_limit: float | None = None,
        theta_limit: float = 0.21,
        controller: str | None = None,
        lsvf_gain: Sequence[float] | np.ndarray | None = None,
        lsvf_poles: Sequence[complex] | None = None,
        reward: str = "alive",
        **overrides: Any,
    ) -> None:
        n, max_episode_steps, mode, indices = self._check_common(
            num_envs, render_mode, max_episode_steps, autoreset_mode, render_envs, controller, lsvf_gain, lsvf_poles
        )

        # Parameters: the preset with the scalar overrides (validated by name), then the arrays.
        scalars = {k: v for k, v in overrides.items() if np.ndim(v) == 0}
        base = design.resolve_params(preset, **scalars)  # unknown preset / name / bad scalar: named
        defaults = design.PRESETS[preset]
        unknown = [k for k in overrides if k not in _NAMES]
        if unknown:
            raise ParameterError(f"unknown parameter `{unknown[0]}`; known parameters: {', '.join(_NAMES)}", unknown[0])
        table = np.empty((n, len(_NAMES)), dtype=np.float64)
        for j, name in enumerate(_NAMES):
            table[:, j] = _per_env(name, overrides.get(name, base[name]), n)

        self.preset = preset
        self.max_voltage = float(defaults.max_voltage if max_voltage is None else max_voltage)
        self.x_limit = float(defaults.x_limit if x_limit is None else x_limit)
        self.theta_limit = float(theta_limit)
        self.controller = controller
        gains = None
        if controller == "lsvf":
            gains = self._gains(table, lsvf_gain, lsvf_poles, n)
        self._core = _native.VectorCore(
            table,
            float(dt),
            int(substeps),
            self.max_voltage,
            self.x_limit,
            self.theta_limit,
            gains,
            reward,
            max_episode_steps,
            _MODES[mode],
            _randomize_entries(randomize),
            # Unseeded runs differ, as Gymnasium's do; `reset(seed=...)` reseeds everything.
            secrets.randbits(62),
            operator.index(threads),
        )
        self.lsvf_gain = None if gains is None else gains.copy()
        self._finish_init(n, max_episode_steps, mode, render_mode, indices)

    def _check_common(
        self, num_envs, render_mode, max_episode_steps, autoreset_mode, render_envs, controller, lsvf_gain, lsvf_poles
    ):
        """The arguments every native vector env checks alike; returns them normalised."""
        n = operator.index(num_envs)
        if n < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if max_episode_steps is not None:
            max_episode_steps = operator.index(max_episode_steps)
            if max_episode_steps < 1:
                raise ValueError(f"max_episode_steps must be at least 1 or None, got {max_episode_steps}")
        design.check_controller(controller, lsvf_gain, lsvf_poles)
        mode = _autoreset_mode(autoreset_mode)
        indices = (render_envs,) if isinstance(render_envs, (int, np.integer)) else tuple(render_envs)
        if not all(0 <= operator.index(i) < n for i in indices):
            raise ValueError(f"render_envs must be sub-env indices in [0, {n}), got {render_envs!r}")
        return n, max_episode_steps, mode, indices

    def _finish_init(self, n, max_episode_steps, mode, render_mode, indices) -> None:
        """Attributes and spaces, once ``_core`` and the limits are set."""
        self.num_envs = n
        self.max_episode_steps = max_episode_steps
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.render_mode = render_mode
        self.render_envs = tuple(int(i) for i in indices)
        self._everyone = np.ones(n, np.bool_)  # copied into each step's info masks (cheaper than np.ones)
        self.single_action_space = spaces.Box(-self.max_voltage, self.max_voltage, (1,), np.float32)
        self.action_space = batch_space(self.single_action_space, n)
        big = float(np.finfo(np.float32).max)
        high = np.minimum(np.array([2 * self.x_limit, big, 2 * self.theta_limit, big]), big).astype(np.float32)
        self.single_observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, n)

    @staticmethod
    def _gains(table: np.ndarray, lsvf_gain, lsvf_poles, n: int) -> np.ndarray:
        if lsvf_gain is not None:
            g = np.asarray(lsvf_gain, dtype=np.float64)
            if g.shape == (4,):
                g = np.broadcast_to(g, (n, 4))
            if g.shape != (n, 4) or not np.all(np.isfinite(g)):
                raise ValueError(f"lsvf_gain must be 4 finite numbers or an array ({n}, 4), got {lsvf_gain!r}")
            return np.ascontiguousarray(g)
        poles = [complex(p) for p in (lsvf_poles or design.DEFAULT_POLES)]
        unique, inverse = np.unique(table, axis=0, return_inverse=True)
        designed = np.array([_native.place_poles(dict(zip(_NAMES, row)), poles) for row in unique])
        return np.ascontiguousarray(designed[inverse.reshape(-1)])

    # Gymnasium API ---------------------------------------------------------------------------

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        seeds = self._seeds(seed)
        super().reset(seed=seeds[0] if seeds is not None and isinstance(seed, (int, np.integer)) else None)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is not None:
            if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
                raise DataError(f'options["reset_mask"] must be a bool numpy array of shape ({n},), got {mask!r}', "reset_mask")
            if not mask.any():
                raise DataError('options["reset_mask"] must select at least one sub-env', "reset_mask")
        states = None
        if "state" in options:
            states = np.asarray(options["state"], dtype=np.float64)
            if states.shape == (4,):
                states = np.broadcast_to(states, (n, 4))
            if states.shape != (n, 4):
                raise DataError(
                    f'options["state"] must be one state (4,) or one per sub-env ({n}, 4) '
                    f"[x m, x_dot m/s, theta rad, theta_dot rad/s], got shape {states.shape}",
                    "state",
                )
            states = np.ascontiguousarray(states)
        obs = self._core.reset(seeds, states, mask)
        selected = np.ones(n, np.bool_) if mask is None else mask.copy()
        info = {"voltage": np.zeros(n), "_voltage": selected, "time": np.zeros(n), "_time": selected.copy()}
        return obs, info

    def _seeds(self, seed) -> list[int | None] | None:
        n = self.num_envs
        if seed is None:
            return None
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seed = int(seed)
            if seed < 0 or seed + n - 1 >= _U64:
                raise ValueError(f"seed must be an integer in [0, 2**64 - num_envs], got {seed}")
            return [seed + i for i in range(n)]
        seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"seed must be an int, None, or a list of num_envs={n} ints or Nones, got {len(seeds)}")
        for s in seeds:
            if s is not None and not (isinstance(s, (int, np.integer)) and 0 <= int(s) < _U64):
                raise ValueError(f"each seed must be an integer in [0, 2**64) or None, got {s!r}")
        return [None if s is None else int(s) for s in seeds]

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, reward, terminated, truncated, voltage, time, final_obs, final_voltage, final_time = self._core.step(
            actions
        )
        n = self.num_envs
        info: dict[str, Any] = {}
        if final_obs is not None:
            done = terminated | truncated
            if done.any():
                ended = np.full(n, None, dtype=object)
                for i in np.flatnonzero(done):
                    ended[i] = final_obs[i].copy()
                info["final_obs"], info["_final_obs"] = ended, done
                info["final_info"] = {
                    "voltage": final_voltage,
                    "_voltage": done.copy(),
                    "time": final_time,
                    "_time": done.copy(),
                }
                info["_final_info"] = done.copy()
        everyone = self._everyone
        info["voltage"], info["_voltage"] = voltage, everyone.copy()
        info["time"], info["_time"] = time, everyone.copy()
        return obs, reward, terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            gym.logger.warn('render() called without a render_mode; pass render_mode="rgb_array".')
            return None
        states, volts = self._core.states, self._core.last_voltages
        lengths = self._core.params[:, _NAMES.index("l")]
        return tuple(
            rendering.draw(states[i], self.x_limit, float(lengths[i]), float(volts[i]), self.max_voltage)
            for i in self.render_envs
        )

    # Extras -----------------------------------------------------------------------------------

    @property
    def core(self) -> _native.VectorCore:
        """The native batch (``servo_pendulum._native.VectorCore``), for adapters."""
        return self._core

    @property
    def states(self) -> np.ndarray:
        """The exact states (num_envs, 4) ``[x m, x_dot m/s, theta rad, theta_dot rad/s]`` (float64, a copy)."""
        return self._core.states

    @property
    def params(self) -> dict[str, np.ndarray]:
        """Each parameter's value per sub-env (num_envs,), randomised ones as last drawn (copies)."""
        table = self._core.params
        return {name: table[:, j].copy() for j, name in enumerate(_NAMES)}

    @property
    def nominal_params(self) -> dict[str, np.ndarray]:
        """Each parameter per sub-env as constructed: what randomisation draws around."""
        table = self._core.nominal_params
        return {name: table[:, j].copy() for j, name in enumerate(_NAMES)}

    @property
    def randomize(self) -> dict[str, tuple[float, float] | float]:
        """The randomisation in force: ``{name: (lo, hi)}`` or ``{name: relative spread}``."""
        return {name: (a, b) if kind == "range" else a for name, kind, a, b in self._core.randomize}

    @property
    def dt(self) -> float:
        """Sample period [s]."""
        return self._core.dt


class ServoPendulumSurrogateVectorEnv(ServoPendulumVectorEnv):
    r"""
    ``num_envs`` ServoPendulumSurrogate-v0 environments stepped together in Rust: one trained
    NARX model, every sub-env its own episode of it.

    Sub-env ``i`` reset with ``seed`` repeats, bit for bit, a single
    :class:`~servo_pendulum.envs.ServoPendulumSurrogateEnv` made with ``portable_trig=True`` and
    reset with ``seed + i`` given the same actions, autoresets and domain exits included (a
    default single env, with ``libm``'s ``tanh``, to about 1e-16). One step runs ``servo-narx``'s
    batch kernel, 16 sub-envs per block in SIMD lanes with the portable ``tanh``. Everything :class:`ServoPendulumVectorEnv` says about spaces, seeding, ``options``
    (``"state"``, ``"reset_mask"``), autoreset modes, infos and rendering holds, except:

    - Arguments are the single surrogate env's (``model`` required; ``preset``, ``dt``,
      ``max_voltage``, ``x_limit``, ``theta_limit``, ``controller``, ``lsvf_gain`` (4,),
      ``lsvf_poles``, ``reward``, ``domain_margin``) plus ``num_envs``, ``max_episode_steps``,
      ``autoreset_mode``, ``render_envs``, ``threads``. A learned model has no physical
      parameters: per-sub-env parameters and ``randomize`` do not apply (``TypeError``).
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
    """

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        *,
        model,
        max_episode_steps: int | None = 1000,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_envs: int | Sequence[int] = (0,),
        threads: int = 0,
        preset: str | None = None,
        dt: float | None = None,
        max_voltage: float | None = None,
        x_limit: float | None = None,
        theta_limit: float = 0.21,
        controller: str | None = None,
        lsvf_gain: Sequence[float] | np.ndarray | None = None,
        lsvf_poles: Sequence[complex] | None = None,
        reward: str = "alive",
        domain_margin: float = 0.1,
        **unexpected: Any,
    ) -> None:
        from .surrogate import resolve

        if "randomize" in unexpected:
            raise TypeError("randomize does not apply to a learned model: it has no physical parameters")
        self.model, preset, overrides, dt = resolve(model, preset, dt, unexpected)
        n, max_episode_steps, mode, indices = self._check_common(
            num_envs, render_mode, max_episode_steps, autoreset_mode, render_envs, controller, lsvf_gain, lsvf_poles
        )
        defaults = design.PRESETS[preset]
        params = design.resolve_params(preset, **overrides)
        self.preset = preset
        self.max_voltage = float(defaults.max_voltage if max_voltage is None else max_voltage)
        self.x_limit = float(defaults.x_limit if x_limit is None else x_limit)
        self.theta_limit = float(theta_limit)
        self.controller = controller
        gain = None
        if controller == "lsvf":
            gain = self._gains(np.array([[params[k] for k in _NAMES]]), lsvf_gain, lsvf_poles, 1)[0]
        self.domain_margin = float(domain_margin)
        self._core = _native.VectorCore.surrogate(
            self.model._net, n, dt, self.max_voltage, self.x_limit, self.theta_limit,
            None if gain is None else [float(k) for k in gain], reward, max_episode_steps, _MODES[mode],
            secrets.randbits(62), operator.index(threads), self.domain_margin,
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

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            gym.logger.warn('render() called without a render_mode; pass render_mode="rgb_array".')
            return None
        states, volts = self._core.states, self._core.last_voltages
        return tuple(
            rendering.draw(states[i, :4], self.x_limit, self._pole_length, float(volts[i]), self.max_voltage)
            for i in self.render_envs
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


__all__ = ["ServoPendulumSurrogateVectorEnv", "ServoPendulumVectorEnv"]
