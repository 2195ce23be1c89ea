"""Reinforcement learning on the servo pendulum: stable-baselines3 policies trained on the true plant
or on a learned surrogate, evaluated on either, beside the LSVF as the reference controller.

    from servo_pendulum import rl

    run = rl.train("surrogate", model="runs/train/model.npz", algo="ppo", steps=500_000, out="runs/rl/a")
    on_plant = rl.evaluate(run.policy_path, "true", episodes=100, seed=1000)
    reference = rl.evaluate("lsvf", "true", episodes=100, seed=1000)
    print(on_plant.summary(), reference.summary())

What ``servo-pendulum rl train`` / ``rl eval`` run. Every policy acts in normalised units: an
action ``a`` in [-1, 1] is ``a * max_voltage`` volts (24 V on the paper rig), on both envs.

stable-baselines3 and torch are imported on first use, so ``import servo_pendulum`` stays light;
without them every function here raises ``gymnasium.error.DependencyNotInstalled`` naming
``pip install "servo-pendulum[rl]"``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import gymnasium as gym
import numpy as np

#: The environments a policy trains and runs on: the plant, or a NARX surrogate of it.
KINDS = ("true", "surrogate")
#: The algorithms ``train`` offers.
ALGOS = ("ppo", "sac")

#: Reward of training and evaluation unless told otherwise. Measured here (PPO, 8 envs, observations
#: normalised, 100-1000 seeded episodes on the plant): "alive" held 98.2 % of starts for 10 s after
#: 1 M steps, every start inside the +-24 V recoverability bound (docs/rl.md), and stayed there
#: over 2 M steps; "quadratic" held 95 %, and with a constant learning rate fell back to 86 % by
#: 2 M steps: its penalty on the voltage trades survival for smoothness. Without observation
#: normalisation only "quadratic" learns (its graded penalty gives a gradient long before an
#: agent survives; "alive" is flat).
DEFAULT_REWARD = "alive"

#: Defaults of ``train`` per algorithm (any can be overridden through ``hyperparams``).
#: PPO: 8 envs x 256 steps = 2,048 steps per rollout, 10 epochs of minibatches of 256 (SB3's
#: n_steps of 2,048 per env would update 8x less often for the same budget); gamma 0.99 looks
#: 1 s ahead at dt = 0.01 s, the pendulum's time scale (open-loop pole at 5.45 1/s); the learning
#: rate decays linearly to 0 ("linear:3e-4"), so the run ends on a settled policy.
#: SAC: SB3's defaults with a smaller buffer (the episodes are short and alike).
DEFAULT_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {
        "n_steps": 256,
        "batch_size": 256,
        "n_epochs": 10,
        "learning_rate": "linear:3e-4",
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
    },
    "sac": {
        "learning_rate": 3e-4,
        "buffer_size": 300_000,
        "batch_size": 256,
        "learning_starts": 1_000,
        "gamma": 0.99,
        "tau": 0.005,
        "train_freq": 1,
        "gradient_steps": 1,
    },
}
#: Sub-envs per algorithm: PPO wants many parallel rollouts, SAC one transition per gradient step.
DEFAULT_N_ENVS = {"ppo": 8, "sac": 1}

#: Columns of ``DIR/progress.csv``: statistics of the episodes that ended since the previous row.
PROGRESS_COLUMNS = ("timesteps", "episodes", "ep_return_mean", "ep_length_mean", "wall_s")


def _sb3():
    """stable_baselines3, or the error saying what to install."""
    try:
        import stable_baselines3
        import stable_baselines3.common.vec_env  # noqa: F401
    except ImportError as e:
        raise gym.error.DependencyNotInstalled(
            'RL training and evaluation need stable-baselines3 (and torch): pip install "servo-pendulum[rl]"'
        ) from e
    return stable_baselines3


def _algo_class(algo: str):
    sb3 = _sb3()
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}: expected one of {', '.join(ALGOS)}")
    return {"ppo": sb3.PPO, "sac": sb3.SAC}[algo]


def _check_kind(kind: str, model) -> None:
    if kind not in KINDS:
        raise ValueError(f"unknown env {kind!r}: expected 'true' (the plant) or 'surrogate' (a NARX model)")
    if kind == "surrogate" and model is None:
        raise ValueError(
            "the surrogate env needs a model: a NarxModel or the .npz written by 'servo-pendulum train' "
            "(e.g. runs/train/model.npz)"
        )
    if kind == "true" and model is not None:
        raise ValueError("a model only applies to the surrogate env; the true env simulates the plant")


def make_sb3_env(
    kind: str,
    n_envs: int,
    *,
    model=None,
    seed: int | None = 0,
    reward: str = DEFAULT_REWARD,
    **env_kwargs: Any,
):
    """``n_envs`` sub-envs of the plant (``kind="true"``) or of a surrogate as one SB3 ``VecEnv``.

    Actions are in [-1, 1] (times ``max_voltage`` volts), observations the float32 state
    ``[x m, x_dot m/s, theta rad, theta_dot rad/s]``; episodes end as in ``ServoPendulum-v0``
    (and, on the surrogate, when the model leaves its training domain: a truncation with
    ``infos[i]["out_of_domain"]``). Sub-env ``i`` is seeded ``seed + i`` at the first reset.
    Wrapped in ``VecMonitor``: ``infos[i]["episode"]`` has each ended episode's return and length.

    ``model``: a ``NarxModel`` or the path of one (the surrogate only); ``env_kwargs`` go to the
    env (``controller``, ``max_voltage``, ``x_limit``, ..., or physical parameters for the plant).
    """
    _sb3()
    from stable_baselines3.common.vec_env import VecMonitor

    _check_kind(kind, model)
    if n_envs < 1:
        raise ValueError(f"n_envs must be positive, got {n_envs}")
    if kind == "true":
        from servo_pendulum.envs import ServoPendulumSB3VecEnv

        venv = ServoPendulumSB3VecEnv(n_envs, normalize_actions=True, reward=reward, **env_kwargs)
    else:
        from servo_pendulum.envs.surrogate import _load_model

        from servo_pendulum.envs import ServoPendulumSB3VecEnv

        # The surrogate's native batch: every sub-env in one Rust call, as for the plant.
        venv = ServoPendulumSB3VecEnv(n_envs, model=_load_model(model), normalize_actions=True, reward=reward,
                                      **env_kwargs)
    venv.seed(seed)
    return VecMonitor(venv)


# Training ---------------------------------------------------------------------------------------


def _progress_callback(path: Path, total: int, log_every: int, progress: bool):
    """Writes ``progress.csv`` rows every ``log_every`` steps and drives a tqdm bar."""
    from stable_baselines3.common.callbacks import BaseCallback

    class ProgressCSV(BaseCallback):
        def _on_training_start(self) -> None:
            self._file = open(path, "w", newline="")
            self._writer = csv.writer(self._file)
            self._writer.writerow(PROGRESS_COLUMNS)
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
            self._writer.writerow(
                [self.num_timesteps, self._episodes, f"{ret:.6g}", f"{length:.6g}",
                 f"{time.perf_counter() - self._start:.3f}"]
            )
            self._file.flush()
            self._returns.clear()
            self._lengths.clear()
            if self._bar is not None and self._last_mean is not None:
                self._bar.set_postfix(ep_return=f"{self._last_mean[0]:.1f}", ep_length=f"{self._last_mean[1]:.0f}")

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
            self._file.close()

    return ProgressCSV()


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
    progress: bool = True,
    log_every: int | None = None,
    torch_threads: int = 1,
    plot: bool = True,
    verbose: int = 0,
    **env_kwargs: Any,
) -> TrainResult:
    """Train a PPO or SAC ``MlpPolicy`` for ``steps`` env steps on ``kind`` ("true" or "surrogate").

    Writes to ``out``:

    - ``policy.zip``: the SB3 model (``PPO.load`` / ``SAC.load``);
    - ``vecnormalize.pkl``: the observation statistics when ``normalize_obs`` (SB3's
      ``VecNormalize``; :func:`load_policy` applies them);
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
    """
    cls = _algo_class(algo)
    import torch
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    _check_kind(kind, model)
    if steps < 1:
        raise ValueError(f"steps must be positive, got {steps}")
    n_envs = DEFAULT_N_ENVS[algo] if n_envs is None else int(n_envs)
    params = dict(DEFAULT_HYPERPARAMS[algo])
    unknown = set(hyperparams or {}) - set(_accepted_hyperparams(cls))
    if unknown:
        raise ValueError(f"unknown {algo.upper()} hyperparameter(s): {', '.join(sorted(unknown))}")
    params.update(hyperparams or {})
    sb3_params = {k: _schedule(v) if k in ("learning_rate", "clip_range") else v for k, v in params.items()}
    model_path = None if model is None or not isinstance(model, (str, os.PathLike)) else str(Path(model).resolve())

    out = Path(out)
    venv = make_sb3_env(kind, n_envs, model=model, seed=seed, reward=reward, **env_kwargs)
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
        agent.learn(total_timesteps=steps, callback=callback)
        wall = time.perf_counter() - start
        agent.save(out / "policy.zip")
        if normalize_obs:
            venv.save(str(out / "vecnormalize.pkl"))
    finally:
        torch.set_num_threads(previous_threads)
        venv.close()
    import stable_baselines3

    run = {
        "env": kind,
        "model": model_path,
        "algo": algo,
        "steps": int(steps),
        "num_timesteps": int(agent.num_timesteps),
        "seed": int(seed),
        "n_envs": n_envs,
        "reward": reward,
        "normalize_obs": bool(normalize_obs),
        "hyperparameters": params,
        "env_kwargs": {k: v for k, v in env_kwargs.items()},
        "torch_threads": int(torch_threads),
        "wall_s": wall,
        "steps_per_s": agent.num_timesteps / wall if wall > 0 else float("nan"),
        "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
                     "gymnasium": gym.__version__},
    }
    (out / "run.json").write_text(json.dumps(run, indent=2, default=str) + "\n")
    if plot:
        plot_returns(out / "progress.csv", out / "returns.png", title=f"{algo.upper()} on the {kind} env, {reward} reward")
    return TrainResult(out, out / "policy.zip", out / "progress.csv", run, agent)


def _schedule(value):
    """``"linear:3e-4"``: from 3e-4 at the start down to 0 at the end (SB3 passes the fraction of the
    run remaining); a number stays constant. Strings keep ``run.json`` readable."""
    if isinstance(value, str):
        head, _, number = value.partition(":")
        try:
            start = float(number)
        except ValueError:
            start = float("nan")
        if head != "linear" or not math.isfinite(start):
            raise ValueError(f"a schedule is a number or 'linear:START', got {value!r}")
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


# Policies and evaluation ------------------------------------------------------------------------


@dataclass
class Policy:
    """Maps a batch of observations (n, 4) to actions (n, 1) in [-1, 1] (times max_voltage volts).

    ``vecnormalize``: the observation statistics the policy was trained with, applied by
    :func:`evaluate` before ``act``; ``reward`` and ``model``: what it was trained with (if known).
    """

    name: str
    act: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    vecnormalize: Path | None = None
    reward: str | None = None
    model: str | None = None
    run: dict[str, Any] | None = field(default=None, repr=False)


def lsvf_policy(preset: str = "paper", max_voltage: float | None = None, **overrides: float) -> Policy:
    """The reference controller: ``V = -K s`` with the pole-placement gain of :func:`servo_pendulum.envs.lsvf_gain`
    (poles -2+-2j, -6, -8 1/s), acting on the observed state; saturated at ``max_voltage`` like any action."""
    from servo_pendulum.envs import PRESETS, lsvf_gain

    gain = np.asarray(lsvf_gain(preset, **overrides), dtype=np.float64)
    volts = float(PRESETS[preset].max_voltage if max_voltage is None else max_voltage)

    def act(obs: np.ndarray) -> np.ndarray:
        return np.clip(-(np.asarray(obs, np.float64) @ gain) / volts, -1.0, 1.0)[:, None].astype(np.float32)

    return Policy("LSVF (pole placement)", act)


def _policy_file(path: str | os.PathLike) -> Path:
    path = Path(path)
    if path.is_dir():
        path = path / "policy.zip"
    if not path.exists():
        raise FileNotFoundError(f"no policy at {path} (expected the policy.zip written by 'servo-pendulum rl train')")
    return path


def _guess_algo(path: Path) -> str:
    """The algorithm of an SB3 zip without a run.json: its saved policy class names it."""
    try:
        with zipfile.ZipFile(path) as z:
            data = z.read("data").decode("utf-8", "replace")
    except (zipfile.BadZipFile, KeyError) as e:
        raise ValueError(f"{path} is not a stable-baselines3 policy (.zip): {e}") from None
    for algo in ALGOS:
        if f"stable_baselines3.{algo}" in data:
            return algo
    raise ValueError(f"{path}: cannot tell the algorithm (not PPO or SAC); its run.json is missing")


def load_policy(path: str | os.PathLike) -> Policy:
    """A policy saved by :func:`train`: ``DIR`` or ``DIR/policy.zip``, with ``DIR/run.json`` and
    ``DIR/vecnormalize.pkl`` when present. Actions are deterministic (the policy's mean)."""
    _sb3()
    path = _policy_file(path)
    run_file = path.parent / "run.json"
    run = json.loads(run_file.read_text()) if run_file.exists() else None
    algo = run["algo"] if run is not None else _guess_algo(path)
    agent = _algo_class(algo).load(path, device="cpu")
    stats = path.parent / "vecnormalize.pkl"

    def act(obs: np.ndarray) -> np.ndarray:
        actions, _ = agent.predict(obs, deterministic=True)
        return actions

    name = f"{algo.upper()} ({run['env']} env)" if run is not None else f"{algo.upper()} ({path})"
    return Policy(name, act, stats if stats.exists() else None, run and run.get("reward"), run and run.get("model"), run)


@dataclass
class Evaluation:
    """Per-episode results of :func:`evaluate`: episode ``i`` started from a reset seeded ``seed + i``."""

    label: str
    kind: str
    seed: int
    reward: str
    returns: np.ndarray  # (episodes,) undiscounted return
    lengths: np.ndarray  # (episodes,) steps, at most max_steps
    out_of_domain: np.ndarray  # (episodes,) bool: cut because the surrogate left its domain
    max_steps: int
    rms_voltage: np.ndarray  # (episodes,) RMS of the applied (saturated) voltage [V]
    max_abs_x: np.ndarray  # (episodes,) largest |x| of the cart [m]

    @property
    def episodes(self) -> int:
        return len(self.lengths)

    @property
    def full_fraction(self) -> float:
        """Fraction of episodes that lasted the whole ``max_steps`` (10 s at dt = 0.01 s)."""
        return float(np.mean(self.lengths >= self.max_steps))

    def summary(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "env": self.kind,
            "episodes": self.episodes,
            "seed": self.seed,
            "reward": self.reward,
            "length_mean": float(self.lengths.mean()),
            "length_std": float(self.lengths.std()),
            "return_mean": float(self.returns.mean()),
            "return_std": float(self.returns.std()),
            "full_fraction": self.full_fraction,
            "out_of_domain": int(self.out_of_domain.sum()),
            "max_steps": self.max_steps,
            "rms_voltage_mean": float(self.rms_voltage.mean()),
            "max_abs_x_mean": float(self.max_abs_x.mean()),
        }

    def to_json(self) -> dict[str, Any]:
        return {**self.summary(), "returns": self.returns.tolist(), "lengths": self.lengths.tolist(),
                "out_of_domain_episodes": np.flatnonzero(self.out_of_domain).tolist(),
                "rms_voltage": self.rms_voltage.tolist(), "max_abs_x": self.max_abs_x.tolist()}


def evaluate(
    policy: str | os.PathLike | Policy,
    kind: str,
    episodes: int = 20,
    seed: int = 0,
    *,
    model=None,
    reward: str | None = None,
    label: str | None = None,
    **env_kwargs: Any,
) -> Evaluation:
    """Run ``episodes`` seeded episodes of ``policy`` on ``kind`` and return their returns and lengths.

    ``policy``: the path of a trained policy (``DIR`` or ``DIR/policy.zip``), ``"lsvf"`` for the
    reference controller, or a :class:`Policy`. Actions are deterministic; episode ``i`` starts from
    a reset seeded ``seed + i``, so a call repeats exactly. The episodes run side by side as one
    :func:`make_sb3_env` batch (the same envs as training). ``reward``: default the policy's
    training reward (:data:`DEFAULT_REWARD` for the LSVF). ``model``: the surrogate (``kind="surrogate"``).
    """
    _sb3()
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(policy, Policy):
        pol = policy
    elif isinstance(policy, str) and policy == "lsvf":
        pol = lsvf_policy(**{k: env_kwargs[k] for k in ("max_voltage",) if k in env_kwargs})
    else:
        pol = load_policy(policy)
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}")
    reward = reward or pol.reward or DEFAULT_REWARD
    venv = make_sb3_env(kind, episodes, model=model, seed=seed, reward=reward, **env_kwargs)
    act = pol.act
    if pol.vecnormalize is not None:
        # The training statistics, frozen; the envs are stepped unwrapped so that x stays in metres.
        stats = VecNormalize.load(str(pol.vecnormalize), venv)
        stats.training = False
        act = lambda obs: pol.act(stats.normalize_obs(obs))  # noqa: E731
    spec = gym.spec("ServoPendulum-v0" if kind == "true" else "ServoPendulumSurrogate-v0")
    max_steps = int(spec.max_episode_steps or 0)

    returns = np.zeros(episodes)
    lengths = np.zeros(episodes, dtype=np.int64)
    ended = np.zeros(episodes, dtype=bool)
    out_of_domain = np.zeros(episodes, dtype=bool)
    volts_squared = np.zeros(episodes)
    obs = venv.reset()
    max_abs_x = np.abs(obs[:, 0]).astype(np.float64)
    # Each sub-env's first episode is one evaluation episode; ended sub-envs run on (autoreset) unused.
    while not ended.all():
        obs, rewards, dones, infos = venv.step(act(obs))
        live = ~ended
        returns[live] += rewards[live]
        lengths[live] += 1
        volts_squared[live] += np.array([infos[i]["voltage"] for i in np.flatnonzero(live)]) ** 2
        x = np.abs(obs[:, 0]).astype(np.float64)
        for i in np.flatnonzero(dones & live):
            ended[i] = True
            out_of_domain[i] = "out_of_domain" in infos[i]
            x[i] = abs(float(infos[i]["terminal_observation"][0]))  # obs[i] is already the next start
        max_abs_x[live] = np.maximum(max_abs_x[live], x[live])
    venv.close()
    return Evaluation(label or pol.name, kind, int(seed), reward, returns, lengths, out_of_domain, max_steps,
                      np.sqrt(volts_squared / lengths), max_abs_x)


