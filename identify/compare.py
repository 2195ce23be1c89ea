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

What is reported (:class:`Comparison`):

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

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from servo_pendulum import _native

from . import metrics
from .narx import NarxModel

STATE_NAMES = ("x", "x_dot", "theta", "theta_dot")
STATE_UNITS = ("m", "m/s", "rad", "rad/s")
POLICIES = ("lsvf", "zero", "random")
TRUE_ID = "ServoPendulum-v0"
SURROGATE_ID = "ServoPendulumSurrogate-v0"
#: Default horizons [steps]: the env's time limit closed loop; open loop the unstable plant lets a
#: replayed model drift within a second or two, so a short window says more than a long one.
CLOSED_LOOP_STEPS = 1000
OPEN_LOOP_STEPS = 50
#: The paper's excitation [V] on its rig; other rigs get the same share of what their LSVF tolerates.
PAPER_NOISE_STD = 5.0
REPORT_FORMAT = "servo-pendulum-compare"
REPORT_VERSION = 1
#: Quantiles [%] of the band in the error-growth plot.
BAND = (10.0, 90.0)
#: Episodes drawn in the trajectory plot.
PLOTTED_EPISODES = 3

EnvFactory = Callable[[], Any]


# Policies -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Policy:
    """What acts on both envs: ``feedback(obs) -> volts`` (or none), plus, if ``uniform``, seeded
    draws uniform over the action space [V], the same sequence for both envs. The excitation is
    added on top by :func:`compare`."""

    name: str
    description: str
    feedback: Callable[[np.ndarray], float] | None = None
    uniform: bool = False

    def action(self, obs: np.ndarray, excitation_V: float) -> float:
        """The voltage [V] to send, before the amplifier's clipping."""
        v = excitation_V
        if self.feedback is not None:
            v += self.feedback(obs)
        return v


def lsvf_policy(gain: Sequence[float]) -> Policy:
    """``V = -K obs``, ``K`` (4,) [V/m, V s/m, V/rad, V s/rad]."""
    k = np.asarray(gain, dtype=np.float64)
    if k.shape != (4,) or not np.all(np.isfinite(k)):
        raise ValueError(f"the LSVF gain must be 4 finite numbers, got {gain!r}")
    text = ", ".join(f"{v:.2f}" for v in k)
    return Policy("lsvf", f"LSVF V = -K obs, K = [{text}] [V/m, V s/m, V/rad, V s/rad]", lambda obs: -float(k @ obs))


def sb3_policy(path: str | os.PathLike, max_voltage: float) -> Policy:
    """A saved stable-baselines3 model (PPO, SAC, TD3, A2C or DDPG, whichever loads it), acting
    deterministically; an action box of ``[-1, 1]`` is scaled to ``+-max_voltage`` [V]."""
    try:
        import stable_baselines3 as sb3
    except ImportError as e:
        raise ValueError(f'policy {str(path)!r} needs stable-baselines3: pip install "servo-pendulum[rl]"') from e
    failures = []
    for name in ("PPO", "SAC", "TD3", "A2C", "DDPG"):
        try:
            agent = getattr(sb3, name).load(str(path), device="cpu")
            break
        except Exception as e:  # the wrong algorithm fails somewhere while rebuilding its policy
            failures.append(f"{name}: {type(e).__name__}: {e}")
    else:
        raise ValueError(f"{path}: not a stable-baselines3 model that PPO, SAC, TD3, A2C or DDPG loads ({failures[0]})")
    obs_shape = getattr(agent.observation_space, "shape", None)
    act_shape = getattr(agent.action_space, "shape", None)
    if obs_shape != (4,) or act_shape != (1,):
        raise ValueError(f"{path}: the policy maps observations {obs_shape} to actions {act_shape}; this env needs (4,) -> (1,)")
    low, high = np.asarray(agent.action_space.low, np.float64), np.asarray(agent.action_space.high, np.float64)
    normalized = bool(np.allclose(low, -1.0) and np.allclose(high, 1.0))
    scale = float(max_voltage) if normalized else 1.0
    # `servo-pendulum rl train` saves the observation statistics it trained with beside the policy
    # (VecNormalize); the policy only makes sense on observations normalised the same way.
    stats_file = Path(str(path)).with_suffix(".zip").parent / "vecnormalize.pkl"
    stats = None
    if stats_file.is_file():
        import pickle

        with open(stats_file, "rb") as f:
            stats = pickle.load(f)
        stats.training = False

    def feedback(obs: np.ndarray) -> float:
        seen = obs if stats is None else stats.normalize_obs(np.asarray(obs, np.float32)[None])[0]
        action, _ = agent.predict(seen, deterministic=True)
        return scale * float(np.asarray(action).reshape(-1)[0])

    units = f"actions in [-1, 1] scaled to +-{max_voltage:g} V" if normalized else "actions in volts"
    normalised = f", observations normalised by {stats_file.name}" if stats is not None else ""
    return Policy(str(path), f"stable-baselines3 {type(agent).__name__} from {path} (deterministic, {units}{normalised})",
                  feedback)


