"""``ServoPendulumSurrogate-v0``: the servo pendulum with a trained NARX model in place of the plant."""

from __future__ import annotations

import os
import warnings
from typing import Any

import numpy as np

from servo_pendulum import _native, limits
from servo_pendulum.errors import ConfigError, DataError

from . import design, keywords
from .servo_pendulum import PendulumEnvBase

#: The default starting box of both envs: each state uniform in [-START_HALF_WIDTH, START_HALF_WIDTH]
#: (drawn in Rust; `servo_env::START_HALF_WIDTH`).
START_HALF_WIDTH: float = _native.START_HALF_WIDTH


def _load_model(model):
    """A :class:`~servo_pendulum.identify.NarxModel` or
    :class:`~servo_pendulum.identify.NarxEnsemble` from one or a path to one."""
    from servo_pendulum.identify import NarxEnsemble, NarxModel, load_model

    if isinstance(model, (NarxModel, NarxEnsemble)):
        return model
    if isinstance(model, (str, os.PathLike)):
        return load_model(model)  # FileNotFoundError / ModelFormatError name the file
    raise TypeError(
        f"model must be a NarxModel or the path of a saved one (.npz), or a NarxEnsemble; got {type(model).__name__}"
    )


def _dataset_record(model) -> dict[str, Any]:
    """The training data's record (preset, overrides, dt) of a model, or of an ensemble's first member."""
    record = model.provenance.get("dataset")
    if record is None and hasattr(model, "members"):
        record = model.members[0].provenance.get("dataset")
    return dict(record or {})


def uncertainty_limit(model, given) -> float:
    """The disagreement that truncates an episode: ``given``, or by default
    :data:`~servo_pendulum.envs.keywords.UNCERTAINTY_FACTOR` times the largest one-step
    disagreement the ensemble recorded on its training data (infinite when it recorded none, and
    for a single model, which has no disagreement)."""
    if given is not None:
        return limits.real("uncertainty_limit", given)
    record = model.provenance.get("disagreement") if hasattr(model, "members") else None
    if not isinstance(record, dict) or not isinstance(record.get("max"), (int, float)):
        return float("inf")
    return keywords.UNCERTAINTY_FACTOR * float(record["max"])


def networks(model) -> Any:
    """What the native core steps: a model's network, or the list of an ensemble's."""
    return [m._net for m in model.members] if hasattr(model, "members") else model._net


def resolve(model, preset: str | None, dt: float | None, unexpected: dict[str, Any]):
    """``(model, preset, overrides, dt)`` for a surrogate env from its arguments: the model loaded,
    the preset and parameter overrides of its training data (for the limits, the LSVF gain and
    the drawing), and its sample period [s]. Names what does not fit."""
    if unexpected:
        raise TypeError(
            f"ServoPendulumSurrogate-v0 takes no physical parameters or substeps ({', '.join(sorted(unexpected))}): "
            "its dynamics are the model's; retrain the model on data of the rig you want"
        )
    model = _load_model(model)
    trained_on = _dataset_record(model)
    if preset is None:
        preset = str(trained_on.get("preset", "paper"))
    same_rig = preset == trained_on.get("preset")
    overrides = {k: float(v) for k, v in trained_on.get("overrides", {}).items()} if same_rig else {}
    model_dt = trained_on.get("dt")
    if dt is None:
        dt = keywords.ENV_DEFAULTS.dt if model_dt is None else float(model_dt)
    elif not (limits.real("dt", dt, positive=True, unit="s") < float("inf")):
        raise ConfigError(f"dt (s) must be finite, got {dt}", "dt")
    elif model_dt is not None and not np.isclose(float(dt), float(model_dt), rtol=1e-12, atol=0.0):
        raise ConfigError(
            f"dt = {dt} s, but the model was trained on data sampled every {model_dt} s: a NARX model steps at "
            "its training sample period",
            "dt",
        )
    return model, preset, overrides, float(dt)


