"""One start-state generator: the single envs draw their starts in Rust from `np_random`'s PCG64
stream, bit for bit what `np_random.uniform(-0.05, 0.05, size=4)` drew, and leave `np_random`
where that draw would."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.seeding import np_random

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum import _native
from servo_pendulum.envs.surrogate import START_HALF_WIDTH
from servo_pendulum.errors import DataError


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


def _cores(surrogate_model):
    plain = gym.make("ServoPendulum-v0").unwrapped
    rig = gym.make("ServoPendulum-v0", rig="ip02").unwrapped
    surrogate = gym.make("ServoPendulumSurrogate-v0", model=surrogate_model).unwrapped
    return {"plain": plain, "rig": rig, "surrogate": surrogate}


def test_a_reset_from_raw_outputs_is_the_reset_from_the_generators_state(surrogate_model):
    """reset_draws (what reset uses: the next raw outputs of np_random) and reset_random (the
    generator's state read into Rust and back) make the same start; a rig reads one more output,
    its noise seed, which shows in the observation."""
    twins = _cores(surrogate_model)
    for name, env in _cores(surrogate_model).items():
        twin = twins[name]
        env.reset(seed=5)
        twin.reset(seed=5)
        expected_draws = 5 if name == "rig" else 4
        assert env._core.start_draws == expected_draws, name
        for _ in range(3):
            rng = twin.np_random.bit_generator.state
            expected, rng["state"]["state"] = twin._core.reset_random(rng["state"]["state"], rng["state"]["inc"])
            twin.np_random.bit_generator.state = rng
            obs, _ = env.reset()
            np.testing.assert_array_equal(obs, expected, err_msg=name)
            np.testing.assert_array_equal(env.state, twin.state, err_msg=name)
            assert env.np_random.bit_generator.state == twin.np_random.bit_generator.state, name


def test_reset_draws_refuses_the_wrong_number_of_outputs_and_keeps_the_episode(surrogate_model):
    for name, env in _cores(surrogate_model).items():
        env.reset(seed=1)
        before = env.state
        n = env._core.start_draws
        for bad in (np.zeros(n - 1, np.uint64), np.zeros(n + 1, np.uint64), np.zeros(2 * n, np.uint64)[::2]):
            with pytest.raises(DataError, match="draws") as caught:
                env._core.reset_draws(bad)
            assert caught.value.field == "draws", name
        np.testing.assert_array_equal(env.state, before, err_msg=name)


def test_an_np_random_that_is_not_pcg64_is_refused_by_name():
    env = gym.make("ServoPendulum-v0").unwrapped
    env.reset(seed=0)
    env.np_random = np.random.Generator(np.random.MT19937(0))
    with pytest.raises(TypeError, match="PCG64 bit generator.*MT19937"):
        env.reset()