def check_policy(spec: str | Policy) -> None:
    """Raise ``ValueError`` unless ``spec`` names a policy :func:`make_policy` knows or an existing
    file (without loading anything)."""
    if isinstance(spec, Policy) or spec in POLICIES:
        return
    if Path(str(spec)).is_file() or Path(f"{spec}.zip").is_file():  # SB3 adds .zip when it is left off
        return
    raise ValueError(
        f"unknown policy {str(spec)!r}: expected {', '.join(POLICIES)} or the path of a saved stable-baselines3 "
        "model (no such file)"
    )


def make_policy(
    spec: str | Policy, *, gain: Sequence[float] | None = None, max_voltage: float = _native.EnvConfig().max_voltage
) -> Policy:
    """A :class:`Policy` from its name: ``"lsvf"`` (needs ``gain``), ``"zero"``, ``"random"``, or
    the path of a saved stable-baselines3 model. Anything else raises ``ValueError``."""
    check_policy(spec)
    if isinstance(spec, Policy):
        return spec
    if spec == "lsvf":
        if gain is None:
            raise ValueError('policy "lsvf" needs the gain')
        return lsvf_policy(gain)
    if spec == "zero":
        return Policy("zero", "zero (V = excitation only)")
    if spec == "random":
        return Policy("random", f"random: uniform in [-{max_voltage:g}, {max_voltage:g}] V", uniform=True)
    return sb3_policy(spec, max_voltage)


# Rollouts -------------------------------------------------------------------------------------


@dataclass
class Rollout:
    """One env's episode.

    ``states`` (length + 1, 4) [m, m/s, rad, rad/s]: the start and the state after each step;
    ``voltage`` (length,) [V]: the applied voltage of each step; ``length``: steps taken (a
    step refused as out of domain is not one); ``ret``: the sum of rewards; ``end``:
    ``"terminated"``, ``"truncated"``, ``"out_of_domain"``, ``"replay_ended"`` or ``"steps"``;
    ``out_of_domain``: the env's message, if any; ``step_seconds`` [s]: wall time inside
    ``step``; ``step_calls``: calls of ``step`` (``length``, plus a refused one).
    """

    states: np.ndarray
    voltage: np.ndarray
    length: int
    ret: float
    end: str
    out_of_domain: str | None = None
    step_seconds: float = 0.0
    step_calls: int = 0


@dataclass
class EpisodeComparison:
    """Episode ``index`` (true env seeded ``seed``) in both envs, and where the two parted."""

    index: int
    seed: int
    true: Rollout
    surrogate: Rollout
    parting_step: int | None

    @property
    def overlap(self) -> int:
        """Steps at which both envs have a state to compare."""
        return min(len(self.true.states), len(self.surrogate.states)) - 1

    def errors(self) -> np.ndarray:
        """Surrogate minus true state after each step both have, (overlap, 4) [m, m/s, rad, rad/s]."""
        n = self.overlap
        return self.surrogate.states[1 : n + 1] - self.true.states[1 : n + 1]

    @property
    def return_difference(self) -> float:
        """Surrogate return minus true return."""
        return self.surrogate.ret - self.true.ret

    @property
    def length_difference(self) -> int:
        """Surrogate length minus true length [steps]."""
        return self.surrogate.length - self.true.length

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "seed": self.seed,
            "initial_state": self.true.states[0].tolist(),
            "true": {"return": self.true.ret, "length": self.true.length, "end": self.true.end},
            "surrogate": {"return": self.surrogate.ret, "length": self.surrogate.length, "end": self.surrogate.end,
                          "out_of_domain": self.surrogate.out_of_domain},
            "return_difference": self.return_difference,
            "length_difference": self.length_difference,
            "compared_steps": self.overlap,
            "parting_step": self.parting_step,
            "rmse": np.sqrt(np.mean(self.errors() ** 2, axis=0)).tolist() if self.overlap else [None] * 4,
        }


