"""``ServoPendulum-v0``: a cart-pendulum balanced by a DC servomotor, the action its voltage."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from servo_pendulum import _native, limits
from servo_pendulum.errors import ConfigError, DataError
from servo_pendulum.rig import rig_config

from . import design, keywords, rendering


def _pyplot():
    """matplotlib.pyplot, imported only when a window is asked for."""
    try:
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise gym.error.DependencyNotInstalled(
            'render_mode="human" needs matplotlib: pip install "servo-pendulum[plot]"'
        ) from e
    return plt


class PendulumEnvBase(gym.Env):
    """What ``ServoPendulum-v0`` and ``ServoPendulumSurrogate-v0`` share: spaces, the LSVF option,
    starting states, rendering and pickling. Subclasses set ``self._core`` (a native core with
    ``state``, ``dt``, ``reset`` and ``step``) and ``self._pole_length`` [m] (for the drawing)."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    _core: _native.EnvCore | _native.SurrogateCore
    _pole_length: float
    _figure: Any  # render_mode="human"'s matplotlib Figure; None until it opens

    def _configure(self, render_mode: str | None, kw: Any, overrides: dict[str, float]) -> list[float] | None:
        """Check the shared arguments (``kw``: the keywords :func:`keywords.take` returned), set
        the limits and spaces; returns the LSVF gain (or None)."""
        preset, max_voltage, x_limit, controller = kw.preset, kw.max_voltage, kw.x_limit, kw.controller
        lsvf_gain, lsvf_poles = kw.lsvf_gain, kw.lsvf_poles
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}",
                "render_mode",
            )
        design.check_controller(controller, lsvf_gain, lsvf_poles)
        design.resolve_params(preset, **overrides)  # names a bad preset or parameter
        defaults = design.PRESETS[preset]
        self.preset = preset
        # Checked here, before the spaces are built from them (Box raises a bare ValueError).
        self.max_voltage = limits.real(
            "max_voltage", defaults.max_voltage if max_voltage is None else max_voltage, positive=True, unit="V"
        )
        self.x_limit = limits.real("x_limit", defaults.x_limit if x_limit is None else x_limit, positive=True, unit="m")
        self.theta_limit = limits.real("theta_limit", kw.theta_limit, positive=True, unit="rad")
        limits.float32_bound("max_voltage", self.max_voltage, "V")

        gain: list[float] | None = None
        if controller == "lsvf":
            if lsvf_gain is None:
                k = design.lsvf_gain(preset, poles=lsvf_poles or design.DEFAULT_POLES, **overrides)
            else:
                k = np.asarray(lsvf_gain, dtype=np.float64)
                if k.shape != (4,) or not np.all(np.isfinite(k)):
                    raise ConfigError(f"lsvf_gain must be 4 finite numbers, got {lsvf_gain!r}", "lsvf_gain")
            gain = [float(v) for v in k]
        self.controller = controller
        self.lsvf_gain = None if gain is None else np.array(gain)

        if not isinstance(kw.normalize_actions, (bool, np.bool_)):
            raise ConfigError(
                f"normalize_actions must be True or False, got {kw.normalize_actions!r}", "normalize_actions"
            )
        self.normalize_actions = bool(kw.normalize_actions)
        high_action = 1.0 if self.normalize_actions else self.max_voltage
        self.action_space = spaces.Box(-high_action, high_action, (1,), np.float32)
        # As CartPole: x and theta bounded by twice their limits (the terminating step may land
        # just past one), velocities by the largest float32.
        big = float(np.finfo(np.float32).max)
        high = np.array([2 * self.x_limit, big, 2 * self.theta_limit, big], dtype=np.float64)
        high = np.minimum(high, big).astype(np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        if render_mode == "human":
            _pyplot()  # fail now, with what to install, rather than at the first frame
        self.render_mode = render_mode
        self._last_voltage = 0.0
        self._figure = None
        return gain

    def _reset_core(self, options: dict[str, Any] | None) -> np.ndarray:
        """Reset the core at ``options["state"]`` (checked), or at a start drawn by the core's
        start generator from ``np_random``'s PCG64 outputs (so seeding and pickling stay
        Gymnasium's, and the draws are those of ``np_random.uniform(-0.05, 0.05, size=4)``)."""
        given = keywords.reset_options(options)
        if "state" in given:
            state = limits.real_array("state", given["state"])
            if state.shape != (4,) or not np.all(np.isfinite(state)):
                raise DataError(
                    f'options["state"] must be 4 finite numbers [x m, x_dot m/s, theta rad, theta_dot rad/s], got {given["state"]!r}',
                    "state",
                )
            if isinstance(self._core, _native.EnvCore) and self._core.rig is not None:
                # The rig's measurement noise from np_random, as the random start's is.
                return self._core.reset([float(v) for v in state], int(self.np_random.integers(2**63)))
            return self._core.reset([float(v) for v in state])
        bit_generator = self.np_random.bit_generator
        if not isinstance(bit_generator, np.random.PCG64):
            raise TypeError(
                f"np_random must use a PCG64 bit generator (Gymnasium's), got {type(bit_generator).__name__}"
            )
        # The generator's next raw outputs, turned into the start as Generator.uniform would: the
        # same draws as reading its state into the core and back (reset_random), at a third of the cost.
        return self._core.reset_draws(bit_generator.random_raw(self._core.start_draws))

    def _after_reset(self):
        self._last_voltage = 0.0
        if self.render_mode == "human":
            self.render()

    def step(self, action):
        if self.normalize_actions:
            action = limits.volts_from_unit("action", action, self.max_voltage)
        out = self._core.step(action)
        if self.render_mode is not None:  # the frame's voltage bar; nothing on the unrendered hot path
            self._last_voltage = out[4]["voltage"]
            if self.render_mode == "human":
                self.render()
        return out

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('render() called without a render_mode; pass render_mode="rgb_array" or "human".')
            return None
        frame = rendering.draw(self._core.state, self.x_limit, self._pole_length, self._last_voltage, self.max_voltage)
        if self.render_mode == "rgb_array":
            return frame
        return self._show(frame)

    def close(self):
        if self._figure is not None:
            _pyplot().close(self._figure)
            self._figure = None

    @property
    def state(self) -> np.ndarray:
        """The exact state ``[x m, x_dot m/s, theta rad, theta_dot rad/s]`` (float64, a copy)."""
        return self._core.state

    @property
    def dt(self) -> float:
        """Sample period [s]."""
        return self._core.dt

    def _show(self, frame: np.ndarray) -> None:
        plt = _pyplot()
        if self._figure is None:
            plt.ion()
            self._figure, ax = plt.subplots()
            ax.set_axis_off()
            self._image = ax.imshow(frame)
        else:
            self._image.set_data(frame)
        self._figure.canvas.draw_idle()
        plt.pause(1.0 / self.metadata["render_fps"])
        return None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_figure"] = None  # windows do not travel
        state.pop("_image", None)
        return state


class ServoPendulumEnv(PendulumEnvBase):
    r"""
    ## Description

    The servo-driven inverted pendulum of Sutradhar, Sengupta and Challa, "Identification of
    Servo-driven Inverted Pendulum System using Neural Network": a pendulum hinged on a cart that
    a DC servomotor drives along a track through a gear. Unlike CartPole, the action is not a force
    but the motor's armature voltage; the motor's back-EMF and rotor inertia (reflected through the
    gear, about 110 times the moving mass on the paper's rig) make the cart behave almost like a
    velocity source. The goal is to keep the pendulum upright and the cart on the track.

    The dynamics are the paper's nonlinear equations (4, 5, 11, 12), integrated in Rust with
    classic RK4 (``substeps`` per period) and the voltage held over each period (zero-order hold).

    ## Action Space

    `Box(-max_voltage, max_voltage, (1,), float32)`: the armature voltage [V]. The amplifier
    saturates, so out-of-range voltages are clipped. With ``controller="lsvf"`` the action is an
    excitation voltage added to the LSVF output ``-K s`` before the clipping (the paper's
    excitation point). A NaN, infinite or wrongly shaped action raises `ValueError` and leaves the
    state unchanged, as does one that is not a real number (a string, bytes, bool, complex, a
    masked array: `DataError`).

    ## Observation Space

    `ndarray` of shape `(4,)`, float32 (the exact float64 state is `env.unwrapped.state`):

    | Num | Observation           | Unit  | Termination  |
    |-----|-----------------------|-------|--------------|
    | 0   | Cart position `x`     | m     | +-x_limit    |
    | 1   | Cart velocity         | m/s   | -            |
    | 2   | Pole angle `theta`    | rad   | +-theta_limit|
    | 3   | Pole angular velocity | rad/s | -            |

    `theta` is measured from upright, positive leaning toward `+x`.

    With ``rig=`` (`servo_pendulum.rig`) the observation is what the rig's controller sees: the
    positions counted by the encoders (from their zero offset, with their noise) and the
    velocities estimated from them by the rig's filtered differentiator (0 at reset); the LSVF
    inner loop acts on it, the voltage reaches the plant after the rig's delay and deadband, and
    the cart and pivot have dry friction. `env.unwrapped.state` stays the true state, on which
    termination and the reward are judged.

    ## Rewards

    - ``reward="alive"`` (default): +1 for every step, the terminating one included.
    - ``reward="quadratic"``: `1 - cost` in [0, 1] with
      `cost = 0.25 (x/x_limit)^2 + 0.5 (theta/theta_limit)^2 + 0.25 (V/max_voltage)^2`,
      each ratio clipped to [-1, 1], `V` the applied voltage.

    ## Starting State

    Each state uniform in [-0.05, 0.05] (SI units) from `np_random`, or exactly
    `options={"state": [x, x_dot, theta, theta_dot]}`. On the paper preset at +-24 V every start
    within +-0.05 rad is recoverable in principle (MODEL.md: up to 0.079 rad).

    ## Episode End

    1. Termination: `|x| > x_limit` or `|theta| > theta_limit`; or a state that is no longer
       finite, with reward 0 and `info["non_finite"] = True` (configurations whose RK4 step
       would diverge are refused when the env is built).
    2. Truncation: 1000 steps (10 s at the default `dt`), by the `TimeLimit` wrapper of `gym.make`.

    ## Arguments

    ```python
    import gymnasium as gym
    import servo_pendulum.envs
    env = gym.make("ServoPendulum-v0", preset="paper", Bm=0.06, controller="lsvf")
    ```

    | Argument       | Default        | Meaning                                                      |
    |----------------|----------------|--------------------------------------------------------------|
    <keywords>
    | any parameter  | preset's value | `M`, `l`, `m`, `r`, `g`, `Bm`, `Ra`, `Ki`, `Kb`, `Jm`, `n`, `J`, `Bp`, `Beq` (see `PARAMETERS`) |
    | `render_mode`  | `None`         | `"rgb_array"` (headless) or `"human"` (needs matplotlib)     |

    `gym.make` registers this env with the passive env checker and the order enforcer off: the
    native core enforces reset-before-step itself, and the test suite runs both Gymnasium's and
    stable-baselines3's `check_env` on it. Pass `disable_env_checker=False` to turn the checker on.

    ## Version History

    * v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}
    _core: _native.EnvCore

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        kw, overrides = keywords.take(keywords.PLANT, kwargs, "ServoPendulum-v0")
        gain = self._configure(render_mode, kw, overrides)
        params = design.resolve_params(kw.preset, **overrides)
        config = keywords.env_config(self, kw.dt, kw.reward, gain=gain, substeps=kw.substeps)
        self._core = _native.EnvCore(params, config, bool(kw.portable_trig), rig_config(kw.rig))
        self._pole_length = float(params["l"])

    # Gymnasium API ---------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        obs = self._reset_core(options)
        self._after_reset()
        return obs, {"voltage": 0.0, "time": 0.0}

    # Extras -----------------------------------------------------------------------------------

    @property
    def params(self) -> dict[str, float]:
        """The physical parameters in use (a copy)."""
        return dict(self._core.params)


keywords.document(ServoPendulumEnv, keywords.PLANT)
