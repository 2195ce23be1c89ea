"""Presets, parameters, linearisation and LSVF design through the Python API."""

import numpy as np
import pytest
from conftest import reference_derivative

from servo_pendulum import _native
from servo_pendulum.envs import (
    PARAMETERS,
    PRESETS,
    ControlDesignError,
    ParameterError,
    linearize,
    lqr_gain,
    lsvf_gain,
    resolve_params,
)


def test_presets_and_parameter_table():
    assert list(PRESETS) == ["paper", "quanser-ip02"]
    paper = PRESETS["paper"]
    assert paper.params["M"] == 1.094 and paper.params["Jm"] == 0.00325 and paper.params["n"] == 0.2
    assert paper.max_voltage == 24.0 and paper.x_limit == 0.5
    assert set(PARAMETERS) == set(paper.params)
    assert all(p.unit for p in PARAMETERS.values())
    assert PARAMETERS["Bm"].bound == "non-negative" and PARAMETERS["M"].bound == "positive"
    with pytest.raises(TypeError):
        PRESETS["paper"].params["M"] = 2.0  # read-only


def test_overrides_apply_and_bad_ones_name_the_parameter():
    assert resolve_params("paper", M=2.0)["M"] == 2.0
    assert resolve_params("quanser-ip02")["Beq"] == 4.3
    for name, value in [("M", -1.0), ("l", 0.0), ("Ra", float("nan")), ("Bm", -0.5)]:
        with pytest.raises(ParameterError, match=f"`{name}`"):
            resolve_params("paper", **{name: value})
    with pytest.raises(ParameterError, match="unknown parameter `mass`"):
        resolve_params("paper", mass=1.0)
    with pytest.raises(ParameterError, match="unknown preset `nope`"):
        resolve_params("nope")
    with pytest.raises(ParameterError, match="must be a number"):
        resolve_params("paper", M="heavy")
    assert issubclass(ParameterError, ValueError)


def test_derived_coefficients():
    d = _native.derived(resolve_params("paper"))
    assert d["Jr"] == pytest.approx(130.0)
    assert d["beta"] == pytest.approx(2755.714, rel=1e-6)
    assert d["alpha"] == pytest.approx(16.4286, rel=1e-5)


def test_linearize_matches_model_md_and_finite_differences():
    a, b = linearize()
    assert a.shape == (4, 4) and b.shape == (4, 1)
    np.testing.assert_allclose(a[1], [0, -21.021, -0.00823, 0], atol=1e-3)
    np.testing.assert_allclose(a[3], [0, 63.700, 29.752, 0], atol=1e-3)
    np.testing.assert_allclose(b[:, 0], [0, 0.12532, 0, -0.37975], atol=1e-5)
    poles = np.sort(np.linalg.eigvals(a).real)
    np.testing.assert_allclose(poles, [-21.022, -5.451, 0.0, 5.453], atol=2e-3)
    # Against central differences of an independent implementation of the equations, both presets
    # (the IP02 exercises J, Bp and Beq).
    for preset in PRESETS:
        p = resolve_params(preset)
        a, b = linearize(preset)
        h = 1e-6
        fd = np.column_stack(
            [(reference_derivative(p, h * e, 0) - reference_derivative(p, -h * e, 0)) / (2 * h) for e in np.eye(4)]
        )
        np.testing.assert_allclose(a, fd, rtol=1e-6, atol=1e-6)
        fd_b = (reference_derivative(p, np.zeros(4), h) - reference_derivative(p, np.zeros(4), -h)) / (2 * h)
        np.testing.assert_allclose(b[:, 0], fd_b, rtol=1e-6, atol=1e-9)


def test_linearize_follows_overrides():
    a0, _ = linearize()
    a1, _ = linearize(Jm=0.0065)
    assert a1[1, 1] != a0[1, 1]


def test_pole_placement_check_vectors():
    np.testing.assert_allclose(lsvf_gain(), [-103.08, -249.34, -407.29, -74.33], atol=0.01)
    np.testing.assert_allclose(lsvf_gain("quanser-ip02"), [-7.47, -12.92, -30.12, -6.00], atol=0.01)
    a, b = linearize()
    poles = (-3 + 1j, -3 - 1j, -5, -9)
    k = lsvf_gain(poles=poles)
    eig = np.linalg.eigvals(a - b @ k[None, :])
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(np.array(poles, complex)), atol=1e-6)


def test_bad_poles_are_rejected():
    with pytest.raises(ControlDesignError, match="conjugate"):
        lsvf_gain(poles=(-1 + 1j, -2, -3, -4))
    with pytest.raises(ControlDesignError, match="expected 4 poles"):
        lsvf_gain(poles=(-1, -2, -3))
    with pytest.raises(ControlDesignError, match="not finite"):
        lsvf_gain(poles=(float("nan"), -2, -3, -4))


def test_lqr_gain_is_optimal_and_stabilising():
    scipy_linalg = pytest.importorskip("scipy.linalg", reason="scipy is in the test extra")
    q = np.diag([100.0, 1.0, 100.0, 1.0])
    r = 0.01
    for preset in PRESETS:
        a, b = linearize(preset)
        k = lqr_gain(preset, Q=q, R=r)
        p = scipy_linalg.solve_continuous_are(a, b, q, np.array([[r]]))
        np.testing.assert_allclose(k, (b.T @ p / r)[0], rtol=1e-6)
        assert np.all(np.linalg.eigvals(a - b @ k[None, :]).real < 0)
    np.testing.assert_allclose(lqr_gain(Q=[100.0, 1.0, 100.0, 1.0], R=r), lqr_gain(Q=q, R=r))
    with pytest.raises(ControlDesignError, match="R must be positive"):
        lqr_gain(R=0.0)
    with pytest.raises(ControlDesignError, match="shape"):
        lqr_gain(Q=np.eye(3))
