"""The native vector env pickled, rendered, wrapped and sent to worker processes."""

import copy
import functools
import multiprocessing
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from vector_helpers import make_vec, run_side_by_side

import servo_pendulum.envs  # noqa: F401  (registers the env)
from servo_pendulum.envs import ServoPendulumVectorEnv

# --- pickling, rendering, wrappers, workers -----------------------------------------------------


@pytest.mark.parametrize("clone", [lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy])
def test_pickle_and_deepcopy_mid_episode_continue_identically(clone):
    envs = make_vec(5, randomize={"M": 0.3}, controller="lsvf", max_episode_steps=30, render_mode="rgb_array")
    envs.reset(seed=13)
    rng = np.random.default_rng(1)
    for _ in range(47):  # mid-episode, with some sub-envs due to autoreset next step
        envs.step(rng.uniform(-20, 20, (5, 1)).astype(np.float32))
    twin = clone(envs)
    assert twin.core is not envs.core
    for _ in range(80):
        act = rng.uniform(-20, 20, (5, 1)).astype(np.float32)
        assert data_equivalence(envs.step(act), twin.step(act), exact=True)
    assert data_equivalence(envs.params, twin.params, exact=True)
    assert np.array_equal(envs.render()[0], twin.render()[0])


def test_rgb_array_renders_the_chosen_sub_envs():
    envs = make_vec(3, render_mode="rgb_array", render_envs=(0, 2))
    envs.reset(options={"state": [[0.0, 0, 0.1, 0], [0.0, 0, 0, 0], [0.3, 0, -0.1, 0]]})
    frames = envs.render()
    assert isinstance(frames, tuple) and len(frames) == 2
    assert all(f.shape == (400, 600, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])
    assert len(make_vec(3, render_mode="rgb_array", render_envs=range(3)).render_envs) == 3
    with pytest.warns(UserWarning, match="render_mode"):
        assert make_vec(2).render() is None


def test_gymnasium_vector_wrappers_accept_it():
    envs = gym.wrappers.vector.RecordEpisodeStatistics(make_vec(4, autoreset_mode="same_step"))
    envs = gym.wrappers.vector.DictInfoToList(envs)
    envs.reset(seed=0)
    for _ in range(80):
        _, _, _, _, infos = envs.step(np.full((4, 1), 24.0, np.float32))
    assert isinstance(infos, list) and len(infos) == 4 and "voltage" in infos[0]
    norm = gym.wrappers.vector.NormalizeObservation(make_vec(4))
    norm.reset(seed=0)
    obs, *_ = norm.step(np.zeros((4, 1), np.float32))
    assert obs.shape == (4, 4)


def _make_in_worker(factory):
    """Run in a spawned process: build from the pickled factory, step, return what came out."""
    envs = factory()
    envs.reset(seed=3)
    for _ in range(10):
        obs, *_ = envs.step(np.full((envs.num_envs, 1), 2.0, np.float32))
    return obs, envs.params["M"]


def test_factories_pickle_into_spawned_worker_processes():
    factory = functools.partial(ServoPendulumVectorEnv, 3, M=[1.0, 1.2, 1.4], randomize={"Bm": 0.1})
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        obs, m = pool.apply(_make_in_worker, (factory,))
    local_obs, local_m = _make_in_worker(factory)
    np.testing.assert_array_equal(obs, local_obs)
    np.testing.assert_array_equal(m, [1.0, 1.2, 1.4])


def test_default_single_env_agrees_to_rounding_and_portable_one_exactly():
    """With libm's sine and cosine (the default) a single env differs from its sub-env only by
    rounding; with portable_trig it is the same bits."""
    vec = make_vec(1, controller="lsvf")
    libm = gym.make("ServoPendulum-v0", controller="lsvf")
    portable = gym.make("ServoPendulum-v0", controller="lsvf", portable_trig=True)
    assert not libm.unwrapped._core.portable_trig and portable.unwrapped._core.portable_trig
    vec.reset(seed=3), libm.reset(seed=3), portable.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = rng.uniform(-5, 5, (1, 1)).astype(np.float32)
        vec.step(a), libm.step(a[0]), portable.step(a[0])
    np.testing.assert_array_equal(vec.states[0], portable.unwrapped.state)
    np.testing.assert_allclose(vec.states[0], libm.unwrapped.state, rtol=1e-12, atol=1e-14)
    assert pickle.loads(pickle.dumps(portable.unwrapped))._core.portable_trig


def test_async_vector_env_of_single_envs_matches():
    asynchronous = gym.make_vec("ServoPendulum-v0", num_envs=2, vectorization_mode="async", portable_trig=True)
    try:
        run_side_by_side(asynchronous, make_vec(2), 60, seed=6, low=-10.0, high=10.0)
    finally:
        asynchronous.close()
