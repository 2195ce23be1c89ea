"""The native vector env (ServoPendulumVectorEnv); its SB3 adapter in test_vector_sb3.py."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.seeding import np_random
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from vector_helpers import make_vec, run_side_by_side, singles

import servo_pendulum.envs  # noqa: F401  (registers the env)
from servo_pendulum.envs import ParameterError, ServoPendulumEnv, ServoPendulumVectorEnv, lsvf_gain

# --- registration, spaces, conventions ----------------------------------------------------------


def test_make_vec_uses_the_native_vector_env_with_the_registered_time_limit():
    envs = make_vec(3)
    assert isinstance(envs, ServoPendulumVectorEnv)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert envs.max_episode_steps == 1000 and envs.num_envs == 3
    assert envs.single_action_space == gym.spaces.Box(-24.0, 24.0, (1,), np.float32)
    assert envs.action_space.shape == (3, 1) and envs.observation_space.shape == (3, 4)
    assert envs.single_observation_space == ServoPendulumEnv().observation_space
    assert make_vec(2, max_episode_steps=7).max_episode_steps == 7
    same = make_vec(2, autoreset_mode=AutoresetMode.SAME_STEP)
    assert same.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert ServoPendulumVectorEnv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    # Without vectorization_mode, make_vec picks the vector entry point too.
    assert isinstance(gym.make_vec("ServoPendulum-v0", num_envs=2), ServoPendulumVectorEnv)


def test_fresh_float32_arrays_within_the_spaces():
    envs = make_vec(4)
    obs0, info = envs.reset(seed=0)
    assert obs0.dtype == np.float32 and obs0.shape == (4, 4) and envs.observation_space.contains(obs0)
    assert set(info) == {"voltage", "_voltage", "time", "_time"}
    previous = [obs0]
    for _ in range(60):
        obs, reward, terminated, truncated, info = envs.step(np.full((4, 1), 3.0, np.float32))
        assert obs.dtype == np.float32 and envs.observation_space.contains(obs)
        assert reward.dtype == np.float64 and terminated.dtype == np.bool_ and truncated.dtype == np.bool_
        assert info["voltage"].shape == (4,) and info["_voltage"].all()
        for arrays in previous:
            assert not np.shares_memory(obs, arrays)
        previous.append(obs)
        previous = previous[-3:]
    s1, s2 = envs.states, envs.states
    assert s1.dtype == np.float64 and not np.shares_memory(s1, s2)


def test_info_batches_the_single_envs_info():
    envs = make_vec(2, controller="lsvf")
    start = np.array([[0.01, 0.0, 0.02, 0.0], [0.0, 0.0, -0.2, 0.0]])
    envs.reset(options={"state": start})
    _, _, _, _, info = envs.step(np.array([[1.0], [-2.0]], np.float32))
    expected = np.clip(-start @ lsvf_gain() + [1.0, -2.0], -24.0, 24.0)
    np.testing.assert_allclose(info["voltage"], expected, rtol=1e-12)
    assert info["voltage"][1] == -24.0  # saturated
    np.testing.assert_array_equal(info["time"], [0.01, 0.01])
    assert info["_voltage"].all() and info["_time"].all()


def test_module_path_id_works_in_a_fresh_interpreter():
    """As a Ray RLlib worker makes it: by module-qualified id, nothing imported beforehand."""
    code = (
        "import gymnasium as gym; "
        "e = gym.make_vec('servo_pendulum.envs:ServoPendulum-v0', num_envs=3, vectorization_mode='vector_entry_point'); "
        "o, _ = e.reset(seed=1); print(type(e).__name__, o.shape, e.max_episode_steps)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ServoPendulumVectorEnv (3, 4) 1000"


# --- identity with single envs ------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"controller": "lsvf", "max_episode_steps": 40}, {"reward": "quadratic", "preset": "quanser-ip02"}],
)
def test_trajectories_equal_n_single_envs_next_step(kwargs):
    n = 5
    single_kwargs = {k: v for k, v in kwargs.items() if k != "max_episode_steps"}
    ref = singles(n, **single_kwargs)
    if "max_episode_steps" in kwargs:
        ref = SyncVectorEnv(
            [
                lambda: gym.make(
                    "ServoPendulum-v0",
                    max_episode_steps=kwargs["max_episode_steps"],
                    portable_trig=True,
                    **single_kwargs,
                )
            ]
            * n
        )
    ends, truncations = run_side_by_side(make_vec(n, **kwargs), ref, 400, seed=11, low=-6.0, high=6.0)
    assert ends + truncations > 10, "the run should include autoresets"
    if "max_episode_steps" in kwargs:
        assert truncations >= n


def test_trajectories_equal_n_single_envs_same_step_with_final_observations():
    n = 4
    ours = make_vec(n, autoreset_mode="same_step", max_episode_steps=45)
    ref = SyncVectorEnv(
        [lambda: gym.make("ServoPendulum-v0", max_episode_steps=45, portable_trig=True)] * n,
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    ends, truncations = run_side_by_side(ours, ref, 300, seed=3, low=-24.0, high=24.0)
    assert truncations > 0 and ends > 0


def test_per_sub_env_parameters_equal_single_envs_built_with_them():
    n = 4
    M = np.array([0.8, 1.0, 1.4, 2.0])
    Bm = [0.03, 0.05, 0.07, 0.09]
    ours = make_vec(n, M=M, Bm=Bm, controller="lsvf", Bp=0.001)
    ref = singles(n, per_env={"M": M, "Bm": Bm}, controller="lsvf", Bp=0.001)
    run_side_by_side(ours, ref, 300, seed=5, low=-15.0, high=15.0)
    np.testing.assert_array_equal(ours.params["M"], M)
    np.testing.assert_array_equal(ours.params["Bp"], [0.001] * n)
    # Each sub-env's LSVF gain was designed on its own parameters.
    np.testing.assert_allclose(ours.lsvf_gain[2], lsvf_gain(M=1.4, Bm=0.07, Bp=0.001))


def test_per_sub_env_parameters_change_the_dynamics():
    envs = make_vec(3, M=[1.0, 1.0, 5.0], Ki=[0.23, 0.4, 0.23])
    envs.reset(options={"state": [0.0, 0.0, 0.02, 0.0]})
    for _ in range(20):
        obs, *_ = envs.step(np.full((3, 1), 5.0, np.float32))
    assert obs[0, 1] != obs[1, 1] and obs[0, 1] != obs[2, 1] and obs[1, 1] > obs[0, 1]


def test_starts_are_the_single_envs_numpy_stream_for_any_seed():
    seeds = [0, 1, 7, 2**31, 2**32 + 5, 2**63 + 123, 2**64 - 4]
    envs = ServoPendulumVectorEnv(3)
    for seed in seeds:
        obs, _ = envs.reset(seed=seed)
        for i in range(3):
            rng, _ = np_random(seed + i)
            first = rng.uniform(-0.05, 0.05, size=4)
            np.testing.assert_array_equal(envs.states[i], first)
            np.testing.assert_array_equal(obs[i], first.astype(np.float32))


def test_threads_do_not_change_a_bit():
    kwargs = dict(controller="lsvf", max_episode_steps=30, M=np.linspace(0.8, 1.6, 37), randomize={"Bm": 0.2})
    one, two = ServoPendulumVectorEnv(37, threads=1, **kwargs), ServoPendulumVectorEnv(37, threads=2, **kwargs)
    two.core.parallel_min = 1
    assert two.core.threads == 2
    run_side_by_side(one, two, 100, seed=2, low=-20.0, high=20.0)
    np.testing.assert_array_equal(one.params["Bm"], two.params["Bm"])


# --- autoreset semantics, truncation ------------------------------------------------------------


def fall(envs, volts=24.0, limit=300):
    """Step until some sub-env terminates; returns that step's results."""
    for _ in range(limit):
        out = envs.step(np.full((envs.num_envs, 1), volts, np.float32))
        if out[2].any():
            return out
    raise AssertionError("nothing fell")


