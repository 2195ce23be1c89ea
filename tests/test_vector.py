"""The native vector env (ServoPendulumVectorEnv) and the stable-baselines3 adapter."""

import copy
import functools
import multiprocessing
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.seeding import np_random
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import servo_pendulum.envs  # noqa: F401  (registers the env)
from servo_pendulum.envs import ParameterError, ServoPendulumEnv, ServoPendulumVectorEnv, lsvf_gain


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
