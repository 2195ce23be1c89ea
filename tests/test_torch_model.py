"""`NarxModel.to_torch()` / `NarxEnsemble.to_torch()`: the Rust model's one-step map, free run
and closed-loop run in torch, equal in float64 to 1e-12, and differentiable."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch comes with stable-baselines3 (the rl and test extras)")

from servo_pendulum.identify import NarxEnsemble, NarxModel  # noqa: E402

TOL = 1e-12


def _data(n=600, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (n, 1))
    y = np.zeros((n, 2))
    for k in range(2, n):
        y[k, 0] = 0.6 * y[k - 1, 0] - 0.1 * y[k - 2, 0] + 0.5 * np.tanh(u[k - 1, 0]) + 0.1 * y[k - 1, 1]
        y[k, 1] = 0.8 * y[k - 1, 1] + 0.2 * u[k - 2, 0] - 0.05 * y[k - 1, 0] ** 2
    return u, y


MODELS = {
    "paper": dict(structure="paper", input_lags=2, output_lags=2, hidden=4),
    "linear+tansig, per-output lags": dict(
        structure="linear+tansig", input_lags=2, output_lags=[2, 1], hidden=3, normalization="standard"
    ),
    "increment": dict(structure="linear+tansig", input_lags=1, output_lags=2, hidden=3, increment=True),
    "arx": dict(structure="linear+tansig", input_lags=2, output_lags=2, hidden=0),
}


@pytest.fixture(scope="module", params=list(MODELS))
def model(request):
    u, y = _data()
    return NarxModel.fit(u, y, max_epochs=15, seed=1, threads=1, **MODELS[request.param])


def t(a):
    return torch.tensor(np.asarray(a, dtype=np.float64))


def test_one_step_predictions_equal_rust(model):
    u, y = _data(300, seed=5)
    L = model.max_lag
    net = model.to_torch()
    hist = [(u[k - L : k], y[k - L : k]) for k in range(L, len(u))]
    got = net(t(np.stack([h[0] for h in hist])), t(np.stack([h[1] for h in hist]))).detach().numpy()
    np.testing.assert_allclose(got, model.predict(u, y), rtol=0, atol=TOL)


def test_free_runs_equal_rust_batched(model):
    runs = [_data(200, seed=s) for s in (7, 8, 9)]
    u = np.stack([r[0] for r in runs])
    y0 = np.stack([r[1][: model.max_lag] for r in runs])
    got = model.to_torch().simulate(t(u), t(y0)).detach().numpy()
    for b in range(3):
        np.testing.assert_allclose(got[b], model.simulate(u[b], y0[b]), rtol=0, atol=TOL)


def test_closed_loop_equals_rust(model):
    rng = np.random.default_rng(3)
    w = rng.normal(0, 0.3, (200, 1))
    L = model.max_lag
    y_init, u_init = np.zeros((L, 2)) + 0.05, np.zeros((L, 1))
    gain = np.array([[0.4, -0.2]])
    y_rust, u_rust = model.simulate_closed_loop(w, y_init, u_init, gain, max_voltage=0.8)
    y_t, u_t = model.to_torch().closed_loop(t(w), t(y_init), t(u_init), t(gain), max_voltage=0.8)
    np.testing.assert_allclose(y_t[0].detach().numpy(), y_rust, rtol=0, atol=TOL)
    np.testing.assert_allclose(u_t[0].detach().numpy(), u_rust, rtol=0, atol=TOL)


def test_gradients_match_finite_differences_in_the_gain_and_weights(model):
    L = model.max_lag
    net = model.to_torch()
    w = t(np.random.default_rng(4).normal(0, 0.2, (60, 1)))
    y0, u0 = t(np.full((L, 2), 0.1)), t(np.zeros((L, 1)))
    gain = t([[0.3, -0.1]]).requires_grad_(True)

    def cost(k):
        y, u = net.closed_loop(w, y0, u0, k)
        return (y**2).sum() + 0.1 * (u**2).sum()

    c = cost(gain)
    c.backward()
    for j in range(2):
        e = torch.zeros_like(gain)
        e[0, j] = 1e-6
        fd = (cost(gain.detach() + e) - cost(gain.detach() - e)).item() / 2e-6
        assert gain.grad[0, j].item() == pytest.approx(fd, rel=1e-5, abs=1e-9)
    assert net.W2.grad is not None and torch.all(torch.isfinite(net.W2.grad))


def test_float32_tracks_float64():
    u, y = _data()
    m = NarxModel.fit(u, y, structure="linear+tansig", input_lags=2, output_lags=2, hidden=3, max_epochs=10)
    u_t, y0 = t(u[:200]), t(y[:2])
    f64 = m.to_torch().simulate(u_t, y0).detach().numpy()
    f32 = m.to_torch(torch.float32).simulate(u_t.float(), y0.float()).detach().numpy()
    assert np.max(np.abs(f32 - f64)) < 1e-4 * max(1.0, np.max(np.abs(f64)))


def test_ensemble_median_of_clipped_members_equals_rust():
    u, y = _data()
    members = [
        NarxModel.fit(
            u, y, structure="linear+tansig", input_lags=lag, output_lags=lag, hidden=3, max_epochs=8, seed=s, threads=1
        )
        for s, lag in ((0, 2), (1, 1), (2, 2), (3, 1))
    ]
    ens = NarxEnsemble(members, bound=([-0.3, -0.2], [0.3, 0.2]))  # tight: the clip acts
    uu, yy = _data(250, seed=11)
    got = ens.to_torch().simulate(t(uu), t(yy[: ens.max_lag])).detach().numpy()[0]
    np.testing.assert_allclose(got, ens.simulate(uu, yy[: ens.max_lag]), rtol=0, atol=TOL)


def test_wrong_shapes_are_named(model):
    from servo_pendulum.errors import DataError

    net = model.to_torch()
    with pytest.raises(DataError) as e:
        net.simulate(t(np.zeros((10, 3))), t(np.zeros((2, 2))))
    assert e.value.field == "u"
    with pytest.raises(DataError) as e:
        net.simulate(t(np.zeros((10, 1))), t(np.zeros((0, 2))))
    assert e.value.field == "y_init"


def test_ensemble_one_step_and_closed_loop_equal_the_numpy_ensemble():
    u, y = _data()
    members = [
        NarxModel.fit(
            u, y, structure="linear+tansig", input_lags=lag, output_lags=lag, hidden=3, max_epochs=8, seed=s, threads=1
        )
        for s, lag in ((0, 2), (1, 1), (2, 2))
    ]
    ens = NarxEnsemble(members, bound=([-0.3, -0.2], [0.3, 0.2]))
    L = ens.max_lag
    uu, yy = _data(120, seed=12)
    net = ens.to_torch()
    hist = [(uu[k - L : k], yy[k - L : k]) for k in range(L, len(uu))]
    got = net(t(np.stack([h[0] for h in hist])), t(np.stack([h[1] for h in hist]))).detach().numpy()
    np.testing.assert_allclose(got, ens.predict(uu, yy), rtol=0, atol=TOL)
    # The closed loop: the clipped median fed back, the voltage from it (reference: predict, step by step).
    w = np.random.default_rng(6).normal(0, 0.3, (40, 1))
    gain = np.array([[0.4, -0.2]])
    y_init, u_init = np.full((L, 2), 0.05), np.zeros((L, 1))
    ys, us = list(y_init), list(u_init)
    for k in range(L, len(w)):
        y_hat = ens.predict(np.vstack([us[-L:], [[0.0]]]), np.vstack([ys[-L:], [[0.0, 0.0]]]))[0]
        v = np.clip(w[k] - gain @ y_hat, -0.8, 0.8)
        ys.append(y_hat)
        us.append(v)
    y_t, u_t = net.closed_loop(t(w), t(y_init), t(u_init), t(gain), max_voltage=0.8)
    np.testing.assert_allclose(y_t[0].detach().numpy(), np.array(ys[L:]), rtol=0, atol=TOL)
    np.testing.assert_allclose(u_t[0].detach().numpy(), np.array(us[L:]), rtol=0, atol=TOL)
