"""ServoPendulumSurrogate-v0: the learned-model env against the model's own free run and the true env."""

import copy
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum import _native
from servo_pendulum.envs import ServoPendulumEnv, ServoPendulumSurrogateEnv
from servo_pendulum.identify import ModelFormatError, NarxModel


@pytest.fixture
def data(surrogate_data):
    return surrogate_data


@pytest.fixture
def model(surrogate_model):
    return surrogate_model


@pytest.fixture(scope="module")
def lag2_model(surrogate_data):
    """The paper's structure with lags 2 (the delay lines hold a past state and voltage)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # RedundantRegressorWarning: expected for lags 2
        return NarxModel.fit_dataset(surrogate_data, input_lags=2, output_lags=2, hidden=3, max_epochs=3, seed=0)


def make(model, **kwargs):
    return gym.make("ServoPendulumSurrogate-v0", model=model, **kwargs)


def excitation(n, seed=0, std=5.0):
    return np.random.default_rng(seed).normal(0.0, std, n)


def test_same_spaces_limits_and_info_as_the_true_env(model):
    for kwargs in [{}, {"controller": "lsvf", "reward": "quadratic"}]:
        env, true = make(model, **kwargs), gym.make("ServoPendulum-v0", **kwargs)
        assert isinstance(env.unwrapped, ServoPendulumSurrogateEnv)
        assert env.spec.max_episode_steps == true.spec.max_episode_steps == 1000
        assert env.action_space == true.action_space and env.observation_space == true.observation_space
        assert env.unwrapped.dt == true.unwrapped.dt == 0.01
        (o1, i1), (o2, i2) = env.reset(seed=5), true.reset(seed=5)
        np.testing.assert_array_equal(o1, o2)  # the same starting box, drawn the same way
        assert i1 == i2 == {"voltage": 0.0, "time": 0.0}
        s1, s2 = env.step(np.array([1.0], np.float32)), true.step(np.array([1.0], np.float32))
        assert s1[0].dtype == np.float32 and s1[0].shape == (4,)
        assert type(s1[1]) is float and type(s1[2]) is bool and type(s1[3]) is bool
        assert set(s1[4]) == set(s2[4]) == {"voltage", "time"}
        assert s1[4]["voltage"] == s2[4]["voltage"]


def test_gymnasium_and_sb3_env_checkers_pass(model):
    from gymnasium.utils.env_checker import check_env

    for kwargs in [{}, {"controller": "lsvf"}]:
        env = make(model, render_mode="rgb_array", **kwargs).unwrapped
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env, skip_render_check=False)
        unexpected = [
            str(w.message)
            for w in caught
            if "[-1, 1]" not in str(w.message) and "symmetric and normalized" not in str(w.message)
        ]
        assert unexpected == [], unexpected
    sb3_checker = pytest.importorskip(
        "stable_baselines3.common.env_checker", reason="stable-baselines3 is in the test extra"
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(ServoPendulumSurrogateEnv(model=model), warn=True)
    assert all("action space" in str(w.message).lower() or "[-1, 1]" in str(w.message) for w in caught)


@pytest.mark.parametrize("which", ["model", "lag2_model"])
def test_an_open_loop_episode_is_the_models_free_run_bit_for_bit(which, request):
    m = request.getfixturevalue(which)
    n = m.max_lag
    u = excitation(300, seed=1, std=4.0)
    y_init = np.array([[0.002 * k, 0.01, 0.01 + 0.001 * k, -0.02] for k in range(n)])
    expected = m.simulate(u, y_init)
    # libm's tanh, as simulate's (the default is the vector env's portable one: the next test).
    env = make(m, x_limit=np.inf, theta_limit=np.inf, domain_margin=np.inf, portable_math=False)
    obs, _ = env.reset(options={"history": {"y": y_init, "u": u[: n - 1]}})
    np.testing.assert_array_equal(obs, y_init[-1].astype(np.float32))
    for k in range(n, 300):
        obs, _, _, truncated, info = env.step(np.array([u[k - 1]]))
        assert not truncated
        # float64 state: exactly the model's own free run (same arithmetic, same order).
        np.testing.assert_array_equal(env.unwrapped.state, expected[k - n])
        assert info["voltage"] == u[k - 1]


@pytest.mark.parametrize("which", ["model", "lag2_model"])
@pytest.mark.parametrize("controller", [None, "lsvf"])
def test_the_default_portable_tanh_episode_stays_within_1e_12_of_the_span_of_simulate(which, controller, request):
    """The default env's tanh is the vector env's, not simulate's libm one (they differ by at most
    5.6e-16 per value): over a whole 1000-step LSVF episode (300 steps open loop) the states stay within 1e-12 of each
    state's training span of simulate's (the tolerance the keyword's docs state), and with
    portable_math=False they are simulate's bit for bit (the test above)."""
    m = request.getfixturevalue(which)
    n = m.max_lag
    steps = 300 if controller is None else 1000  # open loop the falling pendulum leaves the data
    y_init = np.array([[0.002 * k, 0.01, 0.01 + 0.001 * k, -0.02] for k in range(n)])
    wide = {"x_limit": np.inf, "theta_limit": np.inf, "domain_margin": np.inf}
    env, libm = make(m, controller=controller, **wide), make(m, controller=controller, portable_math=False, **wide)
    history = {"y": y_init, "u": np.zeros(n - 1)}
    env.reset(options={"history": history})
    libm.reset(options={"history": history})
    trained = make(m, domain_margin=0.0).unwrapped.domain  # the training range itself
    span = np.asarray(trained["state_high"]) - np.asarray(trained["state_low"])
    worst = 0.0
    for k, wk in enumerate(excitation(steps, seed=5, std=4.0 if controller is None else 1.0)):
        a, b = env.step(np.array([wk])), libm.step(np.array([wk]))
        assert not (a[2] or b[2]) and (a[3] == b[3] == (k == 999))  # the TimeLimit's truncation only
        worst = max(worst, float(np.max(np.abs(env.unwrapped.state - libm.unwrapped.state) / span)))
    assert env.unwrapped._core.portable_tanh and not libm.unwrapped._core.portable_tanh
    print(f"largest difference over the episode: {worst:.3g} of the span")
    assert worst < 1e-12, worst  # measured 0 to 6e-16


def test_a_closed_loop_episode_is_the_models_closed_loop_free_run(model):
    env = make(model, controller="lsvf")
    k = env.unwrapped.lsvf_gain
    y0 = np.array([0.01, 0.0, 0.02, 0.0])
    env.reset(options={"state": y0})
    w = excitation(400, seed=2)
    states = []
    for wk in w[:-1]:
        env.step(np.array([wk]))
        states.append(env.unwrapped.state)
    u0 = np.clip(w[:1] - k @ y0, -24, 24)
    y_hat, _ = model.simulate_closed_loop(w, y0[None, :], u0[None, :], k, max_voltage=24.0)
    # The LSVF sums -K y in another order than simulate_closed_loop: equal to rounding.
    np.testing.assert_allclose(np.array(states), y_hat, rtol=1e-9, atol=1e-12)


def test_the_surrogate_tracks_the_true_plant(model):
    """From the same start, the same excitation through the LSVF: the learned model stays close."""
    env, true = make(model, controller="lsvf"), gym.make("ServoPendulum-v0", controller="lsvf")
    start = np.array([0.0, 0.0, 0.02, 0.0])
    env.reset(options={"state": start})
    true.reset(options={"state": start})
    err = np.zeros(4)
    for wk in excitation(500, seed=4):
        a, b = env.step(np.array([wk])), true.step(np.array([wk]))
        assert not (a[2] or a[3] or b[2] or b[3])
        err = np.maximum(err, np.abs(env.unwrapped.state - true.unwrapped.state))
    # Measured 1e-4 m, 1e-3 m/s, 4e-4 rad, 4e-3 rad/s for this one-second model; the states span
    # about 0.1 m, 0.3 m/s, 0.1 rad, 1 rad/s here.
    assert np.all(err < [2e-3, 1e-2, 4e-3, 4e-2]), err


def test_leaving_the_domain_truncates_with_the_reason_and_keeps_the_last_state(model):
    env = make(model, domain_margin=0.0, x_limit=np.inf)
    high = env.unwrapped.domain["state_high"]
    # At the edge of the training range of x, moving outward: the next prediction leaves it.
    start = np.array([high[0] - 1e-4, 0.1, 0.0, 0.0])
    env.reset(options={"state": start})
    obs, reward, terminated, truncated, info = env.step(np.array([0.0]))
    assert truncated and not terminated and reward == 0.0
    assert "predicted x =" in info["out_of_domain"] and "outside the model's domain" in info["out_of_domain"]
    np.testing.assert_array_equal(env.unwrapped.state, start)
    np.testing.assert_array_equal(obs, start.astype(np.float32))
    assert info["time"] == 0.0
    # The voltage is checked too: an amplifier allowed more than the training range.
    with pytest.warns(UserWarning, match="exceeds the model's voltage domain"):
        loud = make(model, max_voltage=48.0)
    loud.reset(seed=0)
    *_, truncated, info = loud.step(np.array([40.0]))
    assert truncated and "applied voltage 40.000000 V" in info["out_of_domain"]


def test_a_prediction_that_overflows_ends_the_episode_without_garbage(model):
    state = model._net.state()
    blown = _native.NarxNet.from_parts(
        state["input_lags"],
        state["output_lags"],
        state["n_inputs"],
        state["hidden"],
        np.full(len(state["weights"]), 1e308),
        state["input_min"],
        state["input_max"],
        state["output_min"],
        state["output_max"],
        state["linear"],
        state["increment"],
    )
    env = make(NarxModel(blown, {}, model.provenance), domain_margin=np.inf)
    obs, _ = env.reset(seed=1)
    obs2, _, _, truncated, info = env.step(np.array([24.0]))
    assert truncated and "broke down" in info["out_of_domain"]
    assert np.all(np.isfinite(obs2)) and np.array_equal(obs, obs2)


def test_models_that_cannot_stand_in_are_errors_at_construction(model, data, tmp_path):
    with pytest.raises(FileNotFoundError):
        make(tmp_path / "missing.npz")
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"not a zip file at all")
    with pytest.raises(ModelFormatError, match="corrupt.npz"):
        make(corrupt)
    three = NarxModel.fit(data.u, data.y[:, :3], input_lags=1, output_lags=1, hidden=2, max_epochs=1)
    with pytest.raises(ValueError, match=r"1 input\(s\) and 4 outputs|1 input \(the voltage"):
        make(three)
    with pytest.raises(ValueError, match="sampled every 0.01 s"):
        make(model, dt=0.02)
    with pytest.raises(TypeError, match="no physical parameters"):
        make(model, Bm=0.06)
    with pytest.raises(TypeError, match="NarxModel or the path"):
        make(42)
    narrow = NarxModel.fit(data.u[:50], data.y[:50] * 1e-3, input_lags=1, output_lags=1, hidden=2, max_epochs=1)
    with pytest.raises(ValueError, match="does not hold the starting box"):
        make(narrow)


