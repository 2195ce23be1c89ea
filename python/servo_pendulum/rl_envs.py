"""The shared pieces of :mod:`servo_pendulum.rl`: the envs a policy trains and runs on, the
algorithms and their defaults, and the stable-baselines3 import (first use only)."""

from __future__ import annotations

from typing import Any

from servo_pendulum.errors import ConfigError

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
    import gymnasium as gym  # here, not at the top: the CLI's parser reads this module's defaults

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
        raise ConfigError(f"unknown algorithm {algo!r}: expected one of {', '.join(ALGOS)}", "algo")
    return {"ppo": sb3.PPO, "sac": sb3.SAC}[algo]


def _check_kind(kind: str, model) -> None:
    if kind not in KINDS:
        raise ConfigError(f"unknown env {kind!r}: expected 'true' (the plant) or 'surrogate' (a NARX model)", "kind")
    if kind == "surrogate" and model is None:
        raise ConfigError(
            "the surrogate env needs a model: a NarxModel or the .npz written by 'servo-pendulum train' "
            "(e.g. runs/train/model.npz)",
            "model",
        )
    if kind == "true" and model is not None:
        raise ConfigError("a model only applies to the surrogate env; the true env simulates the plant", "model")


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
        raise ConfigError(f"n_envs must be positive, got {n_envs}", "n_envs")
    if kind == "true":
        from servo_pendulum.envs import ServoPendulumSB3VecEnv

        venv = ServoPendulumSB3VecEnv(n_envs, normalize_actions=True, reward=reward, **env_kwargs)
    else:
        from servo_pendulum.envs import ServoPendulumSB3VecEnv
        from servo_pendulum.envs.surrogate import _load_model

        # The surrogate's native batch: every sub-env in one Rust call, as for the plant.
        venv = ServoPendulumSB3VecEnv(
            n_envs, model=_load_model(model), normalize_actions=True, reward=reward, **env_kwargs
        )
    venv.seed(seed)
    return VecMonitor(venv)
