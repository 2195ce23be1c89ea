"""ServoPendulumSurrogate-v0's native vector form and the SB3 adapter over it."""

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum.envs import ServoPendulumSurrogateVectorEnv


def make_vec(model, n, **kwargs):
    return gym.make_vec(
        "ServoPendulumSurrogate-v0", num_envs=n, vectorization_mode="vector_entry_point", model=model, **kwargs
    )


def singles(model, n, autoreset_mode=AutoresetMode.NEXT_STEP, **kwargs):
    """SyncVectorEnv of n single surrogate envs (TimeLimit included): the reference. With the
    portable tanh, the vector env's SIMD lanes' arithmetic, which makes each its sub-env's twin."""
    kwargs.setdefault("portable_trig", True)
    return SyncVectorEnv(
        [lambda: gym.make("ServoPendulumSurrogate-v0", model=model, **kwargs) for _ in range(n)],
        autoreset_mode=autoreset_mode,
    )


def side_by_side(a, b, steps, seed, high=40.0):
    """Same seed and actions into both; every returned value equal. Counts ends and domain exits."""
    assert data_equivalence(a.reset(seed=seed), b.reset(seed=seed), exact=True)
    rng = np.random.default_rng(seed)
    ends = exits = 0
    for k in range(steps):
        act = rng.uniform(-high, high, (a.num_envs, 1)).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        assert data_equivalence(ra, rb, exact=True), f"step {k}:\n{ra}\n{rb}"
        ends += int((ra[2] | ra[3]).sum())
        info = ra[4].get("final_info", ra[4])
        exits += int(info.get("_out_of_domain", np.zeros(1, bool)).sum())
    return ends, exits


def test_make_vec_uses_the_native_batch_with_the_single_envs_spaces(surrogate_model):
    envs = make_vec(surrogate_model, 3)
    assert isinstance(envs, ServoPendulumSurrogateVectorEnv)
    single = gym.make("ServoPendulumSurrogate-v0", model=surrogate_model)
    assert envs.single_observation_space == single.observation_space
    assert envs.single_action_space == single.action_space
    assert envs.max_episode_steps == 1000 and envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_trajectories_equal_n_single_surrogate_envs_domain_exits_included(surrogate_model, mode):
    # +-48 V amplifier, +-30 V actions: some steps leave the model's +-28.8 V domain, others fall.
    kwargs = dict(max_voltage=48.0, reward="quadratic")
    with pytest.warns(UserWarning, match="voltage domain"):
        ref = singles(surrogate_model, 5, mode, **kwargs)
    ours = make_vec(surrogate_model, 5, autoreset_mode=mode, **kwargs)
    ends, exits = side_by_side(ours, ref, 300, seed=4, high=30.0)
    assert exits > 5 and ends > exits, (ends, exits)


def test_closed_loop_runs_equal_single_envs_and_are_truncated_at_the_limit(surrogate_model):
    ours = make_vec(surrogate_model, 19, controller="lsvf", max_episode_steps=60)  # 16 lanes and 3
    ref = SyncVectorEnv(
        [
            lambda: gym.make(
                "ServoPendulumSurrogate-v0",
                model=surrogate_model,
                controller="lsvf",
                max_episode_steps=60,
                portable_trig=True,
            )
            for _ in range(19)
        ]
    )
    ends, exits = side_by_side(ours, ref, 200, seed=9, high=3.0)
    assert ends >= 8  # 4 sub-envs x 200 steps / 60-step limit, whatever else ended them


def test_a_default_single_env_agrees_with_its_sub_env_to_rounding(surrogate_model):
    """libm's tanh against the lanes' portable one: within 5.6e-16 per value, 1e-12 after 300 steps."""
    envs = make_vec(surrogate_model, 3, controller="lsvf", max_episode_steps=None)
    single = gym.make("ServoPendulumSurrogate-v0", model=surrogate_model, controller="lsvf").unwrapped
    envs.reset(seed=5)
    single.reset(seed=6)  # sub-env 1
    rng = np.random.default_rng(1)
    for _ in range(300):
        act = rng.uniform(-3, 3, (3, 1)).astype(np.float32)
        envs.step(act)
        single.step(act[1])
        np.testing.assert_allclose(envs.states[1], single.state, rtol=0, atol=1e-12)


