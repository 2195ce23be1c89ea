"""Closed-loop collection and the Dataset file format."""

import json
import warnings

import numpy as np
import pytest

from servo_pendulum import _native
from servo_pendulum.envs import linearize, lsvf_gain, resolve_params
from servo_pendulum.identify import (
    FORMAT_VERSION,
    IP02_ENCODER_QUANTIZATION,
    Dataset,
    DatasetFormatError,
    FallWarning,
    collect,
    collect_wide,
)


def test_shapes_metadata_and_alignment():
    data = collect(5.0, seed=1)
    assert data.u.shape == (500, 1) and data.y.shape == (500, 4) and data.t.shape == (500,)
    assert data.dt == 0.01 and data.n_episodes == 1
    np.testing.assert_allclose(data.t[:3], [0.0, 0.01, 0.02])
    np.testing.assert_array_equal(data.y[0], 0.0)
    meta = data.metadata
    assert meta["preset"] == "paper" and meta["noise_std"] == 5.0 and meta["seed"] == 1 and meta["falls"] == []
    np.testing.assert_allclose(meta["gain"], lsvf_gain())
    # y[k+1] follows from y[k] and u[k]: replay every transition through the env core.
    core = _native.EnvCore(resolve_params("paper"), _native.EnvConfig(x_limit=np.inf, theta_limit=np.inf))
    for k in range(0, 499, 7):
        core.reset(list(data.y[k]))
        core.step(float(data.u[k, 0]))
        np.testing.assert_array_equal(core.state, data.y[k + 1])
    # u is the saturated LSVF output plus the noise: u + K y is the (clipped) noise.
    w = data.u[:, 0] + data.y @ lsvf_gain()
    assert 4.0 < w.std() < 6.0


def test_noise_statistics_follow_noise_std_and_hold():
    data = collect(60.0, noise_std=2.0, max_voltage=np.inf)
    w = data.u[:, 0] + data.y @ np.asarray(data.metadata["gain"])
    assert w.std() == pytest.approx(2.0, rel=0.05)
    held = collect(10.0, noise_hold=0.05, max_voltage=np.inf)
    wh = held.u[:, 0] + held.y @ np.asarray(held.metadata["gain"])
    blocks = wh.reshape(-1, 5)
    np.testing.assert_allclose(blocks, blocks[:, :1].repeat(5, axis=1), atol=1e-9)
    with pytest.raises(ValueError, match="whole multiple of dt"):
        collect(1.0, noise_hold=0.015)


def test_state_spread_matches_model_md():
    data = collect(60.0, noise_std=5.0)
    assert 0.003 < data.y[:, 2].std() < 0.005  # MODEL.md: theta sd 0.004 rad at 5 V
    assert 0.003 < data.y[:, 0].std() < 0.007  # x sd about 5 mm


def test_seeds_repeat_and_episodes_differ():
    a, b = collect(2.0, seed=5, episodes=3), collect(2.0, seed=5, episodes=3)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.y, b.y)
    assert a.n_episodes == 3 and len(a) == 600
    np.testing.assert_array_equal(np.unique(a.episode), [0, 1, 2])
    eps = list(a.episodes())
    assert [len(e) for e in eps] == [200, 200, 200]
    assert not np.array_equal(eps[0].u, eps[1].u)
    assert not np.array_equal(collect(2.0, seed=6).u, collect(2.0, seed=5).u)


def test_falls_are_cut_reported_and_warned():
    with pytest.warns(FallWarning, match="fell"):
        data = collect(10.0, noise_std=20.0, episodes=3, seed=0)  # MODEL.md: 20 V falls at +-24 V
    falls = data.metadata["falls"]
    assert falls and all(f["reason"] in ("theta_limit", "x_limit") for f in falls)
    lengths = [len(e) for e in data.episodes()]
    for f in falls:
        assert lengths[f["episode"]] == f["samples_kept"] < 1000
    assert np.all(np.abs(data.y[:, 2]) <= 0.21)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        collect(10.0, noise_std=20.0, max_voltage=np.inf, theta_limit=np.inf, x_limit=np.inf)


