"""The batch free run (``NarxModel.simulate_many``, ``simulate_closed_loop_many``) against the
scalar methods, rollout by rollout; shapes and argument errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from servo_pendulum.identify import NarxModel, collect
from servo_pendulum.identify.study import excitation

B, T = 7, 300  # 7 rollouts: not a multiple of the kernel's 16 lanes


@pytest.fixture(scope="module")
def data():
    return collect(30.0, seed=5)


@pytest.fixture(scope="module", params=["linear+tansig", "paper"])
def model(request, data):
    kw = dict(input_lags=1, output_lags=1, hidden=6) if request.param == "linear+tansig" else dict(hidden=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return NarxModel.fit_dataset(data, structure=request.param, max_epochs=30, seed=2, **kw)


def _windows(a: np.ndarray, length: int) -> np.ndarray:
    """B consecutive windows of ``a`` (T, n) as (B, length, n)."""
    return np.stack([a[b * length : (b + 1) * length] for b in range(B)])


def _close(got: np.ndarray, want: np.ndarray) -> None:
    """Equal to 1e-12 of each channel's range (the portable tanh differs from libm by at most 5.6e-16)."""
    scale = np.abs(want).max(axis=(0, 1)) + 1.0
    assert np.all(np.abs(got - want) <= 1e-12 * scale), np.abs(got - want).max()


def test_open_loop_is_simulate_of_each_rollout(model, data):
    u, y = _windows(data.u, T), _windows(data.y, T)
    out = model.simulate_many(u, y)
    assert out.shape == (B, T - model.max_lag, 4) and out.dtype == np.float64
    exact = model.simulate_many(u, y, tanh="libm")
    for b in range(B):
        scalar = model.simulate(u[b], y[b])
        _close(out[b], scalar)
        np.testing.assert_array_equal(exact[b], scalar)  # libm in the batch: bit for bit
    # (B, T) for the one input, and a non-contiguous view, give the same.
    np.testing.assert_array_equal(model.simulate_many(u[:, :, 0], y), out)
    np.testing.assert_array_equal(model.simulate_many(np.asfortranarray(u), y[:, :, ::-1][:, :, ::-1]), out)


@pytest.mark.parametrize("max_voltage", [24.0, 1.5])
def test_closed_loop_is_simulate_closed_loop_of_each_rollout(model, data, max_voltage):
    k = np.asarray(data.metadata["gain"])
    w, y, u = _windows(excitation(data), T), _windows(data.y, T), _windows(data.u, T)
    y_hat, u_hat = model.simulate_closed_loop_many(w, y, u, k, max_voltage=max_voltage)
    steps = T - model.max_lag
    assert y_hat.shape == (B, steps, 4) and u_hat.shape == (B, steps, 1)
    y_exact, u_exact = model.simulate_closed_loop_many(w, y, u, k, max_voltage=max_voltage, tanh="libm")
    for b in range(B):
        ys, us = model.simulate_closed_loop(w[b], y[b], u[b], k, max_voltage=max_voltage)
        _close(y_hat[b], ys)
        _close(u_hat[b], us)
        np.testing.assert_array_equal(y_exact[b], ys)
        np.testing.assert_array_equal(u_exact[b], us)
    assert np.abs(u_hat).max() <= max_voltage
    if max_voltage < 2:
        assert np.mean(np.abs(u_hat) == max_voltage) > 0.05, "the saturation was hardly reached"
    # A (1, n_y) gain is the (n_y,) one.
    again = model.simulate_closed_loop_many(w, y, u, k[None, :], max_voltage=max_voltage)
    np.testing.assert_array_equal(again[0], y_hat)


def test_empty_batches_and_short_runs(model):
    lag = model.max_lag
    out = model.simulate_many(np.zeros((0, 10, 1)), np.zeros((0, lag, 4)))
    assert out.shape == (0, 0, 4)
    for t in range(lag + 1):
        assert model.simulate_many(np.zeros((3, t, 1)), np.zeros((3, lag, 4))).shape == (3, 0, 4)
        y, u = model.simulate_closed_loop_many(
            np.zeros((3, t, 1)), np.zeros((3, lag, 4)), np.zeros((3, lag, 1)), np.ones(4)
        )
        assert y.shape == (3, 0, 4) and u.shape == (3, 0, 1)


def test_bad_arguments_are_named(model):
    lag = model.max_lag
    u, y0, u0, k = np.zeros((3, 20, 1)), np.zeros((3, lag, 4)), np.zeros((3, lag, 1)), np.ones(4)
    cases = [
        (lambda: model.simulate_many(np.zeros((3, 20)), np.zeros((3, lag))), r"y_init must have shape \(B, T, n\)"),
        (lambda: model.simulate_many(np.zeros(20), y0), r"u must have shape \(B, T, n\) or \(B, T\)"),
        (lambda: model.simulate_many(np.zeros((3, 20, 2)), y0), r"u must have 1 channel"),
        (lambda: model.simulate_many(u, np.zeros((3, lag, 3))), r"y_init must have 4 channel"),
        (lambda: model.simulate_many(u, np.zeros((2, lag, 4))), r"y_init has 2 rollouts .* the inputs have 3"),
        (lambda: model.simulate_many(u, np.zeros((3, lag - 1, 4))), rf"y_init needs at least {lag} rows"),
        (
            lambda: model.simulate_many(np.where(np.arange(20)[None, :, None] == 7, np.nan, u), y0),
            r"u contains NaN .* rollout 0, sample 7",
        ),
        (lambda: model.simulate_many(u, y0, tanh="fast"), r"tanh must be \"portable\" or \"libm\""),
        (lambda: model.simulate_closed_loop_many(u, y0, np.zeros((3, lag, 2)), k), r"u_init must have 1 channel"),
        (lambda: model.simulate_closed_loop_many(u, y0, np.zeros((4, lag, 1)), k), r"u_init has 4 rollouts"),
        (lambda: model.simulate_closed_loop_many(u, y0, u0, np.ones(3)), r"gain must have shape \(4,\) or \(1, 4\)"),
        (lambda: model.simulate_closed_loop_many(u, y0, u0, [1, 2, np.inf, 4]), r"gain contains NaN"),
        (lambda: model.simulate_closed_loop_many(u, y0, u0, k, max_voltage=np.nan), r"max_voltage must be >= 0"),
        (lambda: model.simulate_closed_loop_many(u, y0, u0, k, max_voltage=-1.0), r"max_voltage must be >= 0"),
        (lambda: model.simulate_closed_loop_many(u, y0 + np.inf, u0, k), r"y_init contains NaN .* rollout 0"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message):
            call()


def test_native_binding_checks_too(model):
    """The binding checks shapes itself (a caller of ``_native`` gets a ValueError, not a panic)."""
    net, lag = model._net, model.max_lag
    with pytest.raises(ValueError, match=r"y_init must have shape \(3, T, 4\) with T >= "):
        net.simulate_many(np.zeros((3, 20, 1)), np.zeros((2, lag, 4)))
    with pytest.raises(ValueError, match=r"gain must have shape \(1, 4\)"):
        net.simulate_closed_loop_many(
            np.zeros((3, 20, 1)), np.zeros((3, lag, 4)), np.zeros((3, lag, 1)), np.ones((4, 1)), 1.0
        )
    with pytest.raises(ValueError, match="max_input must be >= 0"):
        net.simulate_closed_loop_many(
            np.zeros((3, 20, 1)), np.zeros((3, lag, 4)), np.zeros((3, lag, 1)), np.ones((1, 4)), float("nan")
        )
