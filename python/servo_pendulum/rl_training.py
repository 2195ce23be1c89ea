"""Training of :mod:`servo_pendulum.rl`: a PPO or SAC policy on the plant or a surrogate, with its
progress log, ``run.json`` and return plot (``servo-pendulum rl train``)."""

from __future__ import annotations

import csv
import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from servo_pendulum.errors import ConfigError
from servo_pendulum.identify._files import atomic_write, write_text
from servo_pendulum.policy import OBS_STATS_FILE, ObservationStats

from .rl_envs import (
    DEFAULT_HYPERPARAMS,
    DEFAULT_N_ENVS,
    DEFAULT_REWARD,
    PROGRESS_COLUMNS,
    _algo_class,
    _check_kind,
    make_sb3_env,
)


def _progress_callback(path: Path, total: int, log_every: int, progress: bool):
    """Writes ``progress.csv`` rows every ``log_every`` steps and drives a tqdm bar."""
    from stable_baselines3.common.callbacks import BaseCallback

    class ProgressCSV(BaseCallback):
        def _on_training_start(self) -> None:
            # The whole file is rewritten atomically at each row (a few hundred rows at most), so
            # progress.csv is always complete: a kill mid-write leaves the rows before it.
            self._rows: list[list[Any]] = [list(PROGRESS_COLUMNS)]
            self._write()
            self._returns: list[float] = []
            self._lengths: list[int] = []
            self._episodes = 0
            self._next_row = log_every
            self._start = time.perf_counter()
            self._bar = None
            if progress:
                from tqdm.auto import tqdm

                self._bar = tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True)
            self._last_mean: tuple[float, float] | None = None

        def _row(self) -> None:
            if self._returns:
                ret, length = float(np.mean(self._returns)), float(np.mean(self._lengths))
                self._last_mean = (ret, length)
            else:
                ret = length = float("nan")
            self._rows.append(
                [
                    self.num_timesteps,
                    self._episodes,
                    f"{ret:.6g}",
                    f"{length:.6g}",
                    f"{time.perf_counter() - self._start:.3f}",
                ]
            )
            self._write()
            self._returns.clear()
            self._lengths.clear()
            if self._bar is not None and self._last_mean is not None:
                self._bar.set_postfix(ep_return=f"{self._last_mean[0]:.1f}", ep_length=f"{self._last_mean[1]:.0f}")

        def _write(self) -> None:
            with atomic_write(path, "w", newline="") as f:
                csv.writer(f).writerows(self._rows)

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                episode = info.get("episode")
                if episode is not None:
                    self._returns.append(float(episode["r"]))
                    self._lengths.append(int(episode["l"]))
                    self._episodes += 1
            if self._bar is not None:
                self._bar.update(self.num_timesteps - self._bar.n)
            if self.num_timesteps >= self._next_row:
                self._row()
                while self._next_row <= self.num_timesteps:
                    self._next_row += log_every
            return True

        def _on_training_end(self) -> None:
            if self._returns:
                self._row()
            if self._bar is not None:
                self._bar.close()

    return ProgressCSV()


#: ``run.json`` of :func:`train`: its format name and version.
RUN_FORMAT = "servo-pendulum-rl-run"
RUN_VERSION = 1


@dataclass
class TrainResult:
    """What :func:`train` wrote: ``out/policy.zip``, ``progress.csv``, ``run.json`` (and more)."""

    out: Path
    policy_path: Path
    progress_path: Path
    run: dict[str, Any]
    algorithm: Any = field(repr=False)  # the trained SB3 algorithm (PPO or SAC)