def test_next_step_autoreset_returns_the_new_start_with_zero_reward():
    envs = make_vec(2)
    envs.reset(seed=4)
    obs, reward, terminated, truncated, _ = fall(envs)
    i = int(np.flatnonzero(terminated)[0])
    assert abs(obs[i, 2]) > 0.21 or abs(obs[i, 0]) > 0.5
    obs, reward, terminated, truncated, info = envs.step(np.full((2, 1), 1e6, np.float32))  # action ignored
    rng, _ = np_random(4 + i)
    rng.uniform(-0.05, 0.05, size=4)
    second = rng.uniform(-0.05, 0.05, size=4)
    np.testing.assert_array_equal(envs.states[i], second)
    assert (reward[i], terminated[i], truncated[i], info["voltage"][i], info["time"][i]) == (
        0.0,
        False,
        False,
        0.0,
        0.0,
    )


def test_same_step_autoreset_reports_final_obs_and_info():
    envs = make_vec(3, autoreset_mode=AutoresetMode.SAME_STEP)
    envs.reset(seed=8)
    obs, reward, terminated, truncated, info = fall(envs)
    done = terminated | truncated
    assert np.array_equal(info["_final_obs"], done) and np.array_equal(info["_final_info"], done)
    for i in range(3):
        if done[i]:
            final = info["final_obs"][i]
            assert final.dtype == np.float32 and (abs(final[2]) > 0.21 or abs(final[0]) > 0.5)
            assert np.all(np.abs(obs[i]) <= 0.05)  # already the new episode's start
            assert info["final_info"]["voltage"][i] == 24.0 and info["final_info"]["time"][i] > 0
            assert info["voltage"][i] == 0.0 and info["time"][i] == 0.0
        else:
            assert info["final_obs"][i] is None


