"""PPO from Ray RLlib on ServoPendulum-v0 (or the surrogate), with the native vector env on each
env runner.

    pip install "ray[rllib]"       # note: it pins gymnasium 1.2.2, which this package supports
    python examples/rllib_ppo.py [--iterations 5] [--model MODEL.npz]

RLlib's runners have not imported this package, so the env is named by module path
(``servo_pendulum.envs:ServoPendulum-v0``, which imports and registers it) and vectorised by its
own entry point (``gym_env_vectorize_mode="vector_entry_point"``: one native batch per runner).
``--model``: train on ``ServoPendulumSurrogate-v0`` with that model instead (it travels in
``env_config``). Actions are volts in +-24 V; RLlib's Gaussian policy starts with std 1, so the
first episodes are short (see the README's client table).
"""

from __future__ import annotations

import argparse


def config(model: str | None = None, envs_per_runner: int = 16, runners: int = 0):
    from ray.rllib.algorithms.ppo import PPOConfig

    env, env_config = "servo_pendulum.envs:ServoPendulum-v0", {}
    if model is not None:
        env, env_config = "servo_pendulum.envs:ServoPendulumSurrogate-v0", {"model": model}
    return (
        PPOConfig()
        .environment(env, env_config=env_config)
        .env_runners(
            num_env_runners=runners,
            num_envs_per_env_runner=envs_per_runner,
            gym_env_vectorize_mode="vector_entry_point",
        )
        .training(train_batch_size_per_learner=2048, minibatch_size=256, num_epochs=4)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=5, help="training iterations (2048 steps each)")
    parser.add_argument("--model", help="a surrogate model.npz: train on ServoPendulumSurrogate-v0")
    args = parser.parse_args()
    algo = config(args.model).build_algo()
    for i in range(args.iterations):
        result = algo.train()
        runners = result.get("env_runners", {})
        print(
            f"iteration {i + 1}: {runners.get('num_env_steps_sampled_lifetime', '?')} steps, "
            f"mean episode length {runners.get('episode_len_mean', float('nan')):.1f}"
        )
    algo.stop()


if __name__ == "__main__":
    main()
