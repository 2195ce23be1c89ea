"""identify.fit (recipe R3, shrunk with members=/configs=/curriculum=) and NarxEnsemble."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from servo_pendulum import identify
from servo_pendulum.errors import ConfigError, DataError, ModelFormatError
from servo_pendulum.identify import NarxEnsemble, NarxModel, RedundantRegressorWarning

SMALL = dict(members=2, configs=[(3, 3, 3)], curriculum=[(10, 10), (None, 40)])


def tanks(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Two cascaded tanks (Torricelli outflows), piecewise-constant pump input; y the lower level."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0.0, 1.0, n // 10 + 1), 10)[:n]
    x1 = x2 = 0.3
    y = np.zeros(n)
    for k in range(n):
        y[k] = x2
        x1 = max(x1 + 0.2 * (-np.sqrt(x1) + 0.6 * u[k]), 0.0)
        x2 = max(x2 + 0.2 * (np.sqrt(x1) - np.sqrt(x2)), 0.0)
    return u, y


@pytest.fixture(scope="module")
def data():
    u, y_true = tanks(600, 0)
    y = y_true + 0.02 * np.random.default_rng(1).standard_normal(len(y_true))
    uv, yv = tanks(600, 2)
    return u, y, uv, yv


@pytest.fixture(scope="module")
def ensemble(data):
    u, y, _, _ = data
    return identify.fit(u, y, dt=1.0, **SMALL)


def _rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.ravel(a) - np.ravel(b)) ** 2)))


def test_fit_recovers_the_noise_free_free_run_better_than_one_step_training(data, ensemble):
    u, y, uv, yv = data
    L = ensemble.max_lag
    ours = _rmse(ensemble.simulate(uv, yv[:L]), yv[L:])  # yv: noise-free
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RedundantRegressorWarning)
        one_step = []
        for s in range(3):
            m = NarxModel.fit(u, y, input_lags=3, output_lags=3, seed=s)
            one_step.append(_rmse(m.simulate(uv, yv[: m.max_lag]), yv[m.max_lag :]))
    # measured: 0.0039 (weight decay r = 1e-3, the cap; 0.0035 without) against 0.009-0.010 (noise std 0.02)
    assert ours < 0.6 * min(one_step)
    assert ours < 0.02


def test_weight_decay_follows_the_noise(data, ensemble):
    from servo_pendulum.identify.fit import DECAY, MAX_REGULARIZATION, noise_level

    u, y, uv, yv = data
    decay = ensemble.provenance["decay"]
    assert decay["arx_lags"] == [3, 3] and decay["arx_one_step_mse"] == pytest.approx(
        noise_level([(u[:, None], y[:, None])], 3, 3)
    )
    # Noise std 0.02 on a range of about 0.3: DECAY x ARX's MSE is above the cap.
    assert DECAY * decay["arx_one_step_mse"] > MAX_REGULARIZATION
    assert ensemble.provenance["refine"]["regularization"] == MAX_REGULARIZATION
    assert ensemble.members[0].provenance["refinement"]["regularization"] == MAX_REGULARIZATION
    # Noise-free and linear: ARX fits it, its one-step MSE is at rounding level, so is the decay (the
    # noise-free nonlinear tanks would not do: ARX's residual there is unmodelled dynamics, 8e-4).
    y_lin = np.convolve(u, np.r_[0.0, 0.1 * 0.8 ** np.arange(len(u))])[: len(u)]  # 0.8 y(k-1) + 0.1 u(k-1)
    clean = identify.fit(u, y_lin, dt=1.0, members=1, configs=[(1, 1, 2)], curriculum=[(10, 5)])
    assert clean.provenance["refine"]["regularization"] < 1e-9
    given = identify.fit(u, y, dt=1.0, regularization=0.0, **SMALL)
    assert given.provenance["refine"]["regularization"] == 0.0 and given.provenance["decay"] == "regularization given"
    with pytest.raises(ConfigError) as e:
        identify.fit(u, y, dt=1.0, regularization=1.5, **SMALL)
    assert e.value.field == "regularization"


def test_provenance_records_the_choices(ensemble):
    p = ensemble.provenance
    assert p["dt"] == 1.0 and p["recipe"] == "R3" and p["n_samples"] == 600
    assert p["configs"] == [[3, 3, 3]] and p["member_seeds"] == [0, 1]
    assert p["member_horizons"] == [[10, "full"], [10, "full"]]  # whole record: one window of 600 - max_lag
    assert len(p["member_wall_s"]) == 2 and "why" in p and p["bound"]["why"]


def test_default_recipe_is_the_spikes(data):
    from servo_pendulum.identify.fit import CONFIGS, CURRICULUM, MEMBERS

    assert CONFIGS == ((5, 3, 3), (4, 4, 5), (5, 5, 5), (6, 6, 5)) and MEMBERS == 10
    assert CURRICULUM == ((10, 20), (50, 20), (200, 20), (None, 300))


def test_simulate_is_aligned_with_y_from_max_lag_and_is_the_median(data, ensemble):
    _, _, uv, yv = data
    L = ensemble.max_lag
    p = ensemble.simulate(uv, yv[:L])
    assert p.shape == (len(uv) - L, 1)
    runs = ensemble.simulate_members(uv, yv[:L])
    assert runs.shape == (2, len(uv) - L, 1)
    np.testing.assert_array_equal(p, np.median(runs, axis=0))
    band = ensemble.spread(uv, yv[:L])
    assert band.shape == (2, len(uv) - L, 1) and np.all(band[0] <= band[1])
    # a member inside the bound runs as NarxModel.simulate does
    m = ensemble.members[0]
    np.testing.assert_array_equal(runs[0], m.simulate(uv[L - m.max_lag :], yv[L - m.max_lag : L]))
    assert ensemble.predict(uv, yv).shape == (len(uv) - L, 1)
    assert ensemble.k_step(uv, yv, 5).shape == (len(uv) - L - 4, 1)


def test_members_of_different_lags_align_on_the_largest(data):
    u, y, uv, yv = data
    e = identify.fit(u, y, dt=1.0, members=1, configs=[(2, 2, 2), (4, 3, 2)], curriculum=[(10, 5)])
    assert e.max_lag == 4 and e.input_lags == 4 and e.output_lags == [3]
    runs = e.simulate_members(uv, yv[:4])
    short = e.members[0]
    np.testing.assert_array_equal(runs[0], short.simulate(uv[2:], yv[2:4]))


def test_the_bound_clips_every_step(data, ensemble):
    _, _, uv, yv = data
    L = ensemble.max_lag
    lo, hi = (float(v) for v in np.quantile(yv, [0.3, 0.7]))  # inside the data's range
    tight = NarxEnsemble(ensemble.members, (lo, hi))
    runs = tight.simulate_members(uv, yv[:L])
    assert runs.min() >= lo and runs.max() <= hi
    assert np.any(runs == hi) and np.any(runs == lo)
    # fed back clipped: not the clipped unclipped run
    free = NarxEnsemble(ensemble.members).simulate_members(uv, yv[:L])
    assert not np.array_equal(runs, np.clip(free, lo, hi))
    # the clamped run (Rust, simulate(bound=)) is the one-step map applied to its own clipped past
    m = ensemble.members[0]
    uu = uv[L - m.max_lag :]
    yb = np.zeros((len(uu), 1))
    yb[: m.max_lag, 0] = np.ravel(yv[L - m.max_lag : L])
    for k in range(m.max_lag, len(uu)):
        yb[k] = np.clip(m.predict(uu[k - m.max_lag : k + 1], yb[k - m.max_lag : k + 1])[-1], lo, hi)
    np.testing.assert_allclose(runs[0], yb[m.max_lag :], rtol=1e-12, atol=1e-12)
    with pytest.raises(ConfigError) as e:
        m.simulate(uv, yv[:L], bound=(hi, lo))
    assert e.value.field == "bound"
    p = tight.predict(uv, yv)
    assert p.min() >= lo and p.max() <= hi


def test_bound_from_the_data(data):
    from servo_pendulum.identify.fit import output_bound

    y = np.r_[np.linspace(0.0, 1.0, 50), np.ones(3)][:, None]
    lo, hi, why = output_bound(y)
    assert lo[0] == pytest.approx(-0.2) and hi[0] == 1.0 and "saturation detected at the max" in why[0]
    lo, hi, why = output_bound(np.linspace(0.0, 1.0, 50)[:, None])
    assert hi[0] == pytest.approx(1.2) and "no saturation" in why[0]


def test_save_load_bit_for_bit(tmp_path, data, ensemble):
    _, _, uv, yv = data
    ensemble.save(tmp_path / "ens.npz")
    back = NarxEnsemble.load(tmp_path / "ens.npz")
    L = ensemble.max_lag
    np.testing.assert_array_equal(back.simulate(uv, yv[:L]), ensemble.simulate(uv, yv[:L]))
    np.testing.assert_array_equal(back.predict(uv, yv), ensemble.predict(uv, yv))
    assert back.provenance == ensemble.provenance
    np.testing.assert_array_equal(back.bound[0], ensemble.bound[0])
    NarxEnsemble(ensemble.members).save(tmp_path / "nobound.npz")
    assert NarxEnsemble.load(tmp_path / "nobound.npz").bound is None


def test_load_names_the_field(tmp_path, ensemble):
    ensemble.save(tmp_path / "ens.npz")
    with np.load(tmp_path / "ens.npz") as f:
        arrays = {
            k: f[k] for k in f.files if k != "checksum"
        }  # an edited file: without its checksum (a legacy file), checked field by field
    del arrays["member_1"]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ModelFormatError) as e:
        NarxEnsemble.load(tmp_path / "bad.npz")
    assert e.value.field == "member_1"
    arrays["member_1"] = np.frombuffer(b"not a model", dtype=np.uint8)
    np.savez(tmp_path / "bad2.npz", **arrays)
    with pytest.raises(ModelFormatError) as e:
        NarxEnsemble.load(tmp_path / "bad2.npz")
    assert e.value.field == "member_1"
    ensemble.members[0].save(tmp_path / "single.npz")
    with pytest.raises(ModelFormatError, match="format tag"):
        NarxEnsemble.load(tmp_path / "single.npz")


def test_bad_input_errors(data):
    u, y, _, _ = data
    bad = y.copy()
    bad[123] = np.nan
    with pytest.raises(DataError, match="sample 123") as e:
        identify.fit(u, bad, dt=1.0, **SMALL)
    assert e.value.field == "y"
    bad_u = u.copy()
    bad_u[7] = np.inf
    with pytest.raises(DataError, match="sample 7") as e:
        identify.fit(bad_u, y, dt=1.0, **SMALL)
    assert e.value.field == "u"
    for dt in (None, 0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ConfigError) as e:
            identify.fit(u, y, dt=dt, **SMALL)
        assert e.value.field == "dt"
    with pytest.raises(DataError, match="too short") as e:
        identify.fit(u[:8], y[:8], dt=1.0)
    assert e.value.field == "u"
    with pytest.raises(DataError, match="shorter than the lags") as e:
        identify.fit(u[:3], y[:3], dt=1.0, configs=[(3, 3, 3)])
    assert e.value.field == "u"
    with pytest.raises(DataError) as e:
        identify.fit(u, y[:-1], dt=1.0, **SMALL)
    assert e.value.field == "y"


def test_short_records_cap_the_lags(data):
    u, y, _, _ = data
    e = identify.fit(u[:40], y[:40], dt=1.0, members=1, curriculum=[(10, 2)])
    assert e.max_lag == 4 and "capped at 4" in e.provenance["config_note"]


def test_episodes(data):
    u, y, uv, yv = data
    e = identify.fit([u[:300], u[300:]], [y[:300], y[300:]], dt=1.0, **SMALL)
    assert e.provenance["n_episodes"] == 2
    assert e.provenance["member_horizons"][0] == [10, "full"]  # one whole-episode window each
    assert e.members[0].provenance["refinement"]["windows"] == [2, 0]
    # Episodes of different lengths: each is one window of its own length, none dropped.
    uneven = identify.fit([u[:200], u[200:]], [y[:200], y[200:]], dt=1.0, **SMALL)
    assert uneven.members[0].provenance["refinement"]["windows"] == [2, 0]
    pairs = identify.fit([(u[:300], y[:300]), (u[300:], y[300:])], dt=1.0, **SMALL)
    np.testing.assert_array_equal(pairs.simulate(uv, yv[:3]), e.simulate(uv, yv[:3]))


def test_workers_do_not_change_the_result(data):
    u, y, uv, yv = data
    kw = dict(members=2, configs=[(2, 2, 2)], curriculum=[(10, 5)])
    a = identify.fit(u, y, dt=1.0, workers=1, **kw)
    b = identify.fit(u, y, dt=1.0, workers=2, **kw)
    np.testing.assert_array_equal(a.simulate(uv, yv[:2]), b.simulate(uv, yv[:2]))
