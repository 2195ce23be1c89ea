"""One episode of the true env and of the surrogate side by side, and where the two part
(the rollouts of :func:`servo_pendulum.identify.compare.compare`, described in its module).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from servo_pendulum.policy import Policy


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
            "surrogate": {
                "return": self.surrogate.ret,
                "length": self.surrogate.length,
                "end": self.surrogate.end,
                "out_of_domain": self.surrogate.out_of_domain,
            },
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
    return {
        "states": [np.array(state, dtype=np.float64)],
        "voltage": [],
        "length": 0,
        "calls": 0,
        "ret": 0.0,
        "end": "steps",
        "out_of_domain": None,
        "seconds": 0.0,
    }


def _finish(r: dict) -> Rollout:
    return Rollout(
        np.array(r["states"]),
        np.array(r["voltage"]),
        r["length"],
        r["ret"],
        r["end"],
        r["out_of_domain"],
        r["seconds"],
        r["calls"],
    )


def run_episode(
    true_env,
    surrogate_env,
    policy: Policy,
    excitation: np.ndarray,
    uniform: np.ndarray | None,
    seed: int,
    *,
    open_loop: bool = False,
) -> tuple[Rollout, Rollout]:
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
            obs_t, alive_t = _step(true_env, w + float(policy(obs_t[None])[0]), true)
        if alive_s:
            if not open_loop:
                obs_s, alive_s = _step(surrogate_env, w + float(policy(obs_s[None])[0]), sur)
            elif k < true["length"]:
                obs_s, alive_s = _step(surrogate_env, true["voltage"][k], sur)
            else:
                sur["end"], alive_s = "replay_ended", False
        if not (alive_t or alive_s):
            break
    return _finish(true), _finish(sur)