def test_reset_options_are_checked_and_bad_ones_change_nothing(model, lag2_model):
    env = make(model)
    env.reset(seed=0)
    env.step(np.array([1.0]))
    before = env.unwrapped._core.delay_lines
    with pytest.raises(ValueError, match="outside the model's domain"):
        env.reset(options={"state": [0.4, 0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="4 finite numbers"):
        env.reset(options={"state": [0.0, np.nan, 0.0, 0.0]})
    with pytest.raises(ValueError, match="not both"):
        env.reset(options={"state": [0.0] * 4, "history": {"y": np.zeros((1, 4)), "u": []}})
    np.testing.assert_array_equal(env.unwrapped._core.delay_lines, before)

    lag2 = make(lag2_model)
    assert lag2.unwrapped.history_len == 2
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        lag2.reset(options={"history": {"y": np.zeros((1, 4)), "u": []}})
    with pytest.raises(ValueError, match="must hold 1 voltage"):
        lag2.reset(options={"history": {"y": np.zeros((2, 4)), "u": [1.0, 2.0]}})
    with pytest.raises(ValueError, match="must be a dict"):
        lag2.reset(options={"history": np.zeros((2, 4))})


def test_a_start_extrapolates_the_past_at_the_current_velocities(lag2_model):
    env = make(lag2_model, controller="lsvf")
    s = np.array([0.01, 0.1, 0.02, -0.3])
    env.reset(options={"state": s})
    via_history = make(lag2_model, controller="lsvf")
    past = s - 0.01 * np.array([s[1], 0.0, s[3], 0.0])
    v_past = float(np.clip(-env.unwrapped.lsvf_gain @ past, -24, 24))
    via_history.reset(options={"history": {"y": np.array([past, s]), "u": [v_past]}})
    # The same delay lines up to the rounding of the extrapolation: the same next prediction.
    np.testing.assert_allclose(env.unwrapped._core.delay_lines, via_history.unwrapped._core.delay_lines, atol=1e-15)
    a, b = env.step(np.array([0.5])), via_history.step(np.array([0.5]))
    np.testing.assert_allclose(a[0], b[0], atol=1e-6)


def rollout(env, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-10, 10, 1).astype(np.float32))
        out.append((obs.tobytes(), r, term, trunc, info["voltage"]))
        if term or trunc:
            env.reset()
    return out


def test_seeded_runs_repeat_bit_for_bit(model):
    def run():
        env = make(model, controller="lsvf", reward="quadratic")
        env.reset(seed=42)
        return rollout(env, 400, seed=7)

    assert run() == run()


@pytest.mark.parametrize("clone", ["pickle", "deepcopy"])
def test_pickle_and_deepcopy_mid_episode_continue_identically(lag2_model, clone):
    env = make(lag2_model, controller="lsvf")
    env.reset(seed=9)
    rollout(env, 30, seed=1)
    twin = pickle.loads(pickle.dumps(env)) if clone == "pickle" else copy.deepcopy(env)
    np.testing.assert_array_equal(twin.unwrapped._core.delay_lines, env.unwrapped._core.delay_lines)
    assert rollout(env, 200, seed=2) == rollout(twin, 200, seed=2)


def test_the_pickle_carries_the_model_to_a_fresh_interpreter(model, tmp_path):
    env = make(model, controller="lsvf")
    env.reset(seed=3)
    env.step(np.array([0.5]))
    blob = tmp_path / "env.pkl"
    blob.write_bytes(pickle.dumps(env))
    expected = env.step(np.array([1.0]))[0]
    code = (
        "import pickle, sys, numpy as np; env = pickle.load(open(sys.argv[1], 'rb')); "
        "print(env.step(np.array([1.0]))[0].tobytes().hex())"
    )
    out = subprocess.run([sys.executable, "-c", code, str(blob)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected.tobytes().hex()


def test_step_before_reset_and_bad_actions(model):
    env = make(model)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.array([0.0]))
    env.reset(seed=0)
    before = env.unwrapped.state
    for bad in [np.array([np.nan]), np.array([1.0, 2.0]), np.zeros((1, 1))]:
        with pytest.raises(ValueError):
            env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.state, before)


def test_a_script_for_the_true_env_runs_with_only_the_id_changed(model):
    def script(env_id, **kwargs):
        env = gym.make(env_id, controller="lsvf", render_mode="rgb_array", **kwargs)
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=1)
        total = 0.0
        for _ in range(1000):
            obs, r, term, trunc, _ = env.step(rng.uniform(-2.0, 2.0, 1).astype(np.float32))
            total += r
            if term or trunc:
                break
        return total, env.render().shape

    (true_return, true_frame), (surrogate_return, surrogate_frame) = (
        script("ServoPendulum-v0"),
        script("ServoPendulumSurrogate-v0", model=model),
    )
    assert true_frame == surrogate_frame
    assert true_return == surrogate_return == 1000.0  # both kept up for the whole episode
    assert isinstance(gym.make("ServoPendulum-v0").unwrapped, ServoPendulumEnv)