def test_disabled_autoreset_refuses_ended_sub_envs_until_reset_mask():
    envs = make_vec(2, autoreset_mode="disabled")
    envs.reset(seed=0)
    _, _, terminated, _, _ = fall(envs)
    before = envs.states
    with pytest.raises(ValueError, match="reset"):
        envs.step(np.zeros((2, 1), np.float32))
    np.testing.assert_array_equal(envs.states, before)
    obs, info = envs.reset(options={"reset_mask": terminated.copy()})
    np.testing.assert_array_equal(info["_voltage"], terminated)
    untouched = ~terminated
    np.testing.assert_array_equal(envs.states[untouched], before[untouched])
    envs.step(np.zeros((2, 1), np.float32))


def test_truncation_at_max_episode_steps():
    for limit in (1, 5, 1000):
        envs = make_vec(2, controller="lsvf", max_episode_steps=limit)
        envs.reset(options={"state": [0.0, 0.0, 0.01, 0.0]})
        for k in range(1, limit + 1):
            _, _, terminated, truncated, _ = envs.step(np.zeros((2, 1), np.float32))
            assert not terminated.any()
            assert truncated.all() == (k == limit) and truncated.any() == (k == limit)
    never = make_vec(1, controller="lsvf", max_episode_steps=None)
    never.reset(options={"state": [0.0, 0.0, 0.01, 0.0]})
    for _ in range(1100):
        assert not never.step(np.zeros((1, 1), np.float32))[3][0]


def test_reset_mask_and_per_sub_env_states():
    envs = make_vec(3)
    states = np.array([[0.0, 0.0, 0.01, 0.0], [0.1, 0.0, -0.02, 0.0], [0.0, 0.2, 0.0, 0.0]])
    obs, _ = envs.reset(options={"state": states})
    np.testing.assert_array_equal(envs.states, states)
    envs.step(np.zeros((3, 1), np.float32))
    mid = envs.states
    mask = np.array([False, True, False])
    obs, info = envs.reset(seed=9, options={"reset_mask": mask})
    rng, _ = np_random(9 + 1)
    np.testing.assert_array_equal(envs.states[1], rng.uniform(-0.05, 0.05, size=4))
    np.testing.assert_array_equal(envs.states[[0, 2]], mid[[0, 2]])
    np.testing.assert_array_equal(info["_time"], mask)


# --- randomisation ------------------------------------------------------------------------------


def test_randomisation_redraws_at_reset_in_range_and_repeats_from_the_seed():
    rand = {"Bm": (0.02, 0.08), "M": 0.2}
    a = make_vec(8, randomize=rand)
    a.reset(seed=21)
    drawn = a.params
    assert np.all((0.02 <= drawn["Bm"]) & (drawn["Bm"] <= 0.08)) and len(set(drawn["Bm"])) == 8
    assert np.all(np.abs(drawn["M"] / 1.094 - 1) <= 0.2)
    np.testing.assert_array_equal(drawn["l"], 0.33)
    np.testing.assert_array_equal(a.nominal_params["M"], 1.094)
    assert a.randomize == {"Bm": (0.02, 0.08), "M": 0.2}
    b = make_vec(8, randomize=rand)
    b.reset(seed=21)
    assert data_equivalence(drawn, b.params, exact=True)
    c = make_vec(8, randomize=rand)
    c.reset(seed=22)
    assert not np.array_equal(c.params["Bm"][:7], drawn["Bm"][:7])
    np.testing.assert_array_equal(c.params["Bm"][:7], drawn["Bm"][1:])  # seed 22 + i is seed 21 + (i + 1)
    # Randomisation leaves the starts alone.
    plain = make_vec(8)
    np.testing.assert_array_equal(plain.reset(seed=21)[0], make_vec(8, randomize=rand).reset(seed=21)[0])
    # An unseeded reset continues the stream, and autoresets redraw.
    a.reset()
    assert not np.array_equal(a.params["Bm"], drawn["Bm"])
    before = a.params["Bm"]
    fall(a)
    a.step(np.zeros((8, 1), np.float32))
    assert not np.array_equal(a.params["Bm"], before)


