"""The rig (servo_pendulum.rig) from Python: ServoPendulum-v0 and collect with rig=, the true
rig draw, and the errors that name a bad setting."""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import servo_pendulum.envs  # noqa: F401  (registers the ids)
from servo_pendulum import identify, rig
from servo_pendulum.errors import ConfigError, ParameterError, ServoPendulumError

DT = 0.002


def make(**kw):
    return gym.make("ServoPendulum-v0", preset="quanser-ip02", dt=DT, controller="lsvf", **kw).unwrapped


def counts(v, q):
    return np.round(v / q) * q


def test_no_rig_is_the_plain_env_bit_for_bit():
    a, b = make(), make(rig=None)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    assert np.array_equal(oa, ob)
    for k in range(300):
        act = np.array([2.0 * math.sin(0.1 * k)], dtype=np.float32)
        assert np.array_equal(a.step(act)[0], b.step(act)[0])
    assert np.array_equal(a.state, b.state)


def test_the_observation_is_the_rigs_and_the_state_the_truth():
    env = make(rig="ip02")
    obs, _ = env.reset(seed=1)
    q = (rig.IP02.as_dict()["x_resolution"], rig.IP02.as_dict()["theta_resolution"])
    s = env.state
    assert obs[1] == 0 and obs[3] == 0, "velocity estimates start at rest"
    assert s[1] != 0 and s[3] != 0, "the true start moves"
    for k in range(500):
        obs, _, terminated, _, info = env.step(np.array([0.5 * math.sin(0.05 * k)], dtype=np.float32))
        assert not terminated
        s = env.state
        assert obs[0] == np.float32(counts(s[0], q[0])) and obs[2] == np.float32(counts(s[2], q[1]))
    # The estimates follow the true velocities, filtered: close, never equal.
    assert abs(obs[3] - s[3]) < 0.5 and obs[3] != np.float32(s[3])


def test_the_lsvf_holds_the_rig_and_the_episode_pickles_mid_way():
    env = make(rig={"delay_samples": 1.5, "x_noise_std": 2e-5, "theta_noise_std": 2e-4})
    env.reset(seed=7)
    for _ in range(2500):
        _, _, terminated, _, _ = env.step(np.zeros(1, dtype=np.float32))
        assert not terminated
    copy = pickle.loads(pickle.dumps(env))
    for k in range(200):
        a = np.array([math.cos(0.2 * k)], dtype=np.float32)
        ra, rb = env.step(a), copy.step(a)
        assert np.array_equal(ra[0], rb[0]) and np.array_equal(env.state, copy.state)


def test_seeded_noise_repeats_and_differs():
    def run(seed):
        env = make(rig={"x_noise_std": 1e-4, "theta_noise_std": 1e-3})
        env.reset(seed=seed)
        return np.array([env.step(np.zeros(1, dtype=np.float32))[0] for _ in range(50)])

    assert np.array_equal(run(4), run(4))
    assert not np.array_equal(run(4), run(5))


def test_the_rig_env_passes_gymnasiums_checker():
    check_env(gym.make("ServoPendulum-v0", preset="quanser-ip02", rig="ip02", dt=DT).unwrapped)


@pytest.mark.parametrize(
    ("value", "field", "cls"),
    [
        ("ip03", "rig", ConfigError),
        (3.0, "rig", ConfigError),
        ({"delay": 1}, "delay", ConfigError),
        ({"deadband": "big"}, "deadband", ConfigError),
        ({"estimator_order": 3}, "estimator_order", ConfigError),
        ({"estimator_cutoff_hz": 400.0}, "estimator_cutoff_hz", ConfigError),
        ({"delay_samples": -1.0}, "delay_samples", ConfigError),
        ({"cart_coulomb": -0.5}, "Fc", ParameterError),
        ({"theta_offset": float("nan")}, "theta_offset", ConfigError),
        ({"x_noise_std": 1e308}, "x_noise_std", ConfigError),
        ({"theta_resolution": 2.0}, "theta_resolution", ConfigError),
    ],
)
def test_bad_rigs_are_refused_naming_the_setting(value, field, cls):
    with pytest.raises(cls) as e:
        make(rig=value)
    assert e.value.field == field, e.value
    assert isinstance(e.value, ServoPendulumError)