def parting_step(true: Rollout, surrogate: Rollout, tolerance: float) -> int | None:
    """The first step (1-based) after which ``|theta error| > tolerance`` [rad], or at which only one
    of the two has a state; ``None`` if the two stay together to the end of both."""
    n = min(len(true.states), len(surrogate.states)) - 1
    err = np.abs(surrogate.states[1 : n + 1, 2] - true.states[1 : n + 1, 2])
    apart = np.flatnonzero(~(err <= tolerance))  # NaN counts as apart
    if len(apart):
        return int(apart[0]) + 1
    if len(true.states) != len(surrogate.states):
        return n + 1
    return None


def _step(env, action: float, rollout: dict, clock=time.perf_counter) -> tuple[np.ndarray, bool]:
    """One step of ``env``; appends to ``rollout``; returns (obs, still alive).

    A step the surrogate refuses for leaving its domain ends the rollout without counting: the
    state did not advance (the env returns the last in-domain state), so neither its voltage nor
    a state is kept, and its reward (0 from ``ServoPendulumSurrogate-v0``) is the only trace."""
    a = np.array([action], dtype=np.float32)
    start = clock()
    obs, reward, terminated, truncated, info = env.step(a)
    rollout["seconds"] += clock() - start
    rollout["calls"] += 1
    rollout["ret"] += float(reward)
    ood = info.get("out_of_domain")
    if ood:
        rollout["end"], rollout["out_of_domain"] = "out_of_domain", str(ood)
        return obs, False
    rollout["length"] += 1
    rollout["voltage"].append(float(info.get("voltage", np.nan)))
    rollout["states"].append(np.array(env.unwrapped.state, dtype=np.float64))
    if terminated:
        rollout["end"] = "terminated"
    elif truncated:
        rollout["end"] = "truncated"
    return obs, not (terminated or truncated)


def _new(state) -> dict:
    return {"states": [np.array(state, dtype=np.float64)], "voltage": [], "length": 0, "calls": 0, "ret": 0.0,
            "end": "steps", "out_of_domain": None, "seconds": 0.0}


def _finish(r: dict) -> Rollout:
    return Rollout(np.array(r["states"]), np.array(r["voltage"]), r["length"], r["ret"], r["end"], r["out_of_domain"],
                   r["seconds"], r["calls"])


def run_episode(true_env, surrogate_env, policy: Policy, excitation: np.ndarray, uniform: np.ndarray | None,
                seed: int, *, open_loop: bool = False) -> tuple[Rollout, Rollout]:
    """Both envs through one episode of at most ``len(excitation)`` steps (see the module docstring).

    ``excitation`` (steps,) [V]; ``uniform`` (steps,) [V] the random policy's draws, or None."""
    obs_t, _ = true_env.reset(seed=seed)
    start = np.array(true_env.unwrapped.state, dtype=np.float64)
    obs_s, _ = surrogate_env.reset(seed=seed, options={"state": start})
    true, sur = _new(start), _new(surrogate_env.unwrapped.state)
    alive_t = alive_s = True
    for k in range(len(excitation)):
        w = float(excitation[k]) + (0.0 if uniform is None else float(uniform[k]))
        if alive_t:
            obs_t, alive_t = _step(true_env, policy.action(obs_t, w), true)
        if alive_s:
            if not open_loop:
                obs_s, alive_s = _step(surrogate_env, policy.action(obs_s, w), sur)
            elif k < true["length"]:
                obs_s, alive_s = _step(surrogate_env, true["voltage"][k], sur)
            else:
                sur["end"], alive_s = "replay_ended", False
        if not (alive_t or alive_s):
            break
    return _finish(true), _finish(sur)


