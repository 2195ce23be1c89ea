"""Surrogates that survive free run: the linear+tansig structure, increments, multi-step refinement,
the redundant-regressor guard, closed-loop stability at upright, and the v2 model file."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
from arx_reference import ArxModel

from servo_pendulum.identify import FallWarning, ModelFormatError, NarxModel, collect, stability
from servo_pendulum.identify.narx import RedundantRegressorWarning
from servo_pendulum.identify.study import excitation


@pytest.fixture(scope="module")
def data():
    return collect(30, noise_std=5.0, seed=11)


@pytest.fixture(scope="module")
def heldout():
    return collect(10, noise_std=5.0, seed=12)


def _fit(data, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RedundantRegressorWarning)
        return NarxModel.fit_dataset(data, **kw)


def test_linear_term_alone_reproduces_least_squares_arx(data, heldout):
    lin = _fit(data, input_lags=1, output_lags=1, hidden=0, structure="linear+tansig", division="none", max_epochs=0)
    arx = ArxModel.fit([(data.u, data.y)], input_lags=1, output_lags=1)
    assert lin.n_params == arx.n_params == 4 * 6
    one, ref = lin.predict(heldout.u, heldout.y), arx.predict(heldout.u, heldout.y)
    scale = np.abs(heldout.y).max(axis=0)
    assert np.all(np.abs(one - ref) <= 1e-9 * scale)
    k = np.asarray(heldout.metadata["gain"])
    w = excitation(heldout)
    y_lin, _ = lin.simulate_closed_loop(w, heldout.y, heldout.u, k, max_voltage=24.0)
    y_arx, _ = arx.simulate_closed_loop(w, heldout.y, heldout.u, k, max_voltage=24.0)
    assert np.all(np.abs(y_lin - y_arx) <= 1e-8 * scale)
    np.testing.assert_allclose(
        lin.k_step(heldout.u, heldout.y, 25), arx.k_step(heldout.u, heldout.y, 25), rtol=0, atol=1e-8 * scale.max()
    )
    np.testing.assert_allclose(lin.regressor_jacobian(), arx.regressor_jacobian(), rtol=1e-8, atol=1e-10)


def test_linear_tansig_starts_at_arx_and_only_improves(data):
    start = _fit(
        data,
        input_lags=1,
        output_lags=1,
        hidden=5,
        structure="linear+tansig",
        normalization="standard",
        division="none",
        max_epochs=0,
    )
    arx = _fit(
        data,
        input_lags=1,
        output_lags=1,
        hidden=0,
        structure="linear+tansig",
        normalization="standard",
        division="none",
        max_epochs=0,
    )
    trained = _fit(
        data,
        input_lags=1,
        output_lags=1,
        hidden=5,
        structure="linear+tansig",
        normalization="standard",
        division="none",
        max_epochs=20,
        min_grad=0.0,
    )
    p_arx = arx.history["perf"][0]
    assert start.history["perf"][0] == pytest.approx(p_arx, rel=1e-9)
    assert trained.history["perf"][trained.best_epoch] < p_arx
    assert np.all(np.diff(trained.history["perf"]) <= 0), "trainlm accepts only steps that lower the error"
    assert trained.structure == "linear+tansig" and trained.linear and "linear+tansig" in repr(trained)


def test_redundant_regressors_are_warned_about(data):
    with pytest.warns(RedundantRegressorWarning, match="output_lags=1"):
        NarxModel.fit_dataset(data, input_lags=2, output_lags=2, hidden=2, max_epochs=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RedundantRegressorWarning)
        NarxModel.fit_dataset(data, input_lags=1, output_lags=1, hidden=2, max_epochs=1)
        # Measurement noise on the states breaks the exact dependence.
        noisy = np.random.default_rng(0).normal(0.0, 1e-3, data.y.shape) * data.y.std(axis=0)
        NarxModel.fit(data.u, data.y + noisy, input_lags=2, output_lags=2, hidden=2, max_epochs=1)


def test_plant_and_model_spectral_radius(data):
    k = np.asarray(data.metadata["gain"])
    rho_plant = stability.plant_spectral_radius("paper", k, 0.01)
    assert rho_plant == pytest.approx(0.978, abs=5e-4)  # MODEL.md: poles -2+-2j, -6, -8 sampled at 0.01 s
    # The zero-order-hold sampling agrees with differentiating the simulator's own step (RK4).
    from servo_pendulum import _native
    from servo_pendulum.envs import design

    core = _native.EnvCore(
        design.resolve_params("paper"),
        _native.EnvConfig(
            dt=0.01, substeps=8, max_voltage=float("inf"), x_limit=float("inf"), theta_limit=float("inf")
        ),
    )

    def step(state, volts):
        core.reset(list(state))
        core.step(np.array([volts], dtype=np.float32))
        return np.asarray(core.state, dtype=np.float64)

    h = 1e-6
    ad_fd = np.column_stack([(step(h * e, 0.0) - step(-h * e, 0.0)) / (2 * h) for e in np.eye(4)])
    bd_fd = (step(np.zeros(4), 1e-3) - step(np.zeros(4), -1e-3)) / 2e-3
    ad, bd = stability.plant_discrete("paper", 0.01)
    np.testing.assert_allclose(ad, ad_fd, rtol=0, atol=1e-7)
    np.testing.assert_allclose(bd[:, 0], bd_fd, rtol=1e-4, atol=1e-8)
    arx = ArxModel.fit([(data.u, data.y)], input_lags=1, output_lags=1)
    assert stability.model_spectral_radius(arx, k) == pytest.approx(rho_plant, abs=1e-3)


def test_closed_loop_matrix_is_the_linear_models_closed_loop(data):
    """For a linear model the closed-loop matrix reproduces its closed-loop free run exactly."""
    arx = ArxModel.fit([(data.u, data.y)], input_lags=2, output_lags=[2, 1, 2, 1])
    k = np.asarray(data.metadata["gain"])
    a = stability.closed_loop_matrix(arx, k)
    # Remove the bias: the linear part's response from a state z0, w = 0.
    bias = arx.coef[-1].copy()
    arx.coef[-1] = 0.0
    try:
        y0 = np.array([[0.01, 0.0, 0.02, -0.1], [0.012, 0.01, 0.018, -0.05]])  # rows k-2, k-1
        u0 = np.array([[0.5], [-0.3]])
        y_hat, u_hat = arx.simulate_closed_loop(np.zeros((40, 1)), y0, u0, k)
    finally:
        arx.coef[-1] = bias
    z = np.concatenate([y0[1], y0[0], u0[1], u0[0]])
    for step in range(38):
        z = a @ z
        np.testing.assert_allclose(z[:4], y_hat[step], rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(z[8:9], u_hat[step], rtol=1e-9, atol=1e-13)


def test_closed_loop_refinement_stabilises_the_papers_network(data, heldout):
    """The paper's recipe gives a network unstable in closed loop; refining it on closed-loop
    windows brings its closed-loop spectral radius below 1 and its free run back."""
    k = np.asarray(data.metadata["gain"])
    paper = _fit(data, input_lags=2, output_lags=2, hidden=6, max_epochs=100, seed=1)
    rho0 = stability.model_spectral_radius(paper, k)
    refined = paper.refine(
        data.u, data.y, horizon=20, w=excitation(data), gain=k, max_voltage=24.0, max_epochs=40, min_grad=0.0
    )
    rho1 = stability.model_spectral_radius(refined, k)
    assert rho0 > 1.0, f"the paper's network should be unstable here (rho {rho0})"
    assert rho1 < 1.0, f"refined rho {rho1}"
    w = excitation(heldout)

    def fit_theta(m):
        y_hat, _ = m.simulate_closed_loop(w, heldout.y, heldout.u, k, max_voltage=24.0)
        y = heldout.y[m.max_lag :, 2]
        if not np.all(np.isfinite(y_hat)):
            return -np.inf
        return 100 * (1 - np.linalg.norm(y - y_hat[:, 2]) / np.linalg.norm(y - y.mean()))

    assert fit_theta(refined) > 50.0 > fit_theta(paper)
    rec = refined.provenance["refinement"]
    assert rec["closed_loop"] and rec["horizon"] == 20 and sum(rec["windows"]) == (len(data) - 2) // 20
    assert refined.history["perf"][refined.best_epoch] < refined.history["perf"][0]
    assert paper.stop_reason != "interrupted" and refined.provenance["training"] == paper.provenance["training"]


def test_open_loop_refinement_lowers_multi_step_error(data, heldout):
    base = _fit(data, input_lags=1, output_lags=1, hidden=4, max_epochs=15, normalization="standard", seed=3)
    refined = base.refine_dataset(data, horizon=20, max_epochs=15, min_grad=0.0, validation_fraction=0.0)
    assert refined.stop_reason in ("epochs", "mu_max", "min_grad")
    perf = refined.history["perf"]
    assert perf[-1] < perf[0]
    err = lambda m: np.sqrt(np.mean((m.k_step(heldout.u, heldout.y, 20) - heldout.y[20:]) ** 2, axis=0))  # noqa: E731
    assert np.mean(err(refined) / err(base)) < 1.0


def test_refine_rejects_bad_arguments(data):
    m = _fit(data, input_lags=1, output_lags=1, hidden=2, max_epochs=1)
    k = np.asarray(data.metadata["gain"])
    with pytest.raises(ValueError, match="needs the excitation w"):
        m.refine(data.u, data.y, gain=k)
    with pytest.raises(ValueError, match="needs the controller gain"):
        m.refine(data.u, data.y, w=excitation(data))
    with pytest.raises(ValueError, match="gain must have shape"):
        m.refine(data.u, data.y, w=excitation(data), gain=np.ones(3))
    with pytest.raises(ValueError, match="long enough"):
        m.refine(data.u, data.y, horizon=10**6)
    with pytest.raises(ValueError, match="horizon"):
        m.refine(data.u, data.y, horizon=0)
    with pytest.raises(ValueError, match="NaN"):
        m.refine(data.u, np.where(np.arange(len(data))[:, None] == 5, np.nan, data.y))
    with pytest.raises(ValueError, match="closed-loop refinement needs a dataset"):
        m.refine_dataset(
            type("Bare", (), {"u": data.u, "y": data.y, "episode": data.episode, "metadata": {}})(), closed_loop=True
        )
    with pytest.raises(TypeError, match="unknown trainlm option"):
        m.refine(data.u, data.y, mu_start=1.0)


def test_structure_and_increment_arguments_are_checked(data):
    with pytest.raises(ValueError, match="structure"):
        NarxModel.fit_dataset(data, structure="deep")
    with pytest.raises(ValueError, match="hidden must be a positive"):
        NarxModel.fit_dataset(data, hidden=0)
    with pytest.raises(ValueError, match="increment"):
        NarxModel.fit_dataset(data, output_lags=[1, 1, 0, 1], increment=True)


def test_improved_model_saves_reloads_and_free_runs_identically(tmp_path, data, heldout):
    m = _fit(
        data,
        input_lags=1,
        output_lags=1,
        hidden=4,
        structure="linear+tansig",
        increment=True,
        normalization="standard",
        max_epochs=5,
    )
    m = m.refine_dataset(data, horizon=10, max_epochs=3)
    path = tmp_path / "m.npz"
    m.save(path)
    with np.load(path) as f:
        assert int(f["format_version"]) == 2 and bool(f["linear"]) and bool(f["increment"])
    back = NarxModel.load(path)
    assert (back.linear, back.increment, back.n_params) == (True, True, m.n_params)
    k = np.asarray(heldout.metadata["gain"])
    w = excitation(heldout)
    a = m.simulate_closed_loop(w, heldout.y, heldout.u, k, max_voltage=24.0)
    b = back.simulate_closed_loop(w, heldout.y, heldout.u, k, max_voltage=24.0)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(m.simulate(heldout.u, heldout.y), back.simulate(heldout.u, heldout.y))
    assert back.provenance["refinement"]["horizon"] == 10
    again = pickle.loads(pickle.dumps(m))
    assert again.increment and np.array_equal(again.simulate(heldout.u, heldout.y), m.simulate(heldout.u, heldout.y))
    # A paper network stays a version-1 file (readable by earlier releases).
    paper = _fit(data, hidden=2, max_epochs=1)
    paper.save(tmp_path / "p.npz")
    with np.load(tmp_path / "p.npz") as f:
        assert int(f["format_version"]) == 1 and "linear" not in f.files
    assert NarxModel.load(tmp_path / "p.npz").structure == "paper"
    # A version-2 file without its structure flags is named as such.
    with np.load(path) as f:
        fields = {
            k: f[k] for k in f.files if k not in ("linear", "checksum")
        }  # an edited file: without its checksum (a legacy file), checked field by field
    np.savez(tmp_path / "broken.npz", **fields)
    with pytest.raises(ModelFormatError, match="missing 'linear'"):
        NarxModel.load(tmp_path / "broken.npz")
    fields["format_version"] = np.array(3)
    np.savez(tmp_path / "future.npz", **fields)
    with pytest.raises(ModelFormatError, match="reads 1, 2"):
        NarxModel.load(tmp_path / "future.npz")


def test_fall_data_still_refines(data):
    """Episodes cut by falls are shorter than others; windows never cross an episode boundary."""
    with pytest.warns(FallWarning):
        falls = collect(2.0, noise_std=5.0, gain=[0, 0, 0, 0], episodes=4, seed=5, initial_state=[0, 0, 0.01, 0])
    m = _fit(data, input_lags=1, output_lags=1, hidden=2, structure="linear+tansig", max_epochs=2)
    refined = m.refine_dataset(falls, horizon=10, max_epochs=2, validation_fraction=0.0)
    lengths = [len(e) for e in falls.episodes()]
    assert sum(refined.provenance["refinement"]["windows"]) == sum((n - 1) // 10 for n in lengths)


def test_a_horizon_curriculum_runs_each_stage_from_the_last(data):
    m = _fit(data, input_lags=1, output_lags=1, hidden=2, max_epochs=3)
    k = np.asarray(data.metadata["gain"])
    staged = m.refine(data.u, data.y, horizon=(2, 5), w=excitation(data), gain=k, max_epochs=3, min_grad=0.0)
    rec = staged.provenance["refinement"]
    assert rec["horizon"] == [2, 5] and [s["horizon"] for s in rec["stages"]] == [2, 5]
    assert rec["stages"][1]["windows"] == [round(0.85 * ((len(data) - 1) // 5)), round(0.15 * ((len(data) - 1) // 5))]
    one = m.refine(data.u, data.y, horizon=2, w=excitation(data), gain=k, max_epochs=3, min_grad=0.0)
    two = one.refine(data.u, data.y, horizon=5, w=excitation(data), gain=k, max_epochs=3, min_grad=0.0)
    assert np.array_equal(two.simulate(data.u[:200], data.y), staged.simulate(data.u[:200], data.y))
    for bad in ((5, 2), (), (0, 3)):
        with pytest.raises(ValueError, match="increasing sequence"):
            m.refine(data.u, data.y, horizon=bad)


def test_refinement_progress_can_stop_it_and_keeps_the_best(data):
    m = _fit(data, input_lags=1, output_lags=1, hidden=3, max_epochs=3)
    seen = []

    def progress(epoch, perf, vperf, mu, gradient, val_fail):
        seen.append((epoch, perf))
        return epoch < 2

    r = m.refine_dataset(data, horizon=10, max_epochs=50, min_grad=0.0, progress=progress)
    assert r.stop_reason == "interrupted" and [e for e, _ in seen] == [0, 1, 2]
    assert r.history["perf"][r.best_epoch] <= r.history["perf"][0]

    def boom(*args):
        raise RuntimeError("callback failed")

    with pytest.raises(RuntimeError, match="callback failed"):
        m.refine_dataset(data, horizon=10, max_epochs=5, progress=boom)


def test_seeded_fits_and_refinements_repeat_bit_for_bit(data):
    def run():
        m = _fit(
            data,
            input_lags=1,
            output_lags=1,
            hidden=4,
            structure="linear+tansig",
            normalization="standard",
            max_epochs=5,
            seed=7,
        )
        return m.refine(
            data.u, data.y, horizon=10, w=excitation(data), gain=data.metadata["gain"], max_epochs=3, seed=7, threads=2
        )

    a, b = run(), run()
    assert np.array_equal(a._net.state()["weights"], b._net.state()["weights"])
    assert np.array_equal(a.history["perf"], b.history["perf"])
