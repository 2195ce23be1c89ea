"""Ray RLlib trains on both envs through their native vector entry point (examples/rllib_ppo.py's
config). Optional: it runs where Ray is installed (`pip install "ray[rllib]"`, which pins
gymnasium 1.2.2), and is skipped, saying so, elsewhere."""

import math
import os
import sys

import pytest

pytest.importorskip("ray.rllib", reason='Ray RLlib is not installed (pip install "ray[rllib]")')

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "examples"))

import rllib_ppo  # noqa: E402


@pytest.fixture(scope="module")
def ray_session():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.mark.parametrize("kind", ["plant", "surrogate"])
def test_one_ppo_iteration_on_each_env(ray_session, kind, surrogate_model, tmp_path):
    model = None
    if kind == "surrogate":
        model = str(tmp_path / "model.npz")
        surrogate_model.save(model)
    algo = (
        rllib_ppo.config(model, envs_per_runner=4)
        .training(train_batch_size_per_learner=256, minibatch_size=64, num_epochs=1)
        .build_algo()
    )
    try:
        result = algo.train()
    finally:
        algo.stop()
    runners = result["env_runners"]
    assert runners["num_env_steps_sampled_lifetime"] >= 256
    assert math.isfinite(runners["episode_len_mean"]) and runners["episode_len_mean"] > 1
