"""One start-state generator: the single envs draw their starts in Rust from `np_random`'s PCG64
stream, bit for bit what `np_random.uniform(-0.05, 0.05, size=4)` drew, and leave `np_random`
where that draw would."""

import gymnasium as gym
import numpy as np
from gymnasium.utils.seeding import np_random

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum import _native
from servo_pendulum.envs.surrogate import START_HALF_WIDTH


def test_single_env_starts_are_numpys_draws_and_advance_np_random():
    env = gym.make("ServoPendulum-v0").unwrapped
    reference, _ = np_random(123)
    env.reset(seed=123)
    for _ in range(3):  # the seeded start, then the stream continued
        expected = reference.uniform(-0.05, 0.05, size=4)
        np.testing.assert_array_equal(env.state, expected)
        assert env.np_random.bit_generator.state == reference.bit_generator.state
        env.reset()
    assert START_HALF_WIDTH == _native.START_HALF_WIDTH == 0.05


def test_surrogate_env_starts_come_from_the_same_generator(surrogate_model):
    env = gym.make("ServoPendulumSurrogate-v0", model=surrogate_model).unwrapped
    true = gym.make("ServoPendulum-v0").unwrapped
    for seed in (0, 7):
        np.testing.assert_array_equal(env.reset(seed=seed)[0], true.reset(seed=seed)[0])
        assert env.np_random.bit_generator.state == true.np_random.bit_generator.state
