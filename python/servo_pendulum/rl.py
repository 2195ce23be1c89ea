"""Reinforcement learning on the servo pendulum: stable-baselines3 policies trained on the true plant
or on a learned surrogate, evaluated on either, beside the LSVF as the reference controller.

    from servo_pendulum import rl

    run = rl.train("surrogate", model="runs/train/model.npz", algo="ppo", steps=500_000, out="runs/rl/a")
    on_plant = rl.evaluate(run.policy_path, "true", episodes=100, seed=1000)
    reference = rl.evaluate("lsvf", "true", episodes=100, seed=1000)
    print(on_plant.summary(), reference.summary())

What ``servo-pendulum rl train`` / ``rl eval`` run. Every policy acts in normalised units: an
action ``a`` in [-1, 1] is ``a * max_voltage`` volts (24 V on the paper rig), on both envs.

Every policy is a :class:`servo_pendulum.policy.Policy` (observations -> volts), as in
``servo-pendulum compare``. The code lives in :mod:`.rl_envs` (envs, algorithms, defaults),
:mod:`.rl_training`, :mod:`.rl_evaluation` and :mod:`.rl_plots`; this module gathers it.

stable-baselines3 and torch are imported on first use, so ``import servo_pendulum`` stays light;
without them every function here raises ``gymnasium.error.DependencyNotInstalled`` naming
``pip install "servo-pendulum[rl]"``.
"""

from __future__ import annotations

from servo_pendulum.policy import Policy

from .rl_envs import (
    ALGOS,
    DEFAULT_HYPERPARAMS,
    DEFAULT_N_ENVS,
    DEFAULT_REWARD,
    KINDS,
    PROGRESS_COLUMNS,
    make_sb3_env,
)
from .rl_evaluation import Evaluation, evaluate, load_policy, lsvf_policy, markdown_table
from .rl_plots import plot_evaluations, plot_returns
from .rl_training import TrainResult, read_progress, train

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