class ServoPendulumSurrogateEnv(PendulumEnvBase):
    r"""
    ## Description

    `ServoPendulum-v0` with its plant replaced by a learned model: a NARX network trained on
    closed-loop data of the plant (`servo-pendulum train` writes one to `DIR/model.npz`), run in
    free run (its own predictions fed back through its tapped delay lines) and stepped in Rust.
    Everything around the dynamics is the true env's, through the same native rules: the
    amplifier's saturation, the optional LSVF inner loop, termination, rewards, the spaces and
    `info`. An RL script swaps one env for the other by changing the id and naming a model.

    ## Action Space

    `Box(-max_voltage, max_voltage, (1,), float32)`: the armature voltage [V], as in
    `ServoPendulum-v0` (with ``controller="lsvf"`` an excitation added to `-K s`).

    ## Observation Space

    `ndarray` of shape `(4,)`, float32: `[x m, x_dot m/s, theta rad, theta_dot rad/s]`, as in
    `ServoPendulum-v0` (the exact float64 prediction is `env.unwrapped.state`).

    ## Rewards

    As `ServoPendulum-v0` (``reward="alive"`` or ``"quadratic"``); a step refused for leaving
    the model's domain earns 0.

    ## Starting State

    As `ServoPendulum-v0`: each state uniform in [-0.05, 0.05], or exactly
    `options={"state": [x, x_dot, theta, theta_dot]}`. A model with lags above 1 also needs the
    past: its delay lines are filled with the states extrapolated back at the start's velocities
    (`x(k-j) = x(k) - j dt x_dot(k)`, the same for `theta`, velocities held), which keeps positions
    and velocities consistent as they are in every training sample (repeating the start instead
    would feed the network `x(k) - x(k-1) = 0` at non-zero speed, a direction of regressor space it
    never saw), and the past voltages are what the LSVF would have applied there (0 without
    it). To start from recorded data instead,
    `options={"history": {"y": states (n, 4), "u": voltages (n - 1,)}}` with `n` =
    `env.unwrapped.history_len` (the model's largest lag), oldest first and the current state last,
    `u[i]` the voltage [V] applied between `y[i]` and `y[i + 1]`. A start outside the model's domain
    is a `ValueError` (the episode unchanged).

    ## Episode End

    1. Termination: `|x| > x_limit` or `|theta| > theta_limit`, as in `ServoPendulum-v0`.
    2. Truncation: 1000 steps (`TimeLimit`), or **the model leaving its domain**: the applied
       voltage or a predicted state outside the training data's range widened by `domain_margin`
       times its span on each side, or a prediction that is not finite. A network extrapolates
       badly, so the step is refused (the returned observation is the last state inside the domain,
       time unchanged, reward 0), `truncated` is True and `info["out_of_domain"]` says which value
       left and where the bounds are. It is a truncation, not a termination: the episode was cut
       because the model stops being trustworthy, not because the pendulum fell.
    3. Truncation, for an ensemble model (a `NarxEnsemble`, as `identify.fit` returns, or
       `identify.fit_rig(members=...)`): **the members disagree** by more than
       `uncertainty_limit`. Every step all members predict the next state from the same delay
       lines and the state moves on to their mean (which every member's lines then hold, so the
       members never drift apart); `info["uncertainty"]` is their spread on that step, the
       largest over the four states of the members' standard deviation divided by that state's
       training span (0.01: the members disagree by 1 % of the range the data covered). Inside
       the data members agree; where they extrapolate they part, the way model-based RL keeps a
       policy from exploiting model error (MOPO's and MBPO's one-step ensemble disagreement). A step
       above the limit happens, `truncated` is True and `info["too_uncertain"]` says by how much.
       The default limit is twice the largest disagreement the members showed on their own
       training data (`provenance["disagreement"]`, which `identify.fit` and
       `identify.fit_rig(members=...)` record; no limit for an ensemble without that record).
       Measured on the IP02 rig's ensemble (docs/rig.md, "The ensemble's uncertainty"): held-out
       records inside the training range and exploration of up to 10 V stay under it; 24 V white
       exploration crosses it.

    ## Arguments

    ```python
    import gymnasium as gym
    import servo_pendulum.envs
    env = gym.make("ServoPendulumSurrogate-v0", model="runs/train/model.npz", controller="lsvf")
    ```

    | Argument        | Default              | Meaning                                               |
    |-----------------|----------------------|-------------------------------------------------------|
    <keywords>
    | `render_mode`   | `None`               | `"rgb_array"` or `"human"`, as `ServoPendulum-v0`     |

    Physical parameters (`Bm=...`) are a `TypeError`: the dynamics are the model's. A model that
    cannot stand in for the pendulum (not 1 voltage input and 4 state outputs, inconsistent lags
    or weights, a missing or corrupt file) is an error at construction, naming the problem; so is
    a model whose domain does not hold the starting box (the default starts would fail).

    ## Version History

    * v0: initial release.
    """

    _core: _native.SurrogateCore

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        kw, unexpected = keywords.take(keywords.SURROGATE, kwargs, "ServoPendulumSurrogate-v0")
        self.model, kw.preset, overrides, dt = resolve(kw.model, kw.preset, kw.dt, unexpected)
        gain = self._configure(render_mode, kw, overrides)
        self._pole_length = float(design.resolve_params(kw.preset, **overrides)["l"])
        self.domain_margin = limits.real("domain_margin", kw.domain_margin)
        config = keywords.env_config(self, dt, kw.reward, gain=gain)
        self.uncertainty_limit = uncertainty_limit(self.model, kw.uncertainty_limit)
        self._core = _native.SurrogateCore(
            networks(self.model), config, self.domain_margin, bool(kw.portable_math), self.uncertainty_limit
        )
        if self.max_voltage > self.domain["voltage_high"] or -self.max_voltage < self.domain["voltage_low"]:
            warnings.warn(
                f"max_voltage {self.max_voltage:g} V exceeds the model's voltage domain "
                f"[{self.domain['voltage_low']:.4g}, {self.domain['voltage_high']:.4g}] V: steps at larger "
                "voltages end the episode out of domain",
                stacklevel=2,
            )

    # Gymnasium API ---------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # No options (every autoreset): straight to the core, as ServoPendulum-v0 does.
        given = {} if options is None else keywords.reset_options(options)
        if "history" in given:
            if "state" in given:
                raise DataError('give options["state"] or options["history"], not both', "history")
            obs = self._reset_history(given["history"])
        else:
            obs = self._reset_core(options)
        self._after_reset()
        return obs, {"voltage": 0.0, "time": 0.0}

    def _reset_history(self, history) -> np.ndarray:
        n = self.history_len
        if not isinstance(history, dict) or set(history) != {"y", "u"}:
            raise DataError(
                f'options["history"] must be a dict {{"y": states ({n}, 4), "u": voltages ({n - 1},)}}, got {history!r}',
                "history",
            )
        y = np.ascontiguousarray(limits.real_array("y", history["y"]))
        u = np.ascontiguousarray(limits.real_array("u", history["u"])).reshape(-1)
        if y.shape != (n, 4):
            raise DataError(
                f'options["history"]["y"] must have shape ({n}, 4) (this model\'s largest lag), got {y.shape}', "y"
            )
        if u.shape != (n - 1,):
            raise DataError(f'options["history"]["u"] must hold {n - 1} voltage(s) [V], got shape {u.shape}', "u")
        return self._core.reset_history(y, u)

    # Extras -----------------------------------------------------------------------------------

    @property
    def domain(self) -> dict[str, Any]:
        """Where the model is trusted: ``state_low``/``state_high`` [m, m/s, rad, rad/s],
        ``voltage_low``/``voltage_high`` [V], ``margin``."""
        return self._core.domain

    @property
    def history_len(self) -> int:
        """States an ``options["history"]`` start needs (the model's largest lag, at least 1)."""
        return self._core.history_len


keywords.document(ServoPendulumSurrogateEnv, keywords.SURROGATE)
