"""Validated loaders (issue 13): damaged or crafted model, ensemble and dataset files are refused
with the documented error naming the field, never loaded silently, never a panic or an abort;
files carry a SHA-256 checksum; files written before it existed still load."""

import collections
import hashlib
import io
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_pendulum import _native
from servo_pendulum.errors import ConfigError, DataError, DatasetFormatError, ModelFormatError
from servo_pendulum.identify import Dataset, NarxEnsemble, NarxModel

sys.path.insert(0, str(Path(__file__).resolve().parent))
import loader_mutants  # noqa: E402

LEGACY = Path(__file__).resolve().parent / "data" / "format-v0.1"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return loader_mutants.base_files(str(tmp_path_factory.mktemp("base")))


def test_seeded_mutants_are_refused_with_their_field_or_harmless(files, tmp_path):
    """~480 mutants (every field made invalid in several ways, bit flips in the file, bit flips in
    an array's data with the zip rewritten consistently), each loaded in a worker subprocess:
    0 panics, 0 crashes, 0 damaged files accepted, every refusal the documented error with a field."""
    cases = loader_mutants.all_mutants(files, seed=13, n_flips=60)
    results = loader_mutants.run(cases, str(tmp_path), files)
    assert len(results) == len(cases)
    counts = collections.Counter(r["outcome"] for r in results)
    bad = [r for r in results if r["outcome"] not in ("refused", "unchanged")]
    assert not bad, (dict(counts), bad[:10])
    # Only a flip in a zip field nothing reads (a time stamp, say) may leave a file as it was.
    unchanged = [r["case"] for r in results if r["outcome"] == "unchanged"]
    assert all(":flip@" in c for c in unchanged), unchanged
    assert counts["refused"] > 0.95 * len(cases), dict(counts)
    # Data damaged behind a consistent zip is what only the checksum sees (a flipped version
    # number is refused before it is looked at).
    flips = [r for r in results if ":array-flip-" in r["case"]]
    named = [r["detail"].split("[")[1].split("]")[0] for r in flips]
    assert len(flips) == 120 and set(named) == {"checksum", "format_version"}, flips[:3]
    assert named.count("checksum") > 100


def test_files_of_the_previous_release_still_load(tmp_path):
    """tests/data/format-v0.1: written by the release before checksums (none in them)."""
    for name in ("model.npz", "model_v2.npz"):
        with np.load(LEGACY / name) as raw:
            assert "checksum" not in raw.files
            weights = raw["weights"]
        m = NarxModel.load(LEGACY / name)
        np.testing.assert_array_equal(m._net.state()["weights"], weights)
        m.save(tmp_path / name)  # now with a checksum
        with np.load(tmp_path / name) as raw:
            assert str(raw["checksum"]).startswith("sha256:")
        again = NarxModel.load(tmp_path / name)
        u = np.linspace(-1, 1, 20)[:, None]
        np.testing.assert_array_equal(again.simulate(u, np.zeros((1, 4))), m.simulate(u, np.zeros((1, 4))))
    assert NarxModel.load(LEGACY / "model_v2.npz").increment
    ens = NarxEnsemble.load(LEGACY / "ensemble.npz")
    assert ens.n_members == 2 and ens.bound is not None
    data = Dataset.load(LEGACY / "dataset.npz")
    assert len(data) == 160 and data.n_episodes == 2 and data.metadata["preset"] == "paper"


def _documented_checksum(path) -> str:
    """The checksum as the format docs describe it, written out independently of the package."""
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files if k != "checksum"}
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}\0{a.dtype.str}\0{','.join(map(str, a.shape))}\0".encode())
        h.update(a.nbytes.to_bytes(8, "little") + a.tobytes())
    return "sha256:" + h.hexdigest()


def test_checksum_is_the_documented_one_and_refuses_a_flipped_weight(files, tmp_path):
    for kind in ("model", "ensemble", "dataset"):
        with np.load(files[kind]) as f:
            assert str(f["checksum"]) == _documented_checksum(files[kind])
    with np.load(files["model"]) as f:
        arrays = {k: f[k] for k in f.files}
    w = arrays["weights"].copy()
    w.view(np.uint8)[3] ^= 0x10  # one bit of one weight
    np.savez(tmp_path / "flipped.npz", **{**arrays, "weights": w})
    with pytest.raises(ModelFormatError) as e:
        NarxModel.load(tmp_path / "flipped.npz")
    assert e.value.field == "checksum"
    import gymnasium as gym

    import servo_pendulum.envs  # noqa: F401  (registers the envs)

    with pytest.raises(ModelFormatError) as e:  # the surrogate env loads through NarxModel.load
        gym.make("ServoPendulumSurrogate-v0", model=str(tmp_path / "flipped.npz"))
    assert e.value.field == "checksum"
    # Without its checksum the same file is a legacy one: valid, so it loads (and differs).
    del arrays["checksum"]
    np.savez(tmp_path / "legacy.npz", **{**arrays, "weights": w})
    loaded = NarxModel.load(tmp_path / "legacy.npz")._net.state()["weights"]
    assert not np.array_equal(loaded, arrays["weights"])