def train(
    kind: str,
    *,
    out: str | os.PathLike,
    algo: str = "ppo",
    steps: int = 500_000,
    model=None,
    seed: int = 0,
    reward: str = DEFAULT_REWARD,
    n_envs: int | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    normalize_obs: bool = True,
    reward_scale: float = 1.0,
    progress: bool = True,
    log_every: int | None = None,
    torch_threads: int = 1,
    plot: bool = True,
    verbose: int = 0,
    **env_kwargs: Any,
) -> TrainResult:
    """Train a PPO or SAC ``MlpPolicy`` for ``steps`` env steps on ``kind`` ("true" or "surrogate").

    Ctrl-C stops the training, not the run: the files below are written with the policy as
    trained so far, and ``run.json`` says ``"interrupted": true``. Writes to ``out``:

    - ``policy.zip``: the SB3 model (``PPO.load`` / ``SAC.load``);
    - ``obs_normalization.npz``: the observation statistics when ``normalize_obs`` (SB3's
      ``VecNormalize`` as :class:`~servo_pendulum.policy.ObservationStats`, plain arrays, no
      pickle; :func:`load_policy` applies them);
    - ``progress.csv``: one row every ``log_every`` steps (default: PPO's rollout, or 1/100 of the
      run), columns :data:`PROGRESS_COLUMNS`: mean return and length of the episodes that ended
      since the previous row (``nan`` when none did), cumulative episodes, wall time [s];
    - ``sb3/progress.csv``: SB3's own logger (losses, entropy, learning rate), CSV only;
    - ``run.json``: env, model path, algorithm, steps, seed, reward, hyperparameters, wall time;
    - ``returns.png`` (``plot=True``, needs matplotlib): return and length against steps.

    ``hyperparams`` override :data:`DEFAULT_HYPERPARAMS`; ``n_envs`` defaults to
    :data:`DEFAULT_N_ENVS`. ``torch_threads=1`` (default): a small MLP gains nothing from torch's
    intra-op threads, and on a shared 2-core machine two threads made PPO 20x slower here.
    ``seed`` seeds SB3 (torch, numpy) and the sub-envs' starts. ``env_kwargs`` go to the env.

    ``reward_scale``: the learner's rewards are multiplied by it (``progress.csv``, SB3's
    ``rollout/ep_rew_mean`` and every evaluation stay in the env's own reward). The value targets
    are about ``reward_scale / (1 - gamma)``: 500 for "alive" at gamma 0.998, which a critic whose
    output starts near 0 does not reach at a small learning rate (explained variance ~0);
    ``1 - gamma`` brings them to about 1.
    """
    cls = _algo_class(algo)
    import torch
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    _check_kind(kind, model)
    if steps < 1:
        raise ConfigError(f"steps must be positive, got {steps}", "steps")
    reward_scale = float(reward_scale)
    if not (math.isfinite(reward_scale) and reward_scale > 0):
        raise ConfigError(f"reward_scale must be a positive finite number, got {reward_scale}", "reward_scale")
    n_envs = DEFAULT_N_ENVS[algo] if n_envs is None else int(n_envs)
    params = dict(DEFAULT_HYPERPARAMS[algo])
    unknown = set(hyperparams or {}) - set(_accepted_hyperparams(cls))
    if unknown:
        raise ConfigError(f"unknown {algo.upper()} hyperparameter(s): {', '.join(sorted(unknown))}", sorted(unknown)[0])
    params.update(hyperparams or {})
    sb3_params = {k: _schedule(v, k) if k in ("learning_rate", "clip_range") else v for k, v in params.items()}
    model_path = None if model is None or not isinstance(model, (str, os.PathLike)) else str(Path(model).resolve())

    out = Path(out)
    venv = make_sb3_env(kind, n_envs, model=model, seed=seed, reward=reward, **env_kwargs)
    if reward_scale != 1.0:
        # Outside VecMonitor: the episode statistics stay in the env's reward.
        venv = _scaled_rewards(venv, reward_scale)
    if normalize_obs:
        # Rewards stay raw: they are already in [0, 1] per step ("quadratic") or exactly 1 ("alive").
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False)
    out.mkdir(parents=True, exist_ok=True)
    if log_every is None:
        log_every = n_envs * params["n_steps"] if algo == "ppo" else max(steps // 100, 1)

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(int(torch_threads))
    try:
        agent = cls("MlpPolicy", venv, seed=seed, device="cpu", verbose=verbose, **sb3_params)
        agent.set_logger(configure(str(out / "sb3"), ["csv", "stdout"] if verbose else ["csv"]))
        callback = _progress_callback(out / "progress.csv", steps, int(log_every), progress)
        start = time.perf_counter()
        interrupted = False
        try:
            agent.learn(total_timesteps=steps, callback=callback)
        except KeyboardInterrupt:  # Ctrl-C keeps the run: the policy as trained so far is saved
            interrupted = True
            callback.on_training_end()
        wall = time.perf_counter() - start
        with atomic_write(out / "policy.zip") as f:  # a failed save keeps the previous policy whole
            agent.save(f)
        if normalize_obs:
            ObservationStats.from_vecnormalize(venv).save(out / OBS_STATS_FILE)
    finally:
        torch.set_num_threads(previous_threads)
        venv.close()
    import stable_baselines3

    run = {
        "format": RUN_FORMAT,
        "format_version": RUN_VERSION,
        "env": kind,
        "model": model_path,
        "algo": algo,
        "steps": int(steps),
        "num_timesteps": int(agent.num_timesteps),
        "interrupted": interrupted,
        "seed": int(seed),
        "n_envs": n_envs,
        "reward": reward,
        "normalize_obs": bool(normalize_obs),
        "reward_scale": reward_scale,
        "hyperparameters": params,
        "env_kwargs": {k: v for k, v in env_kwargs.items()},
        "torch_threads": int(torch_threads),
        "wall_s": wall,
        "steps_per_s": agent.num_timesteps / wall if wall > 0 else float("nan"),
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "gymnasium": gym.__version__,
        },
    }
    write_text(out / "run.json", json.dumps(run, indent=2, default=str) + "\n")
    if plot:
        from .rl_plots import plot_returns

        plot_returns(
            out / "progress.csv", out / "returns.png", title=f"{algo.upper()} on the {kind} env, {reward} reward"
        )
    return TrainResult(out, out / "policy.zip", out / "progress.csv", run, agent)


def _scaled_rewards(venv, scale: float):
    """``venv`` with its rewards multiplied by ``scale`` (observations, dones and infos as they are)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ScaledRewards(VecEnvWrapper):
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            return obs, (rewards * scale).astype(np.float32), dones, infos

    return ScaledRewards(venv)


def _schedule(value, name: str):
    """Hyperparameter ``name`` as ``"linear:3e-4"``: from 3e-4 at the start down to 0 at the end (SB3
    passes the fraction of the run remaining); a number stays constant. Strings keep ``run.json``
    readable."""
    if isinstance(value, str):
        head, _, number = value.partition(":")
        try:
            start = float(number)
        except ValueError:
            start = float("nan")
        if head != "linear" or not math.isfinite(start):
            raise ConfigError(f"a schedule is a number or 'linear:START', got {value!r}", name)
        return lambda remaining: remaining * start
    return value


def _accepted_hyperparams(cls) -> list[str]:
    import inspect

    skip = {"self", "policy", "env", "seed", "device", "verbose", "_init_setup_model"}
    return [p for p in inspect.signature(cls.__init__).parameters if p not in skip]


def read_progress(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``progress.csv`` as columns of floats (``nan`` where no episode ended in a row's window)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {c: np.array([float(r[c]) for r in rows]) for c in PROGRESS_COLUMNS}
