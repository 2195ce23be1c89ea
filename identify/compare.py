"""Surrogate against plant: ``ServoPendulumSurrogate-v0`` and ``ServoPendulum-v0`` rolled out side
by side from the same starts, under the same policy and the same excitation.

Episode ``i`` resets the true env with ``seed=seed + i``, which draws the start, and the surrogate
with ``options={"state": <that start>}``. At every step the policy's action (on each env's own
observation, closed loop) plus one value of a Gaussian excitation ``w`` [V] (std ``noise_std``,
one value per sample, seeded from ``seed`` and ``i``) goes to each env. With ``open_loop=True`` the
surrogate gets instead the voltages the true env applied (``info["voltage"]``, after the
amplifier's clipping): that replay tests the model alone, with no controller to hold it, and on
this unstable plant any model drifts away within a second or two (the default surrogate of
``servo-pendulum train`` parts by 0.01 rad after 1.5-2 s under the LSVF), hence a short default horizon.

Policies (:func:`make_policy`): ``"lsvf"`` (``V = -K obs + w``, ``K`` the pole-placement LSVF of
the model's training rig), ``"zero"`` (``V = w``), ``"random"`` (uniform over the action space,
the same draws for both envs, plus ``w``), or the path of a saved stable-baselines3 model
(deterministic actions; a ``[-1, 1]`` action box is scaled to volts).

Every policy is a :class:`servo_pendulum.policy.Policy` (observations to volts), the one
``rl eval`` uses too. The rollouts are in :mod:`.rollouts`, the numbers and reports in
:mod:`.comparison`. What is reported (:class:`Comparison`):

- per state, RMSE [m, m/s, rad, rad/s] and fit % (MATLAB ``compare``'s, :mod:`.metrics`) over
  the steps at which both episodes are alive, pooled over episodes;
- the parting horizon of each episode: the first step after which ``|theta error|`` exceeds
  ``tolerance`` [rad], or at which only one of the two episodes goes on (one ended, or the
  surrogate left its training domain); ``None`` ("never") if neither happens;
- per episode the return and length in each env and their differences (surrogate - true), and
  how each ended (``terminated``, ``truncated``, ``out_of_domain``, ``replay_ended`` for an
  open-loop surrogate that outlives the true episode, ``steps`` for an env without a time limit);
- the out-of-domain endings with their message, and each env's speed in steps per wall-clock
  second, timing its ``step`` calls only (each call is timed on its own, which adds about 0.1 us).

``report.json`` holds the same (format ``"servo-pendulum-compare"``, version
:data:`REPORT_VERSION`); numbers that are not finite (a diverged surrogate) are written as
``null``, as is a parting horizon of "never".
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from servo_pendulum import _native
from servo_pendulum.errors import ConfigError
from servo_pendulum.limits import whole
from servo_pendulum.policy import FunctionPolicy, LinearStateFeedback, Policy, as_policy, load_sb3

from .comparison import (
    BAND,
    PLOTTED_EPISODES,
    REPORT_FORMAT,
    REPORT_VERSION,
    STATE_NAMES,
    STATE_UNITS,
    TRUE_ID,
    Comparison,
)
from .narx import NarxModel
from .rollouts import EpisodeComparison, Rollout, parting_step, run_episode

POLICIES = ("lsvf", "zero", "random")
SURROGATE_ID = "ServoPendulumSurrogate-v0"
#: Default horizons [steps]: the env's time limit closed loop; open loop the unstable plant lets a
#: replayed model drift within a second or two, so a short window says more than a long one.
CLOSED_LOOP_STEPS = 1000
OPEN_LOOP_STEPS = 50
#: The paper's excitation [V] on its rig; other rigs get the same share of what their LSVF tolerates.
PAPER_NOISE_STD = 5.0

EnvFactory = Callable[[], Any]


# Policies -------------------------------------------------------------------------------------


class UniformRandom(FunctionPolicy):
    """``"random"``: no feedback; :func:`compare` adds seeded draws uniform over ``+-max_voltage`` [V],
    the same sequence for both envs, to the excitation."""

    uniform = True


def _zero(obs: np.ndarray) -> np.ndarray:
    return np.zeros(len(obs))


def lsvf_policy(gain: Sequence[float] | np.ndarray) -> LinearStateFeedback:
    """``V = -K obs``, ``K`` (4,) [V/m, V s/m, V/rad, V s/rad]."""
    return LinearStateFeedback(gain)


def sb3_policy(path: str | os.PathLike, max_voltage: float, *, trust_pickle: bool = False) -> Policy:
    """A saved stable-baselines3 model (PPO, SAC, TD3, A2C or DDPG, whichever loads it), acting
    deterministically; an action box of ``[-1, 1]`` is scaled to ``+-max_voltage`` [V]; the
    ``obs_normalization.npz`` of ``rl train`` beside it normalises the observations
    (:func:`servo_pendulum.policy.load_sb3`: nothing is unpickled unless ``trust_pickle``, which
    runs any code in the files)."""
    return load_sb3(path, max_voltage, name=str(path), trust_pickle=trust_pickle)


def check_policy(spec: str | Policy) -> None:
    """Raise ``ValueError`` unless ``spec`` names a policy :func:`make_policy` knows, is a policy or
    a callable, or is an existing file (without loading anything)."""
    if isinstance(spec, Policy) or callable(spec) or spec in POLICIES:
        return
    if Path(str(spec)).is_file() or Path(f"{spec}.zip").is_file():  # SB3 adds .zip when it is left off
        return
    raise ConfigError(
        f"unknown policy {str(spec)!r}: expected {', '.join(POLICIES)} or the path of a saved stable-baselines3 "
        "model (no such file)",
        "policy",
    )


def make_policy(
    spec: str | Policy,
    *,
    gain: Sequence[float] | np.ndarray | None = None,
    max_voltage: float = _native.EnvConfig().max_voltage,
    trust_pickle: bool = False,
) -> Policy:
    """A :class:`~servo_pendulum.policy.Policy` from its name: ``"lsvf"`` (needs ``gain``),
    ``"zero"``, ``"random"``, or the path of a saved stable-baselines3 model; a policy or a plain
    callable (observations (n, 4) -> volts (n,)) is taken as it is. Anything else raises ``ValueError``.
    ``trust_pickle``: see :func:`sb3_policy`."""
    check_policy(spec)
    if isinstance(spec, Policy) or callable(spec):
        return as_policy(spec)
    if spec == "lsvf":
        if gain is None:
            raise ConfigError('policy "lsvf" needs the gain', "gain")
        return lsvf_policy(gain)
    if spec == "zero":
        return FunctionPolicy(_zero, "zero", "zero (V = excitation only)")
    if spec == "random":
        return UniformRandom(_zero, "random", f"random: uniform in [-{max_voltage:g}, {max_voltage:g}] V")
    return sb3_policy(spec, max_voltage, trust_pickle=trust_pickle)


# Entry point ----------------------------------------------------------------------------------


def _load(model: str | os.PathLike | NarxModel) -> tuple[NarxModel, str]:
    if isinstance(model, NarxModel):
        return model, "(in memory)"
    path = Path(model)
    if not path.is_file():
        raise FileNotFoundError(f"model file {path} does not exist")
    return NarxModel.load(path), str(path)


def default_noise_std(preset: str) -> float:
    """The paper's 5 V on its rig, the same share of what the rig's LSVF tolerates elsewhere [V]."""
    from .collection import WIDE_NOISE_SCALE

    return PAPER_NOISE_STD * WIDE_NOISE_SCALE.get(preset, 1.0)


def compare(
    model: str | os.PathLike | NarxModel,
    *,
    policy: str | Policy = "lsvf",
    episodes: int = 10,
    steps: int | None = None,
    noise_std: float | None = None,
    seed: int = 0,
    open_loop: bool = False,
    tolerance: float = 0.01,
    true_env: EnvFactory | None = None,
    surrogate_env: EnvFactory | None = None,
    progress: bool = False,
    trust_pickle: bool = False,
) -> Comparison:
    """Roll out the surrogate of ``model`` and the true env side by side (module docstring).

    ``model``: a :class:`NarxModel` or the path of one; its training data's metadata
    (``provenance["dataset"]``) gives the true env's preset, parameter overrides,
    ``max_voltage`` [V], ``x_limit`` [m] and ``theta_limit`` [rad], which both envs get.
    ``policy``: ``"lsvf"``, ``"zero"``, ``"random"``, a stable-baselines3 model's path or a
    :class:`Policy`. ``episodes`` episodes of at most ``steps`` steps (default
    :data:`CLOSED_LOOP_STEPS`, :data:`OPEN_LOOP_STEPS` with ``open_loop``); ``noise_std`` [V]
    the excitation's std (default :func:`default_noise_std`: 5 V on the paper rig);
    ``seed`` (>= 0): episode ``i`` starts from the true env's reset with ``seed + i``, and the
    excitation and the random policy's draws are seeded from ``(seed, i)``; ``tolerance`` [rad]
    the theta error at which the two are said to part.

    ``true_env`` / ``surrogate_env``: factories (no arguments) returning the envs, instead of
    ``gym.make("ServoPendulum-v0", ...)`` and ``gym.make("ServoPendulumSurrogate-v0", model=model,
    ...)``; each is called once and its env used for every episode. ``progress``: a bar over the
    episodes on stderr. ``trust_pickle``: let a stable-baselines3 ``policy`` be unpickled (this
    runs any code in its files: only for files you trust; :func:`servo_pendulum.policy.load_sb3`).
    """
    if not whole(episodes) or episodes < 1:
        raise ConfigError(f"episodes must be a positive integer, got {episodes}", "episodes")
    steps = (OPEN_LOOP_STEPS if open_loop else CLOSED_LOOP_STEPS) if steps is None else steps
    if not whole(steps) or steps < 1:
        raise ConfigError(f"steps must be a positive integer, got {steps}", "steps")
    if not whole(seed) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed}", "seed")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ConfigError(f"tolerance must be a positive number of radians, got {tolerance}", "tolerance")
    check_policy(policy)
    net, model_name = _load(model)
    meta = net.provenance.get("dataset", {})
    preset = str(meta.get("preset", "paper"))
    overrides = {str(k): float(v) for k, v in dict(meta.get("overrides", {})).items()}
    noise_std = default_noise_std(preset) if noise_std is None else float(noise_std)
    if not (np.isfinite(noise_std) and noise_std >= 0):
        raise ConfigError(f"noise_std must be a finite non-negative number of volts, got {noise_std}", "noise_std")
    limits = {k: float(meta[k]) for k in ("max_voltage", "x_limit", "theta_limit") if k in meta}
    # The plant as it was sampled for the training data (the surrogate takes dt from the model).
    sampling = {k: kind(meta[k]) for k, kind in (("dt", float), ("substeps", int)) if k in meta}

    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401  (registers the envs)
    from servo_pendulum import control as design

    if true_env is None:

        def true_env():
            return gym.make(TRUE_ID, preset=preset, max_episode_steps=int(steps), **sampling, **limits, **overrides)

    if surrogate_env is None:
        if SURROGATE_ID not in gym.registry:
            raise ConfigError(
                f"{SURROGATE_ID} is not registered (importing servo_pendulum.envs registers it); "
                "from Python, pass surrogate_env=, a factory of the surrogate env",
                "surrogate_env",
            )

        def surrogate_env():
            return gym.make(SURROGATE_ID, model=net, preset=preset, max_episode_steps=int(steps), **limits)

    true, sur = true_env(), surrogate_env()
    try:
        max_voltage = float(np.asarray(true.action_space.high).reshape(-1)[0])
        gain = design.lsvf_gain(preset, design.DEFAULT_POLES, **overrides) if policy == "lsvf" else None
        pol = make_policy(policy, gain=gain, max_voltage=max_voltage, trust_pickle=trust_pickle)
        dt = float(getattr(true.unwrapped, "dt", 0.01))
        plant = true.unwrapped
        settings = {
            "model": model_name,
            "model_summary": _model_summary(net),
            "preset": preset,
            "overrides": overrides,
            "policy": pol.name,
            "policy_description": pol.description,
            "episodes": int(episodes),
            "steps": int(steps),
            "noise_std_V": noise_std,
            "seed": int(seed),
            "open_loop": bool(open_loop),
            "tolerance_rad": float(tolerance),
            "dt_s": dt,
            "max_voltage_V": max_voltage,
            "x_limit_m": float(getattr(plant, "x_limit", limits.get("x_limit", np.nan))),
            "theta_limit_rad": float(getattr(plant, "theta_limit", limits.get("theta_limit", np.nan))),
            "true_id": _env_id(true, TRUE_ID),
            "surrogate_id": _env_id(sur, SURROGATE_ID),
        }
        from tqdm.auto import tqdm

        start = time.perf_counter()
        results = []
        bar = tqdm(
            range(int(episodes)),
            desc="compare",
            unit="episode",
            file=sys.stderr,
            disable=not progress,
            dynamic_ncols=True,
        )
        for i in bar:
            rng = np.random.default_rng([int(seed), i])
            w = rng.normal(0.0, noise_std, int(steps)) if noise_std > 0 else np.zeros(int(steps))
            uniform = (
                np.random.default_rng([int(seed), i, 1]).uniform(-max_voltage, max_voltage, int(steps))
                if getattr(pol, "uniform", False)
                else None
            )
            t, s = run_episode(true, sur, pol, w, uniform, int(seed) + i, open_loop=open_loop)
            results.append(EpisodeComparison(i, int(seed) + i, t, s, parting_step(t, s, tolerance)))
            bar.set_postfix_str(
                f"parted {sum(r.parting_step is not None for r in results)}/{len(results)}", refresh=False
            )
        bar.close()
        return Comparison(settings, results, time.perf_counter() - start)
    finally:
        true.close()
        sur.close()


def _model_summary(net: NarxModel) -> str:
    return f"{net.structure}, {net.hidden} hidden, {net.n_params} parameters"


def _env_id(env, fallback: str) -> str:
    """The registered id of ``env``, or ``fallback`` for an env made without ``gym.make``."""
    return getattr(getattr(env, "spec", None), "id", None) or fallback


__all__ = [
    "BAND",
    "CLOSED_LOOP_STEPS",
    "OPEN_LOOP_STEPS",
    "PAPER_NOISE_STD",
    "PLOTTED_EPISODES",
    "POLICIES",
    "REPORT_FORMAT",
    "REPORT_VERSION",
    "STATE_NAMES",
    "STATE_UNITS",
    "SURROGATE_ID",
    "TRUE_ID",
    "Comparison",
    "EpisodeComparison",
    "Policy",
    "Rollout",
    "UniformRandom",
    "check_policy",
    "compare",
    "default_noise_std",
    "lsvf_policy",
    "make_policy",
    "parting_step",
    "run_episode",
    "sb3_policy",
]