# The comparison -------------------------------------------------------------------------------


def _finite(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def _finite_list(values) -> list[float | None]:
    return [_finite(v) for v in values]


def _jsonable(obj):
    """``obj`` with every float that is not finite replaced by ``None`` (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return _finite(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


@dataclass
class Comparison:
    """The outcome of :func:`compare`: ``settings`` (what was run), one :class:`EpisodeComparison`
    per episode, and ``wall_seconds`` [s]. Render with :meth:`markdown`, :meth:`text`,
    :meth:`to_dict`; write everything with :meth:`write`."""

    settings: dict[str, Any]
    episodes: list[EpisodeComparison]
    wall_seconds: float = 0.0
    _pooled: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    # Numbers ------------------------------------------------------------------------------------

    def _pool(self) -> tuple[np.ndarray, np.ndarray]:
        if self._pooled is None:
            true = [e.true.states[1 : e.overlap + 1] for e in self.episodes]
            sur = [e.surrogate.states[1 : e.overlap + 1] for e in self.episodes]
            self._pooled = (np.vstack(true), np.vstack(sur))
        return self._pooled

    @property
    def compared_steps(self) -> int:
        """Steps compared over all episodes (both alive)."""
        return sum(e.overlap for e in self.episodes)

    @property
    def rmse(self) -> np.ndarray:
        """RMSE per state (4,) [m, m/s, rad, rad/s], pooled over the compared steps (NaN if none)."""
        true, sur = self._pool()
        if len(true) == 0:
            return np.full(4, np.nan)
        with np.errstate(over="ignore", invalid="ignore"):
            return np.sqrt(np.mean((sur - true) ** 2, axis=0))

    @property
    def fit_percent(self) -> np.ndarray:
        """Fit per state (4,) [%], MATLAB ``compare``'s, pooled over the compared steps (NaN if none)."""
        true, sur = self._pool()
        if len(true) == 0:
            return np.full(4, np.nan)
        with np.errstate(over="ignore", invalid="ignore"):
            return np.atleast_1d(metrics.fit_percent(true, sur))

    @property
    def parting_steps(self) -> list[int | None]:
        return [e.parting_step for e in self.episodes]

    def parting_summary(self) -> dict[str, Any]:
        """How many episodes parted, and the median and smallest parting step ("never" counted as
        later than any step: the median is ``None`` when half the episodes or more never part)."""
        steps = self.parting_steps
        parted = sorted(s for s in steps if s is not None)
        ranked = parted + [float("inf")] * (len(steps) - len(parted))
        median = float(np.median(ranked)) if ranked else float("inf")
        return {"tolerance_rad": self.settings["tolerance_rad"], "parted": len(parted), "episodes": len(steps),
                "median_step": _finite(median), "min_step": parted[0] if parted else None}

    def out_of_domain(self) -> list[dict[str, Any]]:
        """The surrogate's out-of-domain endings: episode, the refused step (1-based) and message."""
        return [{"episode": e.index, "step": e.surrogate.length + 1, "message": e.surrogate.out_of_domain}
                for e in self.episodes if e.surrogate.end == "out_of_domain"]

    def speed(self) -> dict[str, float]:
        """Calls of ``step`` and wall time inside it [s] of each env, and steps per second."""
        out: dict[str, float] = {}
        for side in ("true", "surrogate"):
            n = sum(getattr(e, side).step_calls for e in self.episodes)
            s = sum(getattr(e, side).step_seconds for e in self.episodes)
            out.update({f"{side}_steps": n, f"{side}_step_seconds": s, f"{side}_steps_per_s": n / s if s > 0 else float("nan")})
        return out

    def returns(self) -> dict[str, float]:
        """Means over episodes of each env's return and length and of their differences."""
        def mean(f):
            return float(np.mean([f(e) for e in self.episodes]))

        return {
            "true_return_mean": mean(lambda e: e.true.ret), "surrogate_return_mean": mean(lambda e: e.surrogate.ret),
            "return_difference_mean": mean(lambda e: e.return_difference),
            "true_length_mean": mean(lambda e: e.true.length), "surrogate_length_mean": mean(lambda e: e.surrogate.length),
            "length_difference_mean": mean(lambda e: e.length_difference),
        }

    def error_quantiles(self, quantiles: Sequence[float] = (BAND[0], 50.0, BAND[1])) -> tuple[np.ndarray, np.ndarray]:
        """``(q (len(quantiles), steps, 4), alive (steps,))``: quantiles [%] over episodes of the
        absolute error per state at each step [m, m/s, rad, rad/s], among the ``alive`` episodes
        that still have both states there."""
        n = max((e.overlap for e in self.episodes), default=0)
        stack = np.full((len(self.episodes), n, 4), np.nan)
        for i, e in enumerate(self.episodes):
            stack[i, : e.overlap] = np.abs(e.errors())
        alive = np.sum(np.isfinite(stack[:, :, 2]), axis=0) if n else np.zeros(0, int)
        if n == 0:
            return np.zeros((len(quantiles), 0, 4)), alive
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # steps where every error is NaN (diverged)
            return np.nanpercentile(stack, list(quantiles), axis=0), alive

    # Rendering ----------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Everything as JSON-able values (the report.json schema)."""
        return _jsonable({
            "format": REPORT_FORMAT,
            "format_version": REPORT_VERSION,
            "settings": self.settings,
            "states": [
                {"name": n, "unit": u, "rmse": _finite(r), "fit_percent": _finite(f)}
                for n, u, r, f in zip(STATE_NAMES, STATE_UNITS, self.rmse, self.fit_percent)
            ],
            "compared_steps": self.compared_steps,
            "parting": self.parting_summary(),
            "returns": self.returns(),
            "out_of_domain": self.out_of_domain(),
            "speed": self.speed(),
            "wall_seconds": self.wall_seconds,
            "episodes": [e.to_dict() for e in self.episodes],
        })

    def _headline(self) -> str:
        s = self.settings
        mode = ("open loop: the surrogate replays the true env's applied voltages" if s["open_loop"]
                else "closed loop: the policy acts on each env's own observation")
        return (
            f"Model `{s['model']}` ({s['model_summary']}) against `{TRUE_ID}` (preset {s['preset']}"
            + (f", overrides {s['overrides']}" if s["overrides"] else "") + f"). Policy: {s['policy_description']}; "
            f"excitation: Gaussian, std {s['noise_std_V']:g} V, one value per sample; {s['episodes']} episodes of up to "
            f"{s['steps']} steps (dt {s['dt_s']:g} s), starts from true-env seeds {s['seed']}..{s['seed'] + s['episodes'] - 1}; "
            f"{mode}."
        )

    def _state_rows(self) -> list[list[str]]:
        return [[f"{n} [{u}]", _fmt_num(r), _fmt_fit(f)]
                for n, u, r, f in zip(STATE_NAMES, STATE_UNITS, self.rmse, self.fit_percent)]

    def _parting_line(self) -> str:
        p = self.parting_summary()
        if p["parted"] == 0:
            return f"never parted (|theta error| <= {p['tolerance_rad']:g} rad over every step of all {p['episodes']} episodes)"
        median = "never" if p["median_step"] is None else f"step {p['median_step']:g}"
        dt = self.settings["dt_s"]
        return (f"parted in {p['parted']} of {p['episodes']} episodes (|theta error| > {p['tolerance_rad']:g} rad, or one "
                f"episode went on alone); earliest at step {p['min_step']} ({p['min_step'] * dt:g} s), median {median}")

    def _episode_rows(self) -> list[list[str]]:
        rows = []
        for e in self.episodes:
            rows.append([str(e.index), str(e.seed), f"{e.true.ret:g}", str(e.true.length), e.true.end,
                         f"{e.surrogate.ret:g}", str(e.surrogate.length), e.surrogate.end, f"{e.return_difference:+g}",
                         f"{e.length_difference:+d}", "never" if e.parting_step is None else str(e.parting_step)])
        return rows

    _EPISODE_HEAD = ["episode", "seed", "true return", "true length", "true end", "surrogate return",
                     "surrogate length", "surrogate end", "return diff", "length diff", "parts at step"]

    def _speed_rows(self) -> list[list[str]]:
        sp = self.speed()
        return [[name, str(sp[f"{side}_steps"]), f"{sp[f'{side}_step_seconds']:.3f}", f"{sp[f'{side}_steps_per_s']:,.0f}"]
                for name, side in ((TRUE_ID, "true"), (self.settings["surrogate_id"], "surrogate"))]

    def summary_markdown(self) -> str:
        """The headline, the per-state table, parting, returns, out-of-domain count and speed, in
        Markdown without headings (the demo's report embeds it)."""
        ood = self.out_of_domain()
        lines = [self._headline(), "", f"Over the {self.compared_steps} steps at which both episodes are alive:", "",
                 *_md_table(["state", "RMSE", "fit %"], self._state_rows()), "",
                 f"- Parting horizon: {self._parting_line()}.",
                 f"- {self._returns_line()}",
                 f"- Out-of-domain endings: {len(ood)} of {len(self.episodes)} surrogate episodes.",
                 "- Speed (inside `step`): " + "; ".join(f"{row[0]} {row[3]} steps/s" for row in self._speed_rows()) + "."]
        return "\n".join(lines) + "\n"

    def markdown(self, images: bool = True) -> str:
        """The report as Markdown (``images``: link trajectories.png and error_growth.png)."""
        lines = ["# Surrogate against plant", "", self._headline(), "",
                 f"## Per state, over the {self.compared_steps} steps at which both episodes are alive", "",
                 *_md_table(["state", "RMSE", "fit %"], self._state_rows()), "",
                 "Fit: MATLAB `compare`'s, 100 (1 - ||error|| / ||true - mean(true)||), pooled over episodes; "
                 "'diverged' when not finite or below -999 %.", "",
                 "## Parting horizon", "", self._parting_line() + ".", "",
                 "## Returns and lengths", "", self._returns_line(), "",
                 *_md_table(self._EPISODE_HEAD, self._episode_rows()), "",
                 "Differences are surrogate minus true. Parts at step: the first step after which |theta error| "
                 "exceeds the tolerance, or at which only one episode goes on.", "",
                 "## Out-of-domain endings", ""]
        ood = self.out_of_domain()
        lines += [f"{len(ood)} of {len(self.episodes)} surrogate episodes left the model's training domain"
                  + (":" if ood else "."), ""]
        lines += [f"- episode {o['episode']}, step {o['step']}: {o['message']}" for o in ood]
        lines += ["", "## Speed", "", *_md_table(["env", "steps", "s in step()", "steps/s"], self._speed_rows()), "",
                  f"Timed inside `step` only; the whole comparison took {self.wall_seconds:.1f} s of wall time."]
        if images:
            lines += ["", "## Plots", "", "![true against surrogate](trajectories.png)", "",
                      "![error growth with horizon](error_growth.png)"]
        return "\n".join(lines) + "\n"

    def _returns_line(self) -> str:
        r = self.returns()
        return (f"Mean return: true {r['true_return_mean']:g}, surrogate {r['surrogate_return_mean']:g} "
                f"(difference {r['return_difference_mean']:+g}); mean length: true {r['true_length_mean']:g}, "
                f"surrogate {r['surrogate_length_mean']:g} steps (difference {r['length_difference_mean']:+g}).")

    def text(self, max_episodes: int = 10) -> str:
        """A terminal summary: the per-state table, parting, the first ``max_episodes`` episodes, speed."""
        out = [self._headline(), "", *_text_table(["state", "RMSE", "fit %"], self._state_rows()), "",
               self._parting_line()]
        ood = self.out_of_domain()
        if ood:
            out.append(f"{len(ood)} out-of-domain ending(s), first: episode {ood[0]['episode']} step {ood[0]['step']}: "
                       f"{ood[0]['message']}")
        rows = self._episode_rows()
        out += ["", *_text_table(self._EPISODE_HEAD, rows[:max_episodes])]
        if len(rows) > max_episodes:
            out.append(f"... {len(rows) - max_episodes} more in report.md")
        out += ["", *_text_table(["env", "steps", "s in step()", "steps/s"], self._speed_rows())]
        return "\n".join(out)

    def write(self, out: str | os.PathLike, *, plots: bool = True) -> list[Path]:
        """Write ``report.md``, ``report.json`` and (``plots``) ``trajectories.png`` and
        ``error_growth.png`` into ``out``; returns the paths written."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / "report.md", out / "report.json"]
        paths[0].write_text(self.markdown(images=plots))
        paths[1].write_text(json.dumps(self.to_dict(), indent=2))
        if plots:
            paths += [out / "trajectories.png", out / "error_growth.png"]
            self.plot_trajectories(paths[2])
            self.plot_error_growth(paths[3])
        return paths

    # Figures ------------------------------------------------------------------------------------

    def plot_trajectories(self, path: str | os.PathLike, episodes: int = PLOTTED_EPISODES) -> None:
        """The four states and the applied voltage against time, true (solid) and surrogate (dashed),
        for the first ``episodes`` episodes; a dotted line where each pair parts."""
        from servo_pendulum.plots import _pyplot

        plt = _pyplot()
        dt = self.settings["dt_s"]
        fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
        for j, e in enumerate(self.episodes[:episodes]):
            color = f"C{j}"
            for side, style in ((e.true, "-"), (e.surrogate, "--")):
                t = np.arange(len(side.states)) * dt
                for i in range(4):
                    axes[i].plot(t, side.states[:, i], style, color=color, lw=0.9)
                axes[4].plot(np.arange(len(side.voltage)) * dt, side.voltage, style, color=color, lw=0.6)
            if e.parting_step is not None:
                for ax in axes:
                    ax.axvline(e.parting_step * dt, color=color, ls=":", lw=0.8)
            axes[0].plot([], [], "-", color=color, label=f"episode {e.index}: true")
            axes[0].plot([], [], "--", color=color, label="surrogate")
        shown = self.episodes[:episodes]
        for i, (ax, name, unit) in enumerate(zip(axes, STATE_NAMES, STATE_UNITS)):
            ax.set_ylabel(f"{name} [{unit}]")
            # Scaled to the true trajectories: a diverging surrogate would flatten them otherwise.
            lo = min(e.true.states[:, i].min() for e in shown)
            hi = max(e.true.states[:, i].max() for e in shown)
            span = max(hi - lo, 1e-12)
            ax.set_ylim(lo - 0.5 * span, hi + 0.5 * span)
        axes[4].set_ylabel("V [V] (applied)")
        axes[4].set_xlabel("time [s]")
        axes[0].legend(fontsize=7, ncol=2, loc="upper right")
        s = self.settings
        fig.suptitle(f"True env (solid) against surrogate (dashed), policy {s['policy']}, "
                     f"{'open' if s['open_loop'] else 'closed'} loop; dotted: parting (|theta error| > {s['tolerance_rad']:g} rad)",
                     fontsize=10)
        fig.savefig(path, dpi=100)
        plt.close(fig)

    def plot_error_growth(self, path: str | os.PathLike) -> None:
        """Absolute error per state against the step, median over episodes and a
        :data:`BAND` percentile band, on a log scale."""
        from servo_pendulum.plots import _pyplot

        plt = _pyplot()
        q, alive = self.error_quantiles()
        steps = np.arange(1, q.shape[1] + 1)
        fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True, constrained_layout=True)
        for i, ax in enumerate(axes.flat):
            lo, med, hi = (np.where(q[j, :, i] > 0, q[j, :, i], np.nan) for j in range(3))
            ax.fill_between(steps, lo, hi, color="tab:blue", alpha=0.25, lw=0, label=f"{BAND[0]:g}-{BAND[1]:g} %")
            ax.plot(steps, med, color="tab:blue", lw=1.0, label="median")
            if i == 2:
                ax.axhline(self.settings["tolerance_rad"], color="tab:red", ls="--", lw=0.8, label="tolerance")
            if np.any(np.isfinite(med)) or np.any(np.isfinite(hi)):
                ax.set_yscale("log")
            ax.set_ylabel(f"|error| {STATE_NAMES[i]} [{STATE_UNITS[i]}]")
            ax.grid(True, which="both", alpha=0.3)
        for ax in axes[1]:
            ax.set_xlabel(f"step (dt = {self.settings['dt_s']:g} s)")
        axes[0, 0].legend(fontsize=8)
        n = len(self.episodes)
        first_short = int(np.argmax(alive < n)) + 1 if len(alive) and np.any(alive < n) else None
        note = "" if first_short is None else f"; from step {first_short} fewer than all episodes remain"
        fig.suptitle(f"Error growth, surrogate minus true, over {n} episodes{note}", fontsize=10)
        fig.savefig(path, dpi=100)
        plt.close(fig)


def _fmt_num(v: float) -> str:
    return "diverged" if not np.isfinite(v) else f"{v:.3e}"


def _fmt_fit(v: float) -> str:
    return "diverged" if not np.isfinite(v) or v < -999 else f"{v:.3f}"


def _md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


def _text_table(head: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(c) for c in col) for col in zip(head, *rows)]
    return ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in [head, *rows]]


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
    episodes on stderr.
    """
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes}")
    steps = (OPEN_LOOP_STEPS if open_loop else CLOSED_LOOP_STEPS) if steps is None else steps
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number of radians, got {tolerance}")
    check_policy(policy)
    net, model_name = _load(model)
    meta = net.provenance.get("dataset", {})
    preset = str(meta.get("preset", "paper"))
    overrides = {str(k): float(v) for k, v in dict(meta.get("overrides", {})).items()}
    noise_std = default_noise_std(preset) if noise_std is None else float(noise_std)
    if not (np.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be a finite non-negative number of volts, got {noise_std}")
    limits = {k: float(meta[k]) for k in ("max_voltage", "x_limit", "theta_limit") if k in meta}
    # The plant as it was sampled for the training data (the surrogate takes dt from the model).
    sampling = {k: kind(meta[k]) for k, kind in (("dt", float), ("substeps", int)) if k in meta}

    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401  (registers the envs)
    from servo_pendulum.envs import design

    if true_env is None:
        def true_env():
            return gym.make(TRUE_ID, preset=preset, max_episode_steps=int(steps), **sampling, **limits, **overrides)
    if surrogate_env is None:
        if SURROGATE_ID not in gym.registry:
            raise ValueError(f"{SURROGATE_ID} is not registered (importing servo_pendulum.envs registers it); "
                             "from Python, pass surrogate_env=, a factory of the surrogate env")

        def surrogate_env():
            return gym.make(SURROGATE_ID, model=net, preset=preset, max_episode_steps=int(steps), **limits)

    true, sur = true_env(), surrogate_env()
    try:
        max_voltage = float(np.asarray(true.action_space.high).reshape(-1)[0])
        gain = design.lsvf_gain(preset, **overrides) if policy == "lsvf" else None
        pol = make_policy(policy, gain=gain, max_voltage=max_voltage)
        dt = float(getattr(true.unwrapped, "dt", 0.01))
        plant = true.unwrapped
        settings = {
            "model": model_name, "model_summary": _model_summary(net), "preset": preset, "overrides": overrides,
            "policy": pol.name, "policy_description": pol.description, "episodes": int(episodes), "steps": int(steps),
            "noise_std_V": noise_std, "seed": int(seed), "open_loop": bool(open_loop), "tolerance_rad": float(tolerance),
            "dt_s": dt, "max_voltage_V": max_voltage,
            "x_limit_m": float(getattr(plant, "x_limit", limits.get("x_limit", np.nan))),
            "theta_limit_rad": float(getattr(plant, "theta_limit", limits.get("theta_limit", np.nan))),
            "true_id": _env_id(true, TRUE_ID), "surrogate_id": _env_id(sur, SURROGATE_ID),
        }
        from tqdm.auto import tqdm

        start = time.perf_counter()
        results = []
        bar = tqdm(range(int(episodes)), desc="compare", unit="episode", file=sys.stderr, disable=not progress,
                   dynamic_ncols=True)
        for i in bar:
            rng = np.random.default_rng([int(seed), i])
            w = rng.normal(0.0, noise_std, int(steps)) if noise_std > 0 else np.zeros(int(steps))
            uniform = (np.random.default_rng([int(seed), i, 1]).uniform(-max_voltage, max_voltage, int(steps))
                       if pol.uniform else None)
            t, s = run_episode(true, sur, pol, w, uniform, int(seed) + i, open_loop=open_loop)
            results.append(EpisodeComparison(i, int(seed) + i, t, s, parting_step(t, s, tolerance)))
            bar.set_postfix_str(f"parted {sum(r.parting_step is not None for r in results)}/{len(results)}", refresh=False)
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
