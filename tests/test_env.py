"""ServoPendulum-v0 through the Gymnasium API."""

import copy
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum.envs  # noqa: F401  (registers the env)
from servo_pendulum.envs import ServoPendulumEnv, lsvf_gain


def make(**kwargs):
    return gym.make("ServoPendulum-v0", **kwargs)


def test_registered_with_time_limit_and_spaces():
    env = make()
    assert env.spec.max_episode_steps == 1000
    assert isinstance(env.unwrapped, ServoPendulumEnv)
    assert env.action_space == gym.spaces.Box(-24.0, 24.0, (1,), np.float32)
    assert env.observation_space.dtype == np.float32 and env.observation_space.shape == (4,)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (4,)
    assert np.all(np.abs(obs) <= 0.05)
    assert info == {"voltage": 0.0, "time": 0.0}


def test_module_path_id_works_in_a_fresh_interpreter():
    code = (
        "import gymnasium as gym; env = gym.make('servo_pendulum.envs:ServoPendulum-v0'); "
        "o, _ = env.reset(seed=1); print(o.shape, env.spec.max_episode_steps)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(4,) 1000"


def test_gymnasium_check_env_passes_with_only_the_action_box_warning():
    from gymnasium.utils.env_checker import check_env

    for kwargs in [{}, {"controller": "lsvf"}, {"reward": "quadratic", "preset": "quanser-ip02"}]:
        env = make(render_mode="rgb_array", **kwargs).unwrapped
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, skip_render_check=False)
        messages = [str(w.message) for w in caught]
        unexpected = [m for m in messages if "symmetric and normalized" not in m and "[-1, 1]" not in m]
        assert unexpected == [], unexpected


def test_stable_baselines3_check_env():
    sb3_checker = pytest.importorskip(
        "stable_baselines3.common.env_checker", reason="stable-baselines3 is in the test extra"
    )
    env = ServoPendulumEnv()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env, warn=True)
    messages = [str(w.message) for w in caught]
    # SB3 only asks for a [-1, 1] action box (documented: wrap with RescaleAction for RL).
    assert all("action space" in m.lower() or "[-1, 1]" in m for m in messages), messages


def test_step_types_and_info():
    env = make(controller="lsvf")
    env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(np.array([1.5], np.float32))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert obs.dtype == np.float32
    assert set(info) == {"voltage", "time"} and type(info["voltage"]) is float
    assert info["time"] == pytest.approx(0.01)
    obs2, *_ = env.step(np.array([0.0], np.float32))
    assert not np.shares_memory(obs, obs2)
    s1, s2 = env.unwrapped.state, env.unwrapped.state
    assert s1.dtype == np.float64 and not np.shares_memory(s1, s2)
    np.testing.assert_array_equal(obs2, s1.astype(np.float32))


def test_saturation_clips_and_reports_the_applied_voltage():
    env = make()
    env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0]})
    *_, info = env.step(np.array([100.0], np.float32))
    assert info["voltage"] == 24.0
    *_, info = env.step(np.array([-3.0], np.float32))
    assert info["voltage"] == -3.0
    env2 = make(max_voltage=6.0)
    assert env2.action_space.high[0] == 6.0
    env2.reset(seed=0)
    assert env2.step(np.array([10.0], np.float32))[4]["voltage"] == 6.0


def test_lsvf_controller_adds_excitation_to_minus_k_s():
    env = make(controller="lsvf")
    state = [0.01, 0.0, 0.02, 0.0]
    env.reset(options={"state": state})
    k = lsvf_gain()
    *_, info = env.step(np.array([2.0], np.float32))
    assert info["voltage"] == pytest.approx(float(-k @ np.array(state) + 2.0))
    # It balances: a full episode from a small start never terminates.
    env.reset(seed=0, options={"state": [0.0, 0.0, 0.03, 0.0]})
    for _ in range(999):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        assert not terminated and not truncated
    assert env.step(np.zeros(1, np.float32))[3] is True  # TimeLimit truncates at 1000
    custom = make(controller="lsvf", lsvf_poles=(-3 + 1j, -3 - 1j, -5, -9)).unwrapped
    np.testing.assert_allclose(custom.lsvf_gain, lsvf_gain(poles=(-3 + 1j, -3 - 1j, -5, -9)))
    given = make(controller="lsvf", lsvf_gain=[-1, -2, -3, -4]).unwrapped
    np.testing.assert_array_equal(given.lsvf_gain, [-1, -2, -3, -4])


def test_uncontrolled_pendulum_terminates_at_the_angle_limit():
    env = make()
    env.reset(options={"state": [0.0, 0.0, 0.05, 0.0]})
    for n in range(1, 200):  # noqa: B007 (n is the step count read after the loop)
        obs, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        if terminated:
            break
    assert terminated and not truncated and n < 100
    assert abs(obs[2]) > 0.21
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.array([np.nan], np.float32), "finite"),
        (np.array([np.inf]), "finite"),
        (np.array([1.0, 2.0], np.float32), "shape"),
        (np.zeros((1, 1), np.float32), "shape"),
        ("volts", "voltage"),
    ],
)
def test_bad_actions_raise_and_leave_the_state_unchanged(bad, match):
    env = make()
    env.reset(seed=5)
    env.step(np.array([1.0], np.float32))
    before, t_before = env.unwrapped.state, env.unwrapped._core.time
    with pytest.raises(ValueError, match=match):
        env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.state, before)
    assert env.unwrapped._core.time == t_before


def test_scalars_lists_and_other_dtypes_are_accepted():
    env = make()
    for action in [1.0, 2, [0.5], np.float32(0.25), np.array(0.5), np.array([1], np.int64)]:
        env.reset(seed=0)
        env.step(action)


