"""The free run's initial conditions estimated from a measured warm-up (identify/initial.py)."""

from __future__ import annotations

import numpy as np
import pytest

from servo_pendulum.errors import ConfigError, DataError
from servo_pendulum.identify import ArxModel, NarxEnsemble
from servo_pendulum.identify.initial import estimate_initial


def _plant(u: np.ndarray) -> np.ndarray:
    """A slow second-order system (poles 0.875 +- 0.06j): errors in its start decay slowly. Linear,
    so that ARX fitted on its noise-free data is exact and the start is the only error left."""
    y = np.zeros(len(u))
    for k in range(2, len(u)):
        y[k] = 1.75 * y[k - 1] - 0.77 * y[k - 2] + 0.05 * u[k - 1] + 0.02 * u[k - 2]
    return y


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(3)
    u = np.repeat(rng.uniform(-2, 2, 400), 5)
    y = _plant(u)
    # A model that knows the dynamics (fitted on noise-free data), so the start is the error left.
    model = ArxModel.fit(u, y, input_lags=2, output_lags=2)
    return u, y, model, rng


def _errors(model, u, y, noisy, warmup, starts, horizon):
    """Free-run RMSE against the noise-free truth over ``horizon`` steps after the warm-up."""
    L = model.max_lag
    out = []
    for s in starts:
        seg_u, seg_noisy, seg_true = u[s : s + L + horizon], noisy[s : s + L + horizon], y[s : s + L + horizon]
        run = np.ravel(model.simulate(seg_u, seg_noisy, warmup=warmup))
        out.append(np.sqrt(np.mean((run - seg_true[L:]) ** 2)))
    return np.asarray(out)


def test_the_estimate_brings_a_noisy_start_closer_to_the_truth(setup):
    u, y, model, rng = setup
    noisy = y + rng.normal(0, 0.05 * np.std(y), len(y))
    starts = np.arange(0, 1800, 60)
    measured = _errors(model, u, y, noisy, 0, starts, 60)
    estimated = _errors(model, u, y, noisy, 20, starts, 60)
    # The free-run error from the measured start is its noise fed back through poles near 0.9.
    assert np.median(estimated) < 0.3 * np.median(measured)  # measured here: 0.0087 against 0.079
    assert np.mean(estimated < measured) > 0.8  # 28 of 30 starts


def test_noise_free_starts_stay_where_they_are(setup):
    u, y, model, _ = setup
    y0 = estimate_initial(model, u[:30], y[:30], warmup=20)
    assert y0.shape == (2, 1)
    np.testing.assert_allclose(y0[:, 0], y[:2], atol=1e-6 * np.std(y))


def test_ensembles_take_the_warmup_too(setup):
    u, y, model, rng = setup
    ens = NarxEnsemble([model, model])
    noisy = y + rng.normal(0, 0.05 * np.std(y), len(y))
    a = ens.simulate(u[:100], noisy[:30], warmup=20)
    b = model.simulate(u[:100], noisy[:30], warmup=20)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    assert a.shape == (98, 1)


def test_bad_warmups_are_named(setup):
    u, y, model, _ = setup
    with pytest.raises(DataError, match="first 22 samples") as e:
        model.simulate(u[:100], y[:10], warmup=20)
    assert e.value.field == "y_init"
    for bad in (-1, 2.5):
        with pytest.raises(ConfigError) as e:
            estimate_initial(model, u, y, warmup=bad)
        assert e.value.field == "warmup"
