"""The integrator against an independent high-accuracy reference, and energy conservation."""

import numpy as np
import pytest
from conftest import reference_derivative

from servo_pendulum import _native
from servo_pendulum.envs import lsvf_gain, resolve_params

integrate = pytest.importorskip("scipy.integrate", reason="scipy is in the test extra")


def reference_closed_loop(p, gain, state0, noise, dt, max_voltage):
    """DOP853 at rtol=atol=1e-12 within each zero-order-hold period, LSVF sampled each period."""
    s = np.array(state0, dtype=float)
    states = [s.copy()]
    for w in noise:
        v = float(np.clip(-gain @ s + w, -max_voltage, max_voltage))
        sol = integrate.solve_ivp(
            lambda _t, y, v=v: reference_derivative(p, y, v), (0.0, dt), s, method="DOP853", rtol=1e-12, atol=1e-12
        )
        s = sol.y[:, -1]
        states.append(s.copy())
    return np.array(states)


@pytest.mark.parametrize("preset", ["paper", "quanser-ip02"])
def test_default_rk4_is_within_1e6_of_reference_over_10s_closed_loop(preset):
    p = resolve_params(preset)
    gain = lsvf_gain(preset)
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 5.0 if preset == "paper" else 1.0, 1000)  # 10 s at dt = 0.01 s
    state0 = [0.01, 0.0, 0.04, 0.0]
    ref = reference_closed_loop(p, gain, state0, noise, 0.01, 24.0)

    core = _native.EnvCore(
        p, _native.EnvConfig(gain=[float(k) for k in gain], x_limit=np.inf, theta_limit=np.inf)
    )  # dt 0.01, 2 substeps
    core.reset(state0)
    ours = [core.state]
    for w in noise:
        core.step(np.array([w]))
        ours.append(core.state)
    err = np.abs(np.array(ours) - ref).max(axis=0)
    assert np.abs(ref[:, 2]).max() > 0.01, "the rollout should actually move"
    assert err.max() < 1e-6, f"max abs error per state {err}"


def test_energy_is_conserved_without_damping():
    p = resolve_params("paper", Bm=0.0, Kb=0.0)
    core = _native.EnvCore(p, _native.EnvConfig(x_limit=np.inf, theta_limit=np.inf))
    core.reset([0.0, 0.05, 0.3, 0.0])
    e0 = _native.energy(p, core.state)
    for _ in range(1000):
        core.step(0.0)
    assert abs(_native.energy(p, core.state) - e0) / abs(e0) < 1e-6
    assert abs(core.state[2]) > 0.3, "the pendulum has fallen over and swung"


def test_native_derivative_matches_reference():
    rng = np.random.default_rng(0)
    for preset in ["paper", "quanser-ip02"]:
        p = resolve_params(preset)
        for _ in range(20):
            s = rng.uniform(-1, 1, 4) * [0.4, 0.5, 3.0, 5.0]
            v = rng.uniform(-24, 24)
            np.testing.assert_allclose(
                _native.derivative(p, list(s), v), reference_derivative(p, s, v), rtol=1e-10, atol=1e-10
            )