def test_randomised_sub_env_equals_a_single_env_with_its_drawn_parameters():
    envs = make_vec(3, randomize={"Beq": (0.0, 5.0), "Ra": 0.1}, controller="lsvf", lsvf_gain=[-100, -250, -400, -75])
    envs.reset(seed=30)
    p = envs.params
    for i in range(3):
        single = gym.make(
            "ServoPendulum-v0",
            controller="lsvf",
            lsvf_gain=[-100, -250, -400, -75],
            Beq=float(p["Beq"][i]),
            Ra=float(p["Ra"][i]),
        )
        single.reset(seed=30 + i)
        np.testing.assert_array_equal(single.unwrapped.state, envs.states[i])
    mine = envs.states
    rng = np.random.default_rng(0)
    for _ in range(50):
        act = rng.uniform(-5, 5, (3, 1)).astype(np.float32)
        obs, *_ = envs.step(act)
    assert not np.array_equal(mine, envs.states)


@pytest.mark.parametrize(
    "randomize, match",
    [
        ({"Q": 0.1}, "`Q`"),
        ({"M": (2.0, 1.0)}, "lo <= hi"),
        ({"M": (0.0, 1.0)}, "positive"),
        ({"M": 1.5}, "relative spread"),
        ({"J": 0.1}, "give a range"),
        ({"M": "big"}, "range"),
    ],
)
def test_bad_randomisation_is_named(randomize, match):
    with pytest.raises(ParameterError, match=match):
        make_vec(2, randomize=randomize)


# --- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((3, 2), np.float32), r"shape \(3, 1\)"),
        (np.zeros((2, 1), np.float32), r"shape \(3, 1\)"),
        (np.array([[0.0], [np.nan], [0.0]], np.float32), "sub-env 1.*finite"),
        (np.array([0.0, 0.0, np.inf]), "sub-env 2.*finite"),
        ("volts", "voltages"),
    ],
)
def test_bad_actions_raise_and_change_nothing(bad, match):
    envs = make_vec(3)
    envs.reset(seed=0)
    envs.step(np.ones((3, 1), np.float32))
    before, times = envs.states, envs.core.times
    with pytest.raises(ValueError, match=match):
        envs.step(bad)
    np.testing.assert_array_equal(envs.states, before)
    np.testing.assert_array_equal(envs.core.times, times)


def test_actions_of_shape_n_and_other_dtypes_are_accepted():
    envs = make_vec(2)
    envs.reset(seed=0)
    a = envs.step(np.array([1.0, 2.0]))[0]
    envs.reset(seed=0)
    b = envs.step([[1], [2]])[0]
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"M": -1.0}, ParameterError, "`M`"),
        ({"M": [1.0, -1.0, 1.0]}, ParameterError, "sub-env 1.*`M`"),
        ({"M": [1.0, 2.0]}, ParameterError, "`M`.*length num_envs=3"),
        ({"Bm": [[0.1] * 3]}, ParameterError, "`Bm`"),
        ({"Mass": 1.0}, ParameterError, "`Mass`"),
        ({"Mass": [1.0, 1.0, 1.0]}, ParameterError, "`Mass`"),
        ({"Ki": [0.2, np.nan, 0.2]}, ParameterError, "`Ki`"),
        ({"preset": "nope"}, ParameterError, "nope"),
        ({"reward": "money"}, ValueError, "reward"),
        ({"controller": "pid"}, ValueError, "controller"),
        ({"lsvf_gain": [1, 2, 3, 4]}, ValueError, "lsvf"),
        ({"controller": "lsvf", "lsvf_gain": np.zeros((2, 4))}, ValueError, "lsvf_gain"),
        ({"max_episode_steps": 0}, ValueError, "max_episode_steps"),
        ({"autoreset_mode": "sometimes"}, ValueError, "autoreset_mode"),
        ({"render_envs": 5}, ValueError, "render_envs"),
        ({"render_mode": "human"}, ValueError, "render_mode"),
        ({"dt": -0.01}, ValueError, "dt"),
    ],
)
def test_bad_construction_is_named(kwargs, error, match):
    with pytest.raises(error, match=match):
        ServoPendulumVectorEnv(3, **kwargs)


def test_bad_reset_arguments_are_named_and_change_nothing():
    envs = make_vec(2)
    envs.reset(seed=0)
    before = envs.states
    for options, match in [
        ({"state": [0.0, 0.0]}, "state"),
        ({"state": [[0.0, 0.0, np.nan, 0.0], [0.0] * 4]}, "sub-env 0.*finite"),
        ({"reset_mask": [True, False]}, "reset_mask"),
        ({"reset_mask": np.zeros(2, np.bool_)}, "at least one"),
    ]:
        with pytest.raises(ValueError, match=match):
            envs.reset(options=options)
    for seed, match in [(-1, "seed"), (2**64 - 1, "seed"), ([1], "list of num_envs=2"), ([1, -3], "seed")]:
        with pytest.raises(ValueError, match=match):
            envs.reset(seed=seed)
    np.testing.assert_array_equal(envs.states, before)


def test_step_before_reset_raises_reset_needed():
    with pytest.raises(gym.error.ResetNeeded):
        make_vec(2).step(np.zeros((2, 1), np.float32))
