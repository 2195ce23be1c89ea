"""The stable-baselines3 adapter of the native vector env (ServoPendulumSB3VecEnv)."""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum.envs  # noqa: F401  (registers the env)

# --- stable-baselines3 ----------------------------------------------------------------------------


@pytest.fixture
def sb3():
    return pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in the test extra")


def test_sb3_adapter_equals_dummy_vec_env_of_single_envs(sb3):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from servo_pendulum.envs import ServoPendulumSB3VecEnv

    n = 3
    ours = ServoPendulumSB3VecEnv(n, controller="lsvf", max_episode_steps=20)

    def single():
        # normalize_actions' documented scaling, a * max_voltage (in float64), on each single env.
        env = gym.make("ServoPendulum-v0", controller="lsvf", max_episode_steps=20, portable_trig=True)
        box = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        return gym.wrappers.TransformAction(env, lambda a: np.asarray(a, np.float64) * 24.0, box)

    ref = DummyVecEnv([single] * n)
    assert ours.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert ours.observation_space == ref.observation_space
    ours.seed(40)
    ref.seed(40)
    np.testing.assert_array_equal(ours.reset(), ref.reset())
    rng = np.random.default_rng(0)
    seen_end = False
    for _ in range(70):
        act = rng.uniform(-1.0, 4.0, (n, 1)).astype(np.float32)
        o1, r1, d1, i1 = ours.step(act)
        o2, r2, d2, i2 = ref.step(act)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        assert r1.dtype == np.float32 and d1.dtype == np.bool_
        for a, b in zip(i1, i2):
            assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
            assert (a["voltage"], a["time"]) == (b["voltage"], b["time"])
            if "terminal_observation" in b:
                seen_end = True
                np.testing.assert_array_equal(a["terminal_observation"], b["terminal_observation"])
            else:
                assert "terminal_observation" not in a
    assert seen_end


def test_sb3_adapter_api_details(sb3):
    from servo_pendulum.envs import ServoPendulumSB3VecEnv

    env = ServoPendulumSB3VecEnv(2, normalize_actions=False, M=[1.0, 1.5], render_mode="rgb_array")
    assert env.action_space == gym.spaces.Box(-24.0, 24.0, (1,), np.float32)
    assert env.get_attr("render_mode") == ["rgb_array", "rgb_array"]
    assert [p["M"] for p in env.get_attr("params")] == [1.0, 1.5]
    assert env.env_is_wrapped(gym.Wrapper) == [False, False]
    env.set_options({"state": [0.0, 0.0, 0.02, 0.0]})
    np.testing.assert_array_equal(env.reset(), np.float32([[0.0, 0.0, 0.02, 0.0]] * 2))
    assert env.reset_infos == [{"voltage": 0.0, "time": 0.0}] * 2
    assert env.render().shape == (400, 600, 3)
    with pytest.raises(NotImplementedError):
        env.env_method("reset")
    with pytest.raises(ValueError, match="all of them"):
        env.set_attr("render_envs", (1,), indices=[0])
    with pytest.raises(ValueError, match="autoreset_mode"):
        ServoPendulumSB3VecEnv(2, autoreset_mode="next_step")
    # The adapter pickles (e.g. with a saved VecNormalize) and continues identically.
    env.reset()
    twin = pickle.loads(pickle.dumps(env))
    act = np.full((2, 1), 3.0, np.float32)
    np.testing.assert_array_equal(env.step(act)[0], twin.step(act)[0])


def test_ppo_and_sac_learn_through_the_adapter_and_vec_normalize(sb3, tmp_path):
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from servo_pendulum.envs import ServoPendulumSB3VecEnv

    env = VecNormalize(VecMonitor(ServoPendulumSB3VecEnv(8, controller="lsvf", reward="quadratic")))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning about the action box, spaces or infos
        model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=512)
    assert model.num_timesteps >= 512
    assert env.obs_rms.count > 500
    model.save(tmp_path / "ppo")
    env.save(tmp_path / "vecnormalize.pkl")
    loaded = VecNormalize.load(tmp_path / "vecnormalize.pkl", ServoPendulumSB3VecEnv(8, controller="lsvf"))
    obs = loaded.reset()
    action, _ = PPO.load(tmp_path / "ppo", device="cpu").predict(obs, deterministic=True)
    assert action.shape == (8, 1)

    sac = SAC(
        "MlpPolicy",
        VecMonitor(ServoPendulumSB3VecEnv(2)),
        learning_starts=20,
        batch_size=32,
        buffer_size=1000,
        seed=0,
        device="cpu",
    )
    sac.learn(total_timesteps=100)
    assert sac.num_timesteps >= 100
    assert len(sac.ep_info_buffer) > 0  # episodes ended and were logged through terminal_observation


def test_sb3_subproc_vec_env_of_single_envs_works(sb3):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    env = make_vec_env(
        "ServoPendulum-v0", n_envs=2, vec_env_cls=SubprocVecEnv, seed=0, vec_env_kwargs={"start_method": "fork"}
    )
    try:
        obs = env.reset()
        for _ in range(5):
            obs, *_ = env.step(np.zeros((2, 1), np.float32))
        assert obs.shape == (2, 4)
    finally:
        env.close()