def test_max_bytes_is_checked_before_reading(files, tmp_path):
    size = os.path.getsize(files["model"])
    with pytest.raises(ModelFormatError) as e:
        NarxModel.load(files["model"], max_bytes=size // 4)
    assert e.value.field == "file" and "max_bytes" in str(e.value)
    with pytest.raises(DatasetFormatError) as e:
        Dataset.load(files["dataset"], max_bytes=1000)
    assert e.value.field == "file"
    with pytest.raises(ModelFormatError) as e:
        NarxEnsemble.load(files["ensemble"], max_bytes=1000)
    assert e.value.field == "file"
    with pytest.raises(ConfigError) as e:
        NarxModel.load(files["model"], max_bytes=-1)
    assert e.value.field == "max_bytes"
    assert NarxModel.load(files["model"], max_bytes=10 * size).n_params > 0


def test_a_header_claiming_a_huge_array_is_refused_before_allocating(files, tmp_path):
    """A 1 KB member whose .npy header declares 2**40 float64 (8 TiB): refused from the sizes alone."""
    raw = open(files["model"], "rb").read()
    body = loader_mutants._lying_npy((2**40,), 10)
    (tmp_path / "lie.npz").write_bytes(loader_mutants._with_member(raw, "weights", body))
    with pytest.raises(ModelFormatError) as e:
        NarxModel.load(tmp_path / "lie.npz")
    assert e.value.field == "weights" and "declares shape" in str(e.value)


def test_pickled_networks_go_through_the_rust_checks(files):
    """`NarxNet` unpickles through `_narx_from_state` -> `from_parts` -> `validate`: a state with a
    short mapminmax or a hidden size that wraps the parameter count is an error, not a panic."""
    state = NarxModel.load(files["model"])._net.state()
    bad = dict(state, output_max=state["output_max"][:-1])
    with pytest.raises(ModelFormatError):
        _native._narx_from_state(bad)
    wraps = dict(state, hidden=2**63 + state["hidden"])  # (n_in + 1) and n_out even: wraps to the true count
    with pytest.raises(ModelFormatError) as e:
        _native._narx_from_state(wraps)
    assert e.value.field in ("hidden", "weights", "network")
    swapped = dict(state, input_min=state["input_max"], input_max=state["input_min"])
    with pytest.raises(ModelFormatError) as e:
        _native._narx_from_state(swapped)
    assert e.value.field == "input_max"
    for key in ("input_min", "output_max"):
        nonfinite = dict(state, **{key: [np.nan] * len(state[key])})
        with pytest.raises(ModelFormatError):
            _native._narx_from_state(nonfinite)
    assert _native._narx_from_state(state).n_params == state["weights"].size


def test_dataset_refuses_non_finite_time_and_non_integer_episodes():
    u, y = np.zeros((4, 1)), np.zeros((4, 2))
    with pytest.raises(DataError) as e:
        Dataset(u, y, 0.1, t=np.array([0, 0.1, np.nan, 0.3]))
    assert e.value.field == "t"
    with pytest.raises(DataError) as e:
        Dataset(u, y, 0.1, episode=np.array([0, 0, np.nan, 1]))
    assert e.value.field == "episode"
    assert Dataset(u, y, 0.1, episode=np.array([0.0, 0.0, 1.0, 1.0])).n_episodes == 2
    with pytest.raises(DataError) as e:
        Dataset(u, y, 0.1, episode=np.full(4, 2**63 + 10, dtype=np.uint64))  # would wrap to negative
    assert e.value.field == "episode"


def test_an_ensembles_members_share_its_size_limit(files, tmp_path):
    """Members deflated from 8 MB each: one fits max_bytes = 12 MB, the two together do not."""
    with np.load(files["ensemble"]) as f:
        arrays = {k: f[k] for k in f.files if k != "checksum"}
    for i in (0, 1):
        with np.load(io.BytesIO(arrays[f"member_{i}"].tobytes())) as m:
            member = {k: m[k] for k in m.files if k != "checksum"}
        buf = io.BytesIO()
        np.savez_compressed(buf, **member, padding=np.zeros(2**20))  # 8 MB declared, a few KB stored
        arrays[f"member_{i}"] = np.frombuffer(buf.getvalue(), dtype=np.uint8)
    np.savez(tmp_path / "ens.npz", **arrays)
    assert os.path.getsize(tmp_path / "ens.npz") < 100_000
    assert NarxEnsemble.load(tmp_path / "ens.npz", max_bytes=20 * 2**20).n_members == 2
    with pytest.raises(ModelFormatError) as e:
        NarxEnsemble.load(tmp_path / "ens.npz", max_bytes=12 * 2**20)
    assert e.value.field == "member_1" and "max_bytes" in str(e.value)