def markdown_table(evaluations: list[Evaluation]) -> str:
    """One row per evaluation: mean +- std episode length and return, fraction held to the limit,
    episodes cut out of the surrogate's domain, and episode means of the RMS voltage and largest |x|."""
    lines = [
        "| policy | evaluated on | episodes | length [steps] | return | held 10 s | out of domain | RMS V [V] | max abs x [m] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e in evaluations:
        s = e.summary()
        lines.append(
            f"| {e.label} | {e.kind} | {e.episodes} | {s['length_mean']:.1f} ± {s['length_std']:.1f} | "
            f"{s['return_mean']:.1f} ± {s['return_std']:.1f} | {100 * e.full_fraction:.1f} % | "
            + (str(s["out_of_domain"]) if e.kind == "surrogate" else "-")
            + f" | {s['rms_voltage_mean']:.1f} | {s['max_abs_x_mean']:.3f} |"
        )
    return "\n".join(lines) + "\n"


# Plots ------------------------------------------------------------------------------------------


def plot_returns(progress_csv: str | os.PathLike, path: str | os.PathLike, title: str = "") -> None:
    """Mean episode return and length against training steps, from ``progress.csv``."""
    from servo_pendulum.plots import _pyplot

    plt = _pyplot()
    data = read_progress(progress_csv)
    keep = np.isfinite(data["ep_return_mean"])
    steps = data["timesteps"][keep]
    # A row holds few episodes once they last 1000 steps: smooth over about 1/50 of the run,
    # weighting each row by its number of episodes.
    counts = np.diff(data["episodes"], prepend=0.0)[keep]
    window = max(1, len(steps) // 50)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True, constrained_layout=True)
    for ax, column, color, ylabel in ((top, "ep_return_mean", "tab:blue", "episode return (mean)"),
                                      (bottom, "ep_length_mean", "tab:green", "episode length [steps]")):
        values = data[column][keep]
        if window > 1:  # the raw rows faint behind their smoothed curve
            ax.plot(steps, values, lw=0.6, color=color, alpha=0.35)
        else:  # a short run: the rows themselves are the curve
            ax.plot(steps, values, lw=1.2, color=color, marker="o", ms=3)
        if window > 1:
            kernel = np.ones(window)
            smooth = np.convolve(values * counts, kernel)[: len(values)] / np.convolve(counts, kernel)[: len(values)]
            ax.plot(steps, smooth, lw=1.4, color=color, label=f"weighted mean of {window} rows")
            ax.legend(loc="lower right", fontsize=8)
        ax.set_ylabel(ylabel)
    bottom.set_xlabel("training steps")
    if title:
        top.set_title(title)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_evaluations(evaluations: list[Evaluation], path: str | os.PathLike) -> None:
    """Box plots of episode length and return, one box per evaluation."""
    from servo_pendulum.plots import _pyplot

    plt = _pyplot()
    labels = [f"{e.label}\non {e.kind}" for e in evaluations]
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 2.6 * len(evaluations) + 2), 4.2), constrained_layout=True)
    for ax, what, ylabel in ((axes[0], "lengths", "episode length [steps]"), (axes[1], "returns", "episode return")):
        ax.boxplot([getattr(e, what) for e in evaluations], showmeans=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, axis="y")
    episodes = ", ".join(sorted({str(e.episodes) for e in evaluations}))
    fig.suptitle(f"{episodes} seeded episodes each (deterministic actions)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


__all__ = [
    "ALGOS",
    "DEFAULT_HYPERPARAMS",
    "DEFAULT_N_ENVS",
    "DEFAULT_REWARD",
    "KINDS",
    "PROGRESS_COLUMNS",
    "Evaluation",
    "Policy",
    "TrainResult",
    "evaluate",
    "load_policy",
    "lsvf_policy",
    "make_sb3_env",
    "markdown_table",
    "plot_evaluations",
    "plot_returns",
    "read_progress",
    "train",
]