def test_an_exit_is_explained_in_info_and_the_sub_env_stays_put(surrogate_model):
    envs = make_vec(surrogate_model, 2, max_voltage=48.0, autoreset_mode="disabled")
    envs.reset(seed=0)
    before = envs.states
    obs, reward, terminated, truncated, info = envs.step(np.array([[0.0], [40.0]], np.float32))
    assert list(truncated) == [False, True] and reward[1] == 0.0 and not terminated.any()
    assert info["_out_of_domain"].tolist() == [False, True] and info["out_of_domain"][0] is None
    assert "applied voltage 40.000000 V is outside the model's domain" in info["out_of_domain"][1]
    np.testing.assert_array_equal(envs.states[1], before[1])
    assert info["time"][1] == 0.0


def test_learned_models_refuse_physical_parameters_and_bad_starts(surrogate_model):
    with pytest.raises(TypeError, match="no physical parameters"):
        make_vec(surrogate_model, 2, Bm=0.06)
    with pytest.raises(TypeError, match="randomize does not apply"):
        make_vec(surrogate_model, 2, randomize={"Bm": 0.1})
    envs = make_vec(surrogate_model, 2)
    envs.reset(seed=1)
    before = envs.delay_lines
    with pytest.raises(ValueError, match="sub-env 1: the start is outside the model's domain"):
        envs.reset(options={"state": np.array([[0.0] * 4, [0.4, 0, 0, 0]])})
    np.testing.assert_array_equal(envs.delay_lines, before)
    with pytest.raises(AttributeError, match="no physical parameters"):
        envs.params  # noqa: B018


@pytest.mark.parametrize("clone", ["pickle", "deepcopy"])
def test_pickle_and_deepcopy_mid_episode_continue_identically(surrogate_model, clone):
    envs = make_vec(surrogate_model, 3, controller="lsvf", max_episode_steps=40, render_mode="rgb_array")
    envs.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(25):
        envs.step(rng.uniform(-5, 5, (3, 1)).astype(np.float32))
    twin = pickle.loads(pickle.dumps(envs)) if clone == "pickle" else copy.deepcopy(envs)
    for _ in range(60):
        act = rng.uniform(-5, 5, (3, 1)).astype(np.float32)
        assert data_equivalence(envs.step(act), twin.step(act), exact=True)
    assert [f.shape for f in twin.render()] == [(400, 600, 3)] * 3  # one per sub-env (render_envs=None)


def test_sb3_adapter_over_the_surrogate_batch(surrogate_model):
    pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in the test extra")
    from stable_baselines3 import PPO

    from servo_pendulum.envs import ServoPendulumSB3VecEnv

    venv = ServoPendulumSB3VecEnv(4, model=surrogate_model, max_voltage=48.0)
    venv.reset()
    # Full-scale actions: 48 V leaves the +-28.8 V domain at once.
    venv.step_async(np.ones((4, 1), np.float32))
    obs, reward, dones, infos = venv.step_wait()
    assert dones.all() and all("applied voltage" in i["out_of_domain"] for i in infos)
    assert all(i["TimeLimit.truncated"] and "terminal_observation" in i for i in infos)
    PPO("MlpPolicy", ServoPendulumSB3VecEnv(4, model=surrogate_model), n_steps=64, batch_size=64, n_epochs=1).learn(256)


def test_worker_processes_rebuild_the_surrogate_from_the_pickle(surrogate_model):
    """AsyncVectorEnv ships each env's factory, model included, to its own process."""
    asynchronous = gym.make_vec(
        "ServoPendulumSurrogate-v0",
        num_envs=2,
        vectorization_mode="async",
        model=surrogate_model,
        portable_trig=True,
        controller="lsvf",
    )
    try:
        side_by_side(asynchronous, make_vec(surrogate_model, 2, controller="lsvf"), 60, seed=6, high=5.0)
    finally:
        asynchronous.close()
    pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in the test extra")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env = make_vec_env(
        "ServoPendulumSurrogate-v0",
        n_envs=2,
        vec_env_cls=SubprocVecEnv,
        seed=0,
        env_kwargs={"model": surrogate_model},
        vec_env_kwargs={"start_method": "spawn"},
    )
    try:
        env.reset()
        obs, *_ = env.step(np.zeros((2, 1), np.float32))
        assert obs.shape == (2, 4) and np.all(np.isfinite(obs))
    finally:
        env.close()
