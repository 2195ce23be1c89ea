"""Helpers of the vector-env tests: the native batch by id, its reference (a SyncVectorEnv of
single envs), and a side-by-side run that compares every returned value."""

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import servo_pendulum.envs  # noqa: F401  (registers the env)


def make_vec(n, **kwargs):
    return gym.make_vec("ServoPendulum-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def singles(n, autoreset_mode=AutoresetMode.NEXT_STEP, per_env=None, **kwargs):
    """SyncVectorEnv of n gym.make single envs (TimeLimit included): the reference."""
    per_env = per_env or {}

    def factory(i):
        # portable_trig: the vector env's sine and cosine, which makes the single env its exact twin.
        return lambda: gym.make(
            "ServoPendulum-v0", portable_trig=True, **kwargs, **{k: v[i] for k, v in per_env.items()}
        )

    return SyncVectorEnv([factory(i) for i in range(n)], autoreset_mode=autoreset_mode)


def run_side_by_side(a, b, steps, seed, low=-24.0, high=24.0, n=None):
    """Same seed and random actions into two vector envs; every returned value must be equal."""
    n = n or a.num_envs
    assert data_equivalence(a.reset(seed=seed), b.reset(seed=seed), exact=True)
    rng = np.random.default_rng(seed)
    ends = truncations = 0
    for k in range(steps):
        act = rng.uniform(low, high, (n, 1)).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        assert data_equivalence(ra, rb, exact=True), f"step {k}:\n{ra}\n{rb}"
        ends += int(ra[2].sum())
        truncations += int(ra[3].sum())
    return ends, truncations