def test_step_before_reset_raises():
    env = make()
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(1, np.float32))


def test_reset_options_state_and_validation():
    env = make()
    obs, _ = env.reset(options={"state": [0.1, -0.2, 0.03, 0.4]})
    np.testing.assert_array_equal(env.unwrapped.state, [0.1, -0.2, 0.03, 0.4])
    np.testing.assert_array_equal(obs, np.float32([0.1, -0.2, 0.03, 0.4]))
    for bad in ([0.0, 0.0, 0.0], [0.0, np.nan, 0.0, 0.0]):
        with pytest.raises(ValueError, match="options"):
            env.reset(options={"state": bad})


def test_constructor_validation():
    with pytest.raises(ValueError, match="`M`"):
        make(M=-1.0)
    with pytest.raises(ValueError, match="dt"):
        make(dt=0.0)
    with pytest.raises(ValueError, match="controller"):
        make(controller="pid")
    with pytest.raises(ValueError, match="reward"):
        make(reward="dense")
    with pytest.raises(ValueError, match="lsvf"):
        make(lsvf_gain=[1, 2, 3, 4])
    with pytest.raises(ValueError, match="render_mode"):
        ServoPendulumEnv(render_mode="ascii")


def test_parameter_overrides_change_the_dynamics():
    def rollout(**kw):
        env = make(**kw)
        env.reset(options={"state": [0.0, 0.0, 0.02, 0.0]})
        for _ in range(20):
            env.step(np.array([3.0], np.float32))
        return env.unwrapped.state

    assert not np.allclose(rollout(), rollout(Jm=0.01))
    assert make(Bm=0.06).unwrapped.params["Bm"] == 0.06


def rollout_actions(env, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-24, 24, 1).astype(np.float32))
        out.append((obs.copy(), r, term, info["voltage"]))
        if term:
            env.reset()
    return out


def test_seeded_runs_repeat_bit_for_bit():
    def run():
        env = make(controller="lsvf", reward="quadratic")
        env.reset(seed=42)
        return rollout_actions(env, 300, seed=7)

    a, b = run(), run()
    for (oa, ra, ta, va), (ob, rb, tb, vb) in zip(a, b):
        assert oa.tobytes() == ob.tobytes() and ra == rb and ta == tb and va == vb
    env = make()
    o1, _ = env.reset(seed=1)
    o2, _ = env.reset(seed=2)
    assert not np.array_equal(o1, o2)


@pytest.mark.parametrize("clone", [pickle.loads, copy.deepcopy])
def test_pickle_and_deepcopy_mid_episode_continue_identically(clone):
    env = make(controller="lsvf", Bm=0.07)
    env.reset(seed=9)
    rollout_actions(env, 25, seed=1)
    twin = clone(pickle.dumps(env)) if clone is pickle.loads else clone(env)
    np.testing.assert_array_equal(twin.unwrapped.state, env.unwrapped.state)
    a, b = rollout_actions(env, 200, seed=2), rollout_actions(twin, 200, seed=2)
    for (oa, ra, ta, va), (ob, rb, tb, vb) in zip(a, b):
        assert oa.tobytes() == ob.tobytes() and (ra, ta, va) == (rb, tb, vb)
    # The random resets after a fall come from the pickled np_random too.
    assert twin.unwrapped.params["Bm"] == 0.07


def test_native_core_pickles_with_its_reset_flag():
    from servo_pendulum import _native

    core = _native.EnvCore(ServoPendulumEnv().params)
    clone = pickle.loads(pickle.dumps(core))
    assert clone.needs_reset
    with pytest.raises(gym.error.ResetNeeded):
        clone.step(0.0)


def test_rgb_array_render_is_headless_and_moves():
    env = make(render_mode="rgb_array")
    env.reset(options={"state": [-0.2, 0.0, 0.0, 0.0]})
    left = env.render()
    env.reset(options={"state": [0.2, 0.0, 0.15, 0.0]})
    right = env.render()
    assert left.shape == (400, 600, 3) and left.dtype == np.uint8
    assert not np.array_equal(left, right)

    # The cart (dark pixels near the track) sits left of centre in the first frame, right in the second.
    def cart_column(frame):
        dark = np.all(frame[270:290] < 60, axis=2)
        return np.flatnonzero(dark.any(axis=0)).mean()

    assert cart_column(left) < 300 < cart_column(right)

    # The green bar under the track shows the applied voltage: none at reset, full after +24 V.
    def bar_pixels(frame):
        return int(np.all(frame[370:380] == [60, 140, 60], axis=2).sum())

    assert bar_pixels(right) == 0
    env.step(np.array([24.0], np.float32))
    assert bar_pixels(env.render()) > 1000


def test_render_without_mode_warns():
    env = make()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_human_render_draws_with_matplotlib(monkeypatch):
    matplotlib = pytest.importorskip("matplotlib", reason="matplotlib is in the test extra")
    matplotlib.use("Agg")  # headless: the window machinery runs, nothing is shown
    env = make(render_mode="human", controller="lsvf")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Agg says it is non-interactive
        env.reset(seed=0)
        env.step(np.zeros(1, np.float32))
    assert env.unwrapped._figure is not None
    clone = pickle.loads(pickle.dumps(env))  # windows do not travel, the episode does
    assert clone.unwrapped._figure is None
    np.testing.assert_array_equal(clone.unwrapped.state, env.unwrapped.state)
    env.close()
    assert env.unwrapped._figure is None


def test_human_render_without_matplotlib_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    with pytest.raises(gym.error.DependencyNotInstalled, match="matplotlib"):
        make(render_mode="human")
    make(render_mode="rgb_array").reset(seed=0)  # headless frames need no display library
