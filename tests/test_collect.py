"""Closed-loop collection and the Dataset file format."""

import json
import warnings

import numpy as np
import pytest

from servo_pendulum import _native
from servo_pendulum.envs import lsvf_gain, resolve_params
from servo_pendulum.identify import FORMAT_VERSION, Dataset, DatasetFormatError, FallWarning, collect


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
    core = _native.EnvCore(resolve_params("paper"), x_limit=np.inf, theta_limit=np.inf)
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
        fields = dict(raw)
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