def test_overrides_presets_and_bad_arguments():
    q = collect(2.0, preset="quanser-ip02", noise_std=1.0)
    assert q.metadata["preset"] == "quanser-ip02" and q.metadata["params"]["Beq"] == 4.3
    heavy = collect(2.0, M=2.0)
    assert heavy.metadata["overrides"] == {"M": 2.0}
    assert not np.array_equal(heavy.y, collect(2.0).y)
    for kwargs, match in [
        ({"duration_s": -1.0}, "duration_s"),
        ({"duration_s": 1.0, "noise_std": -1.0}, "noise_std"),
        ({"duration_s": 1.0, "episodes": 0}, "episodes"),
        ({"duration_s": 1.0, "gain": [1.0, 2.0]}, "gain"),
        ({"duration_s": 1.0, "M": 0.0}, "`M`"),
        ({"duration_s": 1.0, "initial_state": [0, 0, np.nan, 0]}, "initial_state"),
        ({"duration_s": 0.001}, "at least one sample"),
    ]:
        with pytest.raises(ValueError, match=match):
            collect(**kwargs)


def test_save_load_round_trip(tmp_path):
    data = collect(3.0, episodes=2, seed=2)
    path = tmp_path / "d.npz"
    data.save(path)
    back = Dataset.load(path)
    for name in ("u", "y", "t", "episode"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.dt == data.dt and back.metadata == json.loads(json.dumps(data.metadata))
    with np.load(path) as raw:
        assert int(raw["format_version"]) == FORMAT_VERSION


def test_load_rejects_what_is_not_a_dataset(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("not a zip file")
    with pytest.raises(DatasetFormatError, match="not a servo-pendulum dataset"):
        Dataset.load(text)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(DatasetFormatError, match="format tag"):
        Dataset.load(other)
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(DatasetFormatError, match="single .npy"):
        Dataset.load(single)
    good = tmp_path / "good.npz"
    collect(1.0).save(good)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(DatasetFormatError):
        Dataset.load(truncated)
    future = tmp_path / "future.npz"
    with np.load(good) as raw:
        fields = {
            k: raw[k] for k in raw.files if k != "checksum"
        }  # an edited file: without its checksum (a legacy file), checked field by field
    fields["format_version"] = np.array(99)
    np.savez(future, **fields)
    with pytest.raises(DatasetFormatError, match="version 99"):
        Dataset.load(future)
    fields["format_version"] = np.array(FORMAT_VERSION)
    fields["y"] = fields["y"][:-1]
    mismatched = tmp_path / "mismatched.npz"
    np.savez(mismatched, **fields)
    with pytest.raises(DatasetFormatError, match="same number of samples"):
        Dataset.load(mismatched)
    with pytest.raises(FileNotFoundError):
        Dataset.load(tmp_path / "missing.npz")


def test_dataset_from_logged_data_is_validated():
    d = Dataset(np.arange(5.0), np.ones((5, 2)), 0.1)
    assert d.u.shape == (5, 1) and d.n_episodes == 1
    np.testing.assert_allclose(d.t, np.arange(5) * 0.1)
    with pytest.raises(ValueError, match="same number of samples"):
        Dataset(np.zeros(4), np.zeros((5, 2)), 0.1)
    with pytest.raises(ValueError, match=r"first non-finite value at index \(2, 1\)"):
        y = np.zeros((5, 2))
        y[2, 1] = np.nan
        Dataset(np.zeros(5), y, 0.1)
    with pytest.raises(ValueError, match="dt"):
        Dataset(np.zeros(5), np.zeros(5), 0.0)
    with pytest.raises(ValueError, match="shape"):
        Dataset(np.zeros((5, 1, 1)), np.zeros(5), 0.1)
    with pytest.raises(ValueError, match="non-decreasing"):
        Dataset(np.zeros(3), np.zeros(3), 0.1, episode=[1, 0, 0])


# Sensor realism --------------------------------------------------------------------------------


def true_states(data: Dataset, preset: str = "paper") -> np.ndarray:
    """The true states behind a collection: each episode replayed from its initial state with the
    applied voltages through the env core (no limits, no controller)."""
    core = _native.EnvCore(
        resolve_params(preset), _native.EnvConfig(x_limit=np.inf, theta_limit=np.inf, max_voltage=np.inf)
    )
    out = np.empty_like(data.y)
    state0 = data.metadata["initial_state"]
    for k in range(len(data)):
        if k == 0 or data.episode[k] != data.episode[k - 1]:
            core.reset(state0)
        out[k] = core.state
        core.step(float(data.u[k, 0]))
    return out


def lsvf_voltage(gain, y: np.ndarray) -> np.ndarray:
    """The LSVF's voltage with the Rust core's arithmetic (same order of operations)."""
    k = np.asarray(gain, dtype=np.float64)
    return -(k[0] * y[:, 0] + k[1] * y[:, 1] + k[2] * y[:, 2] + k[3] * y[:, 3])


def test_measurement_noise_has_the_std_given():
    std = [1e-3, 2e-3, 5e-4, 4e-3]  # [m, m/s, rad, rad/s]
    data = collect(100.0, measurement_noise=std, seed=3)
    assert data.metadata["measurement_noise"] == std and data.metadata["quantization"] == [0.0] * 4
    error = data.y - true_states(data)
    np.testing.assert_allclose(error.std(axis=0), std, rtol=0.03)
    assert np.all(np.abs(error.mean(axis=0)) < 0.05 * np.asarray(std))
    for i in range(4):  # white, and independent between states
        assert abs(np.corrcoef(error[1:, i], error[:-1, i])[0, 1]) < 0.03
    assert abs(np.corrcoef(error[:, 0], error[:, 2])[0, 1]) < 0.03
    # One number means the same std on all four states.
    scalar = collect(1.0, measurement_noise=2e-3)
    assert scalar.metadata["measurement_noise"] == [2e-3] * 4
    assert np.abs(scalar.y - true_states(scalar)).max() > 1e-3


def test_quantised_states_are_multiples_of_the_step():
    q = np.asarray(IP02_ENCODER_QUANTIZATION)
    assert q[0] == 22.75e-6 and q[2] == pytest.approx(2 * np.pi / 4096) and q[1] == q[3] == 0.0
    data = collect(10.0, quantization=IP02_ENCODER_QUANTIZATION, seed=2)
    truth = true_states(data)
    for i in (0, 2):
        counts = data.y[:, i] / q[i]
        np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
        assert np.all(np.abs(data.y[:, i] - truth[:, i]) <= 0.5 * q[i] * (1 + 1e-9))
        assert len(np.unique(np.round(counts))) > 10, "the state spans many counts"
    np.testing.assert_array_equal(data.y[:, [1, 3]], truth[:, [1, 3]])  # step 0: not quantised
    assert not np.array_equal(data.y[:, 2], truth[:, 2])
    # Noise then quantisation: still on the grid.
    both = collect(2.0, measurement_noise=[1e-4, 0, 1e-3, 0], quantization=[1e-4, 0, 1e-3, 0])
    for i, step in ((0, 1e-4), (2, 1e-3)):
        np.testing.assert_allclose(both.y[:, i] / step, np.round(both.y[:, i] / step), rtol=0, atol=1e-6)


def test_the_lsvf_acts_on_the_measured_state():
    sensor = dict(measurement_noise=[2e-3, 1e-2, 2e-3, 1e-2], quantization=[1e-4, 0.0, 1e-3, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FallWarning)
        noisy = collect(10.0, noise_std=15.0, episodes=2, seed=4, **sensor)
        clean = collect(10.0, noise_std=15.0, episodes=2, seed=4)
    k = noisy.metadata["gain"]
    # u = sat(w - K y_meas), exactly, saturated samples included.
    np.testing.assert_array_equal(noisy.u[:, 0], np.clip(noisy.w[:, 0] + lsvf_voltage(k, noisy.y), -24, 24))
    saturated = np.abs(noisy.u[:, 0]) == 24.0
    assert saturated.sum() > 20
    # Unsaturated, w = u + K y_meas to rounding; saturated, u + K y is not the excitation.
    np.testing.assert_allclose(noisy.w[~saturated, 0], noisy.u[~saturated, 0] + noisy.y[~saturated] @ k, atol=1e-9)
    assert np.abs(noisy.w[saturated, 0] - (noisy.u[saturated, 0] + noisy.y[saturated] @ k)).min() > 0
    # The LSVF did not see the true state: u differs from sat(w - K s_true).
    truth = true_states(noisy)
    assert np.abs(noisy.u[:, 0] - np.clip(noisy.w[:, 0] + lsvf_voltage(k, truth), -24, 24)).max() > 1.0
    # The sensor's noise is a stream of its own: same excitation as the clean run, different data.
    n = min(len(next(noisy.episodes())), len(next(clean.episodes())))
    np.testing.assert_array_equal(noisy.w[:n], clean.w[:n])
    assert not np.array_equal(noisy.y[1:n], clean.y[1:n]) and not np.array_equal(noisy.u[:n], clean.u[:n])
    assert noisy.w.std() == pytest.approx(15.0, rel=0.1)


def test_without_a_sensor_the_data_are_the_env_controllers():
    """No sensor: bit for bit an env with the LSVF as its inner loop, stepped with the excitation."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FallWarning)
        data = collect(5.0, noise_std=20.0, episodes=3, seed=0)
    assert data.metadata["falls"], "the comparison covers falls"
    assert np.sum(np.abs(data.u) == 24.0) > 20, "and saturation"
    k = data.metadata["gain"]
    core = _native.EnvCore(resolve_params("paper"), _native.EnvConfig(gain=k))
    for ep in data.episodes():
        core.reset(list(ep.y[0]))
        for j in range(len(ep)):
            np.testing.assert_array_equal(core.state, ep.y[j])
            _, _, terminated, _, info = core.step(float(ep.w[j, 0]))
            assert info["voltage"] == ep.u[j, 0]
        assert terminated == (len(ep) < 500)


def test_bad_sensor_arguments_name_the_state_and_unit():
    for kwargs, match in [
        ({"measurement_noise": -1.0}, r"measurement_noise of x \[m\]"),
        ({"measurement_noise": [0, 0, np.nan, 0]}, r"measurement_noise of theta \[rad\]"),
        ({"measurement_noise": [1e-3, 1e-3]}, "one per state"),
        ({"quantization": [0, np.inf, 0, 0]}, r"quantization of x_dot \[m/s\]"),
        ({"quantization": [0, 0, 0, -1e-3]}, r"quantization of theta_dot \[rad/s\]"),
        ({"quantization": 1e-3}, "4 numbers"),
    ]:
        with pytest.raises(ValueError, match=match):
            collect(1.0, **kwargs)
    # The Rust core checks too, naming field and unit.
    with pytest.raises(ValueError, match=r"noise_std of theta \(rad\)"):
        _native.collect(
            resolve_params("paper"),
            _native.CollectConfig(duration_s=1.0, gain=list(lsvf_gain()), measurement_noise_std=[0.0, 0.0, -1.0, 0.0]),
        )


# Dataset: w, concatenate, episode gains -------------------------------------------------------


def test_w_round_trips_and_old_files_load_without_it(tmp_path):
    data = collect(3.0, episodes=2, seed=2, measurement_noise=1e-4)
    assert data.w.shape == (600, 1)
    path = tmp_path / "d.npz"
    data.save(path)
    back = Dataset.load(path)
    np.testing.assert_array_equal(back.w, data.w)
    assert [e.w.shape for e in back.episodes()] == [(300, 1), (300, 1)]
    np.testing.assert_array_equal(next(back.episodes()).w, data.w[:300])
    # A file written before w existed (or from logged data) has no w array: it loads with w None.
    with np.load(path) as raw:
        fields = {k: raw[k] for k in raw.files if k not in ("w", "checksum")}  # nor a checksum then
    old = tmp_path / "old.npz"
    np.savez(old, **fields)
    legacy = Dataset.load(old)
    assert legacy.w is None and all(e.w is None for e in legacy.episodes())
    np.testing.assert_array_equal(legacy.u, data.u)
    legacy.save(tmp_path / "again.npz")
    with np.load(tmp_path / "again.npz") as raw:
        assert "w" not in raw.files
    # w is validated like u.
    with pytest.raises(ValueError, match="shape of u"):
        Dataset(np.zeros(5), np.zeros((5, 2)), 0.1, w=np.zeros(4))
    with pytest.raises(ValueError, match=r"w must be finite"):
        Dataset(np.zeros(5), np.zeros((5, 2)), 0.1, w=[0, 0, np.inf, 0, 0])
    fields["w"] = np.zeros((3, 1))
    np.savez(tmp_path / "bad_w.npz", **fields)
    with pytest.raises(DatasetFormatError, match="shape of u"):
        Dataset.load(tmp_path / "bad_w.npz")


def test_concatenate_renumbers_episodes_and_keeps_boundaries():
    a = collect(2.0, episodes=2, seed=1)
    b = collect(1.0, episodes=3, seed=2, gain=2 * lsvf_gain())
    c = Dataset.concatenate([a, b])
    assert len(c) == 700 and c.n_episodes == 5
    np.testing.assert_array_equal(np.unique(c.episode), np.arange(5))
    assert [len(e) for e in c.episodes()] == [200, 200, 100, 100, 100]
    np.testing.assert_array_equal(c.u, np.vstack([a.u, b.u]))
    np.testing.assert_array_equal(c.w, np.vstack([a.w, b.w]))
    np.testing.assert_array_equal(c.t, np.concatenate([a.t, b.t]))
    assert c.metadata["source"] == "concatenate" and c.metadata["parts"] == [a.metadata, b.metadata]
    gains = c.episode_gains()
    np.testing.assert_array_equal(gains, [a.metadata["gain"]] * 2 + [b.metadata["gain"]] * 3)
    assert c.metadata["episode_gains"] == gains.tolist()
    # Each episode carries its own gain.
    eps = list(c.episodes())
    np.testing.assert_array_equal(eps[3].metadata["gain"], b.metadata["gain"])
    np.testing.assert_array_equal(eps[3].episode_gains(), [b.metadata["gain"]])
    # Episode indices of a part need not start at 0 or be consecutive.
    sparse = Dataset(np.zeros(4), np.zeros((4, 4)), 0.01, episode=[3, 3, 7, 9])
    both = Dataset.concatenate([sparse, a])
    np.testing.assert_array_equal(both.episode[:4], [0, 0, 1, 2])
    assert both.n_episodes == 5 and both.episode[4] == 3
    # Concatenating a concatenation nests it.
    assert Dataset.concatenate([c, a]).n_episodes == 7


def test_concatenate_keeps_w_only_if_all_parts_have_it_and_rejects_mismatches():
    a = collect(1.0, seed=1)
    logged = Dataset(np.zeros(10), np.zeros((10, 4)), 0.01)
    mixed = Dataset.concatenate([a, logged])
    assert mixed.w is None and mixed.episode_gains() is None and mixed.metadata["episode_gains"] is None
    with pytest.raises(ValueError, match=r"dt.*0\.01 s.*0\.02 s"):
        Dataset.concatenate([a, collect(1.0, dt=0.02, noise_hold=0.02)])
    with pytest.raises(ValueError, match="numbers of inputs and outputs"):
        Dataset.concatenate([a, Dataset(np.zeros(10), np.zeros((10, 2)), 0.01)])
    with pytest.raises(ValueError, match="at least one"):
        Dataset.concatenate([])


def test_episode_gains():
    data = collect(1.0, episodes=3)
    np.testing.assert_array_equal(data.episode_gains(), np.tile(lsvf_gain(), (3, 1)))
    assert Dataset(np.zeros(3), np.zeros((3, 4)), 0.01).episode_gains() is None
    bad = Dataset(np.zeros(3), np.zeros((3, 4)), 0.01, metadata={"episode_gains": [[1, 2, 3, 4]] * 2})
    with pytest.raises(ValueError, match="one row per episode"):
        bad.episode_gains()


# collect_wide ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def wide():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # its falls are intended: no FallWarning
        return collect_wide(seed=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_collect_wide_reaches_the_coverage_targets(seed, wide):
    data = wide if seed == 0 else collect_wide(seed=seed)
    limit, vmax = 0.21, 24.0
    theta = np.abs(data.y[:, 2])
    assert theta.max() >= 0.9 * limit
    assert np.sum(theta >= 0.5 * limit) >= 100, "more than a grazing touch of the large angles"
    saturated = np.mean(np.abs(data.u[:, 0]) == vmax)
    assert 0.02 <= saturated <= 0.12
    cov = data.metadata["coverage"]
    assert cov["max_abs_theta_over_limit"] == pytest.approx(theta.max() / limit)
    assert cov["saturated_fraction"] == pytest.approx(saturated)
    assert sum(cov["abs_theta_over_limit_histogram"]["counts"]) == len(data) == cov["samples"]
    # Enough data, most of it from stabilised LSVF episodes.
    assert len(data) >= 0.85 * 12_000
    settings = data.metadata["episode_settings"]
    per_sample = np.concatenate([[s["part"] != "uncontrolled" and not s["fell"]] * s["samples"] for s in settings])
    assert per_sample.mean() >= 0.75 and cov["samples_in_stabilised_episodes"] == per_sample.sum()
    parts = cov["samples_per_part"]
    assert sum(parts.values()) == len(data) and parts["nominal"] == 2700
    assert 0.08 * 12_000 <= parts["uncontrolled"] <= 0.15 * 12_000
    assert np.all(np.abs(data.y[:, 0]) <= 0.5) and np.all(theta <= limit)


def test_collect_wide_mixture_is_as_documented(wide):
    meta = wide.metadata
    settings = meta["episode_settings"]
    assert len(settings) == wide.n_episodes and meta["source"] == "servo_pendulum.identify.collect_wide"
    assert [len(e) for e in wide.episodes()] == [s["samples"] for s in settings]
    gains = wide.episode_gains()
    np.testing.assert_array_equal(gains, [s["gain"] for s in settings])
    nominal = lsvf_gain()
    a, b = linearize()
    parts = [s["part"] for s in settings]
    assert parts == sorted(parts, key=["nominal", "random_gain", "uncontrolled"].index)
    assert parts.count("nominal") == 3 and parts.count("random_gain") == 9 and parts.count("uncontrolled") > 10
    for s, k in zip(settings, gains):
        if s["part"] == "nominal":
            np.testing.assert_allclose(k, nominal)
            assert s["noise_std"] == 5.0 and s["noise_hold"] == 0.01
        elif s["part"] == "random_gain":
            assert np.all((k / nominal >= 0.5) & (k / nominal <= 2.0)) and not np.allclose(k, nominal)
            assert np.linalg.eigvals(a - b @ k[None, :]).real.max() < -0.1
            assert 2.0 <= s["noise_std"] <= 15.0 and 0.01 <= s["noise_hold"] <= 0.2
        else:
            assert np.all(k == 0) and s["fell"], "uncontrolled episodes all fall (within their 3 s)"
            assert 0.005 <= abs(s["initial_state"][2]) <= 0.1
    fall_s = [s["samples"] * 0.01 for s in settings if s["part"] == "uncontrolled"]
    assert np.median(fall_s) <= 0.6 and max(fall_s) < 2.0, f"uncontrolled: falls within about a second: {fall_s}"
    held = [s for s in settings if s["part"] == "random_gain" and s["noise_hold"] > 0.01]
    assert len(held) == 4 and all(0.05 <= s["noise_hold"] <= 0.2 for s in held)
    # Falls renumbered into the merged dataset, with their part; u = sat(w - K y) in every episode.
    assert {f["episode"] for f in meta["falls"]} == {i for i, s in enumerate(settings) if s["fell"]}
    assert all(f["part"] == settings[f["episode"]]["part"] for f in meta["falls"])
    for ep, k in zip(wide.episodes(), gains):
        np.testing.assert_array_equal(ep.u[:, 0], np.clip(ep.w[:, 0] + lsvf_voltage(k, ep.y), -24, 24))


def test_collect_wide_is_deterministic_and_seeds_differ(wide):
    again = collect_wide(seed=0)
    np.testing.assert_array_equal(again.y, wide.y)
    np.testing.assert_array_equal(again.w, wide.w)
    assert again.metadata == wide.metadata
    other = collect_wide(seed=1)
    n = min(len(other), len(wide))
    assert not np.array_equal(other.u[:n], wide.u[:n])
    assert other.metadata["episode_settings"] != wide.metadata["episode_settings"]


def test_collect_wide_passes_settings_through(tmp_path):
    data = collect_wide(30.0, episodes=4, seed=5, measurement_noise=1e-4, quantization=IP02_ENCODER_QUANTIZATION, M=1.2)
    meta = data.metadata
    assert meta["measurement_noise"] == [1e-4] * 4 and meta["quantization"] == list(IP02_ENCODER_QUANTIZATION)
    assert meta["params"]["M"] == 1.2 and meta["overrides"] == {"M": 1.2}
    assert all(p["params"]["M"] == 1.2 and p["quantization"] == meta["quantization"] for p in meta["parts"])
    np.testing.assert_allclose(meta["nominal_gain"], lsvf_gain(M=1.2))
    counts = data.y[:, 2] / IP02_ENCODER_QUANTIZATION[2]
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    assert meta["episode_s"] == pytest.approx(30.0 * 0.9 / 4)
    ip02 = collect_wide(30.0, episodes=4, preset="quanser-ip02", seed=5)
    assert ip02.metadata["noise_scale"] == 0.2 and ip02.metadata["params"]["Beq"] == 4.3
    assert ip02.metadata["episode_settings"][0]["noise_std"] == pytest.approx(1.0)
    path = tmp_path / "wide.npz"
    data.save(path)
    back = Dataset.load(path)
    np.testing.assert_array_equal(back.w, data.w)
    np.testing.assert_array_equal(back.episode_gains(), data.episode_gains())
    for kwargs, match in [
        ({"episodes": 1}, "episodes"),
        ({"duration_s": 0.0}, "duration_s"),
        ({"noise_scale": -1.0}, "noise_scale"),
        ({"preset": "nope"}, "unknown preset"),
        ({"measurement_noise": -1.0}, "measurement_noise"),
        ({"Bogus": 1.0}, "Bogus"),
    ]:
        with pytest.raises(ValueError, match=match):
            collect_wide(**kwargs)