def test_steep_friction_asks_for_substeps():
    with pytest.raises(ConfigError) as e:
        make(rig={"cart_coulomb": 5.0, "cart_stick_velocity": 1e-6})
    assert e.value.field == "substeps"


def test_collect_on_a_rig_keeps_the_truth_apart(tmp_path):
    d = identify.collect(10.0, preset="quanser-ip02", dt=DT, noise_std=1.0, rig="ip02", seed=2)
    q = rig.IP02.as_dict()
    assert d.truth is not None and d.truth.shape == d.y.shape
    assert np.array_equal(d.y[:, 0], counts(d.truth[:, 0], q["x_resolution"]))
    assert np.array_equal(d.y[:, 2], counts(d.truth[:, 2], q["theta_resolution"]))
    assert not np.array_equal(d.y[:, 1], d.truth[:, 1])
    assert d.metadata["rig"] == q
    path = tmp_path / "rig.npz"
    d.save(path)
    back = identify.Dataset.load(path)
    assert np.array_equal(back.truth, d.truth)
    assert [e.truth.shape[0] for e in back.episodes()] == [len(d)]
    assert identify.Dataset.concatenate([d, d]).truth.shape == (2 * len(d), 4)
    plain = identify.collect(10.0, preset="quanser-ip02", dt=DT, noise_std=1.0, seed=2)
    assert plain.truth is None
    assert np.array_equal(plain.w, d.w), "the excitation does not depend on the rig"
    with pytest.raises(ConfigError) as e:
        identify.collect(1.0, preset="quanser-ip02", dt=DT, rig="ip02", quantization=identify.IP02_ENCODER_QUANTIZATION)
    assert e.value.field == "quantization"


def test_a_true_rig_is_seeded_and_within_its_spread():
    nominal = identify.collection.design.resolve_params("quanser-ip02")
    a, b = rig.true_rig(seed=11), rig.true_rig(seed=11)
    assert a == b and a != rig.true_rig(seed=12)
    names = list(nominal)
    for name, s in zip(names, rig.IP02_SPREAD):
        assert abs(a[name] - nominal[name]) <= s * abs(nominal[name]) * (1 + 1e-12), name
    exact = rig.true_rig(seed=11, spread={n: 0.0 for n in names})
    assert exact == nominal
    with pytest.raises(ConfigError) as e:
        rig.true_rig(spread={"Mass": 0.1})
    assert e.value.field == "spread"
    with pytest.raises(ConfigError) as e:
        rig.true_rig(spread=[0.1] * 3)
    assert e.value.field == "spread"


@pytest.mark.parametrize("estimator", [{}, {"estimator_order": 1, "estimator_cutoff_hz": 8.0}])
def test_estimate_velocities_is_what_the_rigs_controller_saw(estimator):
    cfg = rig.rig_config(estimator or "ip02")
    d = identify.collect(4.0, preset="quanser-ip02", dt=DT, noise_std=2.0, rig=cfg, seed=5, episodes=2)
    for ep in d.episodes():
        seen = cfg.estimate_velocities(ep.y[:, [0, 2]], DT)
        np.testing.assert_array_equal(seen, ep.y[:, [1, 3]])
    with pytest.raises(ServoPendulumError) as e:
        cfg.estimate_velocities(np.zeros((5, 3)), DT)
    assert e.value.field == "positions"
    with pytest.raises(ServoPendulumError) as e:
        cfg.estimate_velocities(np.full((5, 2), np.nan), DT)
    assert e.value.field == "positions"
    with pytest.raises(ServoPendulumError) as e:
        cfg.estimate_velocities(np.zeros((5, 2)), 0.2)  # 10 Hz above Nyquist at 5 Hz sampling
    assert e.value.field == "estimator_cutoff_hz"
    for bad in (np.zeros((3, 2), dtype=complex), "x", None, [[1.0, 2.0], [3.0]]):
        with pytest.raises(ServoPendulumError) as e:
            cfg.estimate_velocities(bad, DT)
        assert e.value.field == "positions"
    with pytest.raises(ServoPendulumError) as e:
        cfg.estimate_velocities(np.zeros((3, 2)), 0.0)
    assert e.value.field == "dt"
    lists = cfg.estimate_velocities([[0.0, 0.0], [1e-3, 2e-3]], DT)
    np.testing.assert_array_equal(lists, cfg.estimate_velocities(np.array([[0.0, 0.0], [1e-3, 2e-3]]), DT))


