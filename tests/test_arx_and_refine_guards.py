"""Logged-data friction of issue 11: the sample time in the provenance, the exported ArxModel, the
redundant-regressor advice that fits its case, refine's validation never silently off, per-stage
epochs of a curriculum, and the named error of a start whose free run overflows."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from arx_reference import ArxModel as ReferenceArx

from servo_pendulum import _native
from servo_pendulum.errors import ConfigError, TrainingError
from servo_pendulum.identify import (
    ArxModel,
    NarxModel,
    NoValidationWarning,
    RedundantRegressorWarning,
    collect,
)
from servo_pendulum.identify.surrogate import train_candidates


def _tanks_path() -> Path:
    roots = [os.environ.get("SERVO_PENDULUM_SHARED"), Path(__file__).resolve().parents[2] / "shared", "/work/shared"]
    paths = [Path(r) / "data" / "cascaded_tanks.csv" for r in roots if r]
    return next((p for p in paths if p.exists()), paths[0])


def tanks(n: int = 1024, noise: float = 0.003, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two cascaded tanks (Torricelli outflows, 4 Euler sub-steps per sample), a multisine pump
    voltage, one level measured with Gaussian noise: a stand-in for the Cascaded Tanks benchmark."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    f = np.arange(1, 60) / n * 2
    u = 4.0 + 0.15 * np.sum(np.sin(2 * np.pi * f[:, None] * t + rng.uniform(0, 2 * np.pi, (len(f), 1))), axis=0)
    x = np.array([4.0, 4.0])
    y = np.empty(n)
    for k in range(n):
        y[k] = x[1]
        for _ in range(4):
            q1, q2 = 0.1 * np.sqrt(max(x[0], 0.0)), 0.1 * np.sqrt(max(x[1], 0.0))
            x = x + np.array([0.05 * u[k] - q1, q1 - q2])
    return u, y + rng.normal(0.0, noise, n)


@pytest.fixture(scope="module")
def logged():
    return tanks()


@pytest.fixture(scope="module")
def data():
    return collect(10.0, noise_std=5.0, seed=11)


def _smallest_ratio(u, y, lags):
    from servo_pendulum.identify.arx import regressor_matrix

    x = regressor_matrix(u, y, lags, [lags])[0]
    lo, hi = x.min(axis=0), x.max(axis=0)
    sv = np.linalg.svd(np.hstack([2 * (x - lo) / (hi - lo) - 1, np.ones((len(x), 1))]), compute_uv=False)
    return sv[-1] / sv[0]


# 1. The sample time -----------------------------------------------------------------------------


def test_fit_records_the_sample_time_when_given(logged, data):
    u, y = logged
    m = NarxModel.fit(u, y, input_lags=1, output_lags=1, hidden=1, max_epochs=1, dt=4.0, metadata={"rig": "a"})
    assert m.provenance["dataset"] == {"rig": "a", "dt": 4.0}
    assert "dt" not in NarxModel.fit(u, y, input_lags=1, output_lags=1, hidden=1, max_epochs=1).provenance["dataset"]
    ds = NarxModel.fit_dataset(data, input_lags=1, output_lags=1, hidden=1, max_epochs=1)
    assert ds.provenance["dataset"]["dt"] == data.dt == 0.01
    for bad in (0.0, -4.0, np.nan, np.inf, "fast"):
        with pytest.raises(ConfigError, match="dt") as e:
            NarxModel.fit(u, y, input_lags=1, output_lags=1, hidden=1, max_epochs=1, dt=bad)
        assert e.value.field == "dt"
    with pytest.raises(ConfigError, match="disagrees") as e:
        NarxModel.fit(u, y, input_lags=1, output_lags=1, hidden=1, max_epochs=1, dt=4.0, metadata={"dt": 1.0})
    assert e.value.field == "dt"


# 2. One ARX -------------------------------------------------------------------------------------


def test_arx_model_is_the_least_squares_narx_model_train_uses(logged, data, tmp_path):
    u, y = logged
    m = ArxModel.fit(u, y, input_lags=3, output_lags=3, dt=4.0)
    assert isinstance(m, NarxModel) and m.hidden == 0 and m.structure == "linear+tansig" and m.n_params == 7
    assert m.provenance["dataset"]["dt"] == 4.0 and m.max_lag == 3
    ref = ReferenceArx.fit([(u[:, None], y[:, None])], input_lags=3, output_lags=3)
    assert np.allclose(m.predict(u, y), ref.predict(u[:, None], y[:, None]), rtol=0, atol=1e-9 * np.abs(y).max())
    free = m.simulate(u, y[:3])
    assert free.shape == (len(y) - 3, 1) and np.sqrt(np.mean((free[:, 0] - y[3:]) ** 2)) < 0.1 * y.std()
    assert m.k_step(u, y, 5).shape == (len(y) - 3 - 4, 1)
    m.save(tmp_path / "arx.npz")
    back = NarxModel.load(tmp_path / "arx.npz")
    assert np.array_equal(back.simulate(u, y[:3]), free) and back.provenance == m.provenance
    # Exactly `servo-pendulum train`'s arx candidate.
    (cand,) = train_candidates(data, names=["arx"])
    same = ArxModel.fit(data.u, data.y, input_lags=1, output_lags=1, episode=data.episode, dt=data.dt)
    assert np.array_equal(same._net.state()["weights"], cand.model._net.state()["weights"])
    assert same.provenance["dataset"]["dt"] == cand.model.provenance["dataset"]["dt"]


# 3. The redundant-regressor advice --------------------------------------------------------------


def test_one_noisy_output_with_many_lags_is_not_called_redundant(logged):
    u, y = logged
    # The old threshold (1e-4) fired here; the ratio is a noisy measurement's, not a dependence.
    assert 1e-6 < _smallest_ratio(u, y, 8) < 1e-4
    with warnings.catch_warnings():
        warnings.simplefilter("error", RedundantRegressorWarning)
        ArxModel.fit(u, y, input_lags=8, output_lags=8)


def test_cascaded_tanks_lags_5_do_not_warn():
    path = _tanks_path()
    if not path.exists():
        pytest.skip(f"the cascaded-tanks benchmark data is not at {path}")
    raw = np.genfromtxt(path, delimiter=",", names=True)
    assert 1e-6 < _smallest_ratio(raw["uEst"], raw["yEst"], 5) < 1e-4
    with warnings.catch_warnings():
        warnings.simplefilter("error", RedundantRegressorWarning)
        ArxModel.fit(raw["uEst"], raw["yEst"], input_lags=5, output_lags=5, dt=4.0)


def test_the_rank_check_reduces_the_rows_without_moving_the_singular_values(data):
    from servo_pendulum.identify.arx import regressor_matrix
    from servo_pendulum.identify.narx_options import _QR_ROWS, _triangular_factor

    x = regressor_matrix(data.u, data.y, 2, [2, 2, 2, 2])[0]
    x = np.hstack([2 * (x - x.min(axis=0)) / np.ptp(x, axis=0) - 1, np.ones((len(x), 1))])
    assert len(x) > 3 * _QR_ROWS  # several reductions
    r = _triangular_factor(x)
    assert r.shape == (x.shape[1], x.shape[1])
    _, sv, vt = np.linalg.svd(x, full_matrices=False)
    _, sv_r, vt_r = np.linalg.svd(r, full_matrices=False)
    # Equal to rounding, the near-null ones of this noise-free full state included.
    np.testing.assert_allclose(sv_r, sv, rtol=0, atol=1e-14 * sv[0])
    assert sv[-1] < 1e-10 * sv[0]
    np.testing.assert_allclose(np.abs(vt_r[:7]), np.abs(vt[:7]), atol=1e-9)
    assert np.sum(sv_r < 1e-6 * sv_r[0]) == np.sum(sv < 1e-6 * sv[0]) >= 3


def test_the_advice_fits_the_case(data):
    rng = np.random.default_rng(0)
    u = rng.normal(size=500)
    y = np.zeros(500)
    for k in range(499):
        y[k + 1] = 0.9 * y[k] + 0.1 * u[k]  # first order, noise-free: lags 2 are one too many
    with pytest.warns(RedundantRegressorWarning, match="fewer lags") as rec:
        ArxModel.fit(u, y, input_lags=2, output_lags=2)
    assert "full-state" not in str(rec[0].message) and "delayed outputs" in str(rec[0].message)
    # One sine as the input: u(k-3) = 2 cos(w) u(k-2) - u(k-1), whatever the noise on y.
    sine = np.sin(0.3 * np.arange(500))
    with pytest.warns(RedundantRegressorWarning, match="delayed inputs") as rec:
        ArxModel.fit(sine, y + rng.normal(0, 0.1, 500), input_lags=3, output_lags=1)
    assert "full-state" not in str(rec[0].message)
    # Noise-free full state with lags 2: the advice about full-state outputs.
    with pytest.warns(RedundantRegressorWarning, match="full-state.*output_lags=1"):
        ArxModel.fit(data.u, data.y, input_lags=2, output_lags=2)


# 4. Validation never silently off; per-stage epochs ---------------------------------------------


def test_refine_at_full_length_validates_on_the_held_out_tail(logged):
    u, y = logged
    m = ArxModel.fit(u, y, input_lags=2, output_lags=2)
    full = len(y) - m.max_lag
    # One window of the whole record: the windows' fraction rounds to none, so the tail validates.
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoValidationWarning)
        r = m.refine(u, y, horizon="full", max_epochs=3)
    rec = r.provenance["refinement"]
    tail = int(np.ceil(0.15 * full))
    assert rec["windows"] == [1, 1] and rec["validation"] == 1 and rec["holdout"] == "tail"
    assert np.isfinite(r.history["vperf"]).all()
    # The validation MSE is the free run over the tail from the measured history before it.
    scale = 2.0 / (y.max() - y.min())  # standard normalisation: mapminmax units of the fit's data
    start = len(y) - tail
    sim = m.simulate(u[start - m.max_lag :], y[start - m.max_lag : start])
    v0 = np.mean((scale * (y[start:] - np.ravel(sim))) ** 2)
    assert r.history["vperf"][0] == pytest.approx(v0, rel=1e-9)
    # A fixed horizon as long as the record leaves no training window before the tail: a named error.
    with pytest.raises(ConfigError, match='horizon="full"') as e:
        m.refine(u, y, horizon=full, max_epochs=1)
    assert e.value.field == "validation_fraction"
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoValidationWarning)
        quiet = m.refine(u, y, horizon=full, max_epochs=1, validation_fraction=0.0)
        assert quiet.provenance["refinement"]["validation"] == "off"
        assert quiet.provenance["refinement"]["holdout"] is None
        held = m.refine(u, y, horizon=50, max_epochs=1)
    assert held.provenance["refinement"]["validation"] == held.provenance["refinement"]["windows"][1] > 0
    assert held.provenance["refinement"]["holdout"] == "windows"
    tail_held = m.refine(u, y, horizon=50, max_epochs=1, holdout="tail")
    assert tail_held.provenance["refinement"]["windows"][1] == 1
    # Two episodes of one free step each: too few windows for the windows' fraction and no room
    # for a tail: no validation, and it says so.
    with pytest.warns(NoValidationWarning, match="no episode has room"):
        m.refine(u[:6], y[:6], episode=[0, 0, 0, 1, 1, 1], horizon="full", max_epochs=1)


def test_regularization_is_weight_decay(logged):
    u, y = logged
    m = NarxModel.fit(u, y, input_lags=2, output_lags=2, hidden=3, structure="linear+tansig", max_epochs=0, seed=1)
    plain = m.refine(u, y, horizon=50, max_epochs=10, validation_fraction=0.0)
    decayed = m.refine(u, y, horizon=50, max_epochs=10, validation_fraction=0.0, regularization=0.5)

    def weights(model):
        return np.asarray(model._net.state()["weights"])

    assert np.sum(weights(decayed) ** 2) < 0.5 * np.sum(weights(plain) ** 2)
    assert decayed.provenance["refinement"]["regularization"] == 0.5
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ConfigError) as e:
            m.refine(u, y, horizon=50, max_epochs=1, regularization=bad)
        assert e.value.field == "regularization"


def test_max_epochs_per_curriculum_stage(logged):
    u, y = logged
    m = ArxModel.fit(u, y, input_lags=1, output_lags=1)
    r = m.refine(u, y, horizon=(5, 20), max_epochs=(1, 3), min_grad=0.0)
    rec = r.provenance["refinement"]
    assert rec["max_epochs"] == [1, 3] and [s["max_epochs"] for s in rec["stages"]] == [1, 3]
    assert len(r.history["epoch"]) <= 4 and r.history["epoch"][-1] <= 3
    for bad in ((1, 2, 3), (1,), (1, -1), (1, 2.5)):
        with pytest.raises(ConfigError, match="max_epochs") as e:
            m.refine(u, y, horizon=(5, 20), max_epochs=bad)
        assert e.value.field == "max_epochs"
    assert m.refine(u, y, horizon=5, max_epochs=(2,)).provenance["refinement"]["max_epochs"] == 2


# 5. A start whose free run overflows ------------------------------------------------------------


def _unstable(m: NarxModel, factor: float) -> NarxModel:
    """``m`` with every weight multiplied by ``factor``: an ARX whose free run grows like factor**k."""
    s = m._net.state()
    net = _native.NarxNet.from_parts(
        s["input_lags"],
        s["output_lags"],
        s["n_inputs"],
        s["hidden"],
        np.asarray(s["weights"]) * factor,
        s["input_min"],
        s["input_max"],
        s["output_min"],
        s["output_max"],
        s["linear"],
        s["increment"],
    )
    return NarxModel(net, {}, m.provenance)


def test_a_diverging_start_names_the_way_out(logged):
    u, y = logged
    bad = _unstable(ArxModel.fit(u, y, input_lags=1, output_lags=1), 3.0)
    with np.errstate(all="ignore"):
        assert not np.all(np.isfinite(bad.simulate(u, y)))
    full = len(y) - 1
    with pytest.raises(TrainingError, match=rf"not finite.*curriculum.*horizon=\(10, 50, {full}\).*ARX") as e:
        bad.refine(u, y, horizon=full, max_epochs=2, validation_fraction=0.0)
    assert e.value.field == "horizon"
    with pytest.raises(TrainingError, match=r"earlier stages \(horizons \[10, 50\]\).*more epochs") as e:
        bad.refine(u, y, horizon=(10, 50, full), max_epochs=(1, 1, 1), validation_fraction=0.0)
    assert e.value.field == "horizon"
    # What the message says works: the curriculum with epochs on its short stages.
    fixed = bad.refine(u, y, horizon=(10, 50, full), max_epochs=(20, 20, 2), validation_fraction=0.0)
    assert np.all(np.isfinite(fixed.simulate(u, y)))