def test_a_rig_surrogates_velocities_are_the_estimator_on_its_own_positions():
    # fit_rig's model predicts the observation (positions and the estimator's velocities): in the
    # surrogate env its velocities should be what the rig's estimator makes of its positions.
    from servo_pendulum import control

    gain = [float(k) for k in control.lsvf_gain("quanser-ip02")]
    log = identify.collect(10.0, preset="quanser-ip02", dt=DT, noise_std=5.0, gain=gain, rig="ip02", seed=3)
    model = identify.fit_rig(log, gain, hidden=2, curriculum=((10, 5), (50, 5)))
    test = identify.collect(4.0, preset="quanser-ip02", dt=DT, noise_std=5.0, gain=gain, rig="ip02", seed=9)
    env = gym.make("ServoPendulumSurrogate-v0", model=model, preset="quanser-ip02", controller="lsvf",
                   lsvf_gain=gain, max_episode_steps=len(test), domain_margin=float("inf"))  # fmt: skip
    n = env.unwrapped.history_len
    env.reset(options={"history": {"y": test.y[:n], "u": test.u[: n - 1, 0]}})
    states = []
    for w in test.w[n - 1 : -1, 0]:
        obs, _, terminated, truncated, _ = env.step(np.array([w]))
        assert not (terminated or truncated)
        np.testing.assert_array_equal(obs, env.unwrapped.state.astype(np.float32))
        states.append(env.unwrapped.state)
    states = np.array(states)
    seen = rig.IP02.estimate_velocities(np.ascontiguousarray(states[:, [0, 2]]), DT)
    settled = slice(200, None)  # the filter starts at rest: 0.4 s of its transient left out
    for c in (0, 1):
        model_v, estimated = states[settled, 1 + 2 * c], seen[settled, c]
        relative = np.sqrt(np.mean((model_v - estimated) ** 2) / np.mean(estimated**2))
        assert relative < 0.05, (c, relative)  # measured 1.1 % (x_dot) and 0.26 % (theta_dot)


def test_an_amplifier_offset_is_answered_by_a_steady_cart_offset():
    # At rest the applied voltage must be 0: -K x + offset = 0, so the LSVF holds x = offset / K_x.
    from servo_pendulum import control

    k = control.lsvf_gain("quanser-ip02")
    exact = dict(x_resolution=0.0, theta_resolution=0.0, delay_samples=0.0, cart_coulomb=0.0, pivot_coulomb=0.0)
    env = make(rig={**exact, "voltage_offset": 0.05}, max_episode_steps=20_000)
    env.reset(options={"state": [0.0, 0.0, 0.0, 0.0]})
    for _ in range(15_000):
        env.step(np.zeros(1))
    np.testing.assert_allclose(env.state, [0.05 / k[0], 0.0, 0.0, 0.0], atol=1e-9)
    assert rig.rig_config({"voltage_offset": 0.05}).as_dict()["voltage_offset"] == 0.05
    assert rig.sensors_only(rig.rig_config({"voltage_offset": 0.05})).as_dict()["voltage_offset"] == 0.0
    with pytest.raises(ServoPendulumError) as e:
        make(rig={"voltage_offset": 11.0})
    assert e.value.field == "voltage_offset"
