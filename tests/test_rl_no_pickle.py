"""No code from data (issue 13, item 5): a policy's observation statistics are plain arrays, and
neither they nor SB3's zip are unpickled unless the user passes ``trust_pickle``."""

import base64
import json
import pickle
import shutil
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in the rl and test extras")

from servo_pendulum import ConfigError, ModelFormatError, rl  # noqa: E402
from servo_pendulum.policy import (  # noqa: E402
    LEGACY_OBS_STATS_FILE,
    OBS_STATS_FILE,
    ObservationStats,
    load_sb3,
)


class _Payload:
    """Unpickling this writes ``marker``: what a crafted pickle beside a policy could do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def _payload_bytes(marker) -> bytes:
    return pickle.dumps(_Payload(marker))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A PPO run of ``rl.train`` on the plant: 512 steps (two updates of 2 envs x 128 steps)."""
    out = tmp_path_factory.mktemp("rl-run")
    rl.train(
        "true",
        out=out,
        steps=512,
        n_envs=2,
        hyperparams={"n_steps": 128, "batch_size": 64},
        progress=False,
        plot=False,
    )
    return out


@pytest.fixture
def run_copy(run_dir, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(run_dir, folder)
    return folder


def _trained_vecnormalize(n_envs=2, clip_obs=10.0):
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(rl.make_sb3_env("true", n_envs), norm_obs=True, norm_reward=False, clip_obs=clip_obs)
    rng = np.random.default_rng(1)
    for _ in range(5):  # running statistics of a spread of observations
        venv.obs_rms.update(rng.normal([0.1, 0.0, -0.02, 0.5], [0.2, 1.0, 0.05, 3.0], (64, 4)))
    return venv


def _observations():
    rng = np.random.default_rng(2)
    obs = rng.uniform(-0.3, 0.3, (6, 4)).astype(np.float32)
    obs[0] = [50.0, -300.0, 2.0, 1e3]  # far out: clipped at clip_obs
    return obs


def test_train_saves_plain_statistics_not_a_pickle(run_dir):
    assert (run_dir / OBS_STATS_FILE).is_file() and not (run_dir / LEGACY_OBS_STATS_FILE).exists()
    with np.load(run_dir / OBS_STATS_FILE, allow_pickle=False) as f:  # raises on any object array
        assert str(f["format"]) == "servo-pendulum-obs-normalization" and f["mean"].shape == (4,)
    manifest = json.loads((run_dir / "run.json").read_text())
    assert manifest["normalize_obs"] is True


def test_statistics_round_trip_and_normalise_as_vecnormalize_does(tmp_path):
    for clip_obs in (10.0, 0.5):
        venv = _trained_vecnormalize(clip_obs=clip_obs)
        stats = ObservationStats.from_vecnormalize(venv)
        loaded = ObservationStats.load(stats.save(tmp_path / OBS_STATS_FILE))
        np.testing.assert_array_equal(loaded.mean, venv.obs_rms.mean)
        np.testing.assert_array_equal(loaded.var, venv.obs_rms.var)
        assert loaded.count == venv.obs_rms.count and loaded.clip_obs == clip_obs
        assert (loaded.epsilon, loaded.gamma, loaded.norm_obs, loaded.norm_reward) == (1e-8, 0.99, True, False)
        obs = _observations()
        expected = venv.normalize_obs(obs)
        got = loaded.normalize_obs(obs)
        assert got.dtype == expected.dtype == np.float32
        np.testing.assert_array_equal(got, expected)
        assert np.abs(got[0]).max() == pytest.approx(clip_obs)  # the far observation is clipped
        # Back into SB3's wrapper: the same normalisation.
        back = loaded.to_vecnormalize(rl.make_sb3_env("true", 1))
        assert back.training is False
        np.testing.assert_array_equal(back.normalize_obs(obs), expected)
        venv.close()


def test_damaged_statistics_files_are_refused_naming_the_field(tmp_path):
    good = ObservationStats.from_vecnormalize(_trained_vecnormalize())
    path = good.save(tmp_path / "good.npz")
    with np.load(path) as f:
        arrays = dict(f)

    def write(name, **changes):
        target = tmp_path / name
        np.savez(target, **{**arrays, **changes})
        return target

    for name, changes, field in [
        ("nan.npz", {"var": np.array([1.0, np.nan, 1.0, 1.0])}, "var"),
        ("negative.npz", {"var": np.array([1.0, -1.0, 1.0, 1.0])}, "var"),
        ("shape.npz", {"var": np.ones(3)}, "var"),
        ("clip.npz", {"clip_obs": np.array(-1.0)}, "clip_obs"),
        ("count.npz", {"count": np.array(np.inf)}, "count"),
        ("flag.npz", {"norm_obs": np.array("yes")}, "norm_obs"),
        ("format.npz", {"format": np.array("something-else")}, "format"),
        ("version.npz", {"format_version": np.array(99)}, "format_version"),
    ]:
        with pytest.raises(ModelFormatError) as e:
            ObservationStats.load(write(name, **changes))
        assert e.value.field == field, name
    missing = tmp_path / "missing.npz"
    np.savez(missing, **{k: v for k, v in arrays.items() if k != "mean"})
    with pytest.raises(ModelFormatError, match="no 'mean'"):
        ObservationStats.load(missing)
    # An object array (a pickle inside the .npz) is refused, never unpickled.
    marker = tmp_path / "marker"
    obj = np.empty(1, dtype=object)
    obj[0] = _Payload(marker)
    with pytest.raises(ModelFormatError):
        ObservationStats.load(write("object.npz", mean=obj))
    assert not marker.exists()
    # A header claiming a huge array is refused before anything that size is allocated.
    header = {"descr": "<f8", "fortran_order": False, "shape": (10**12,)}
    huge = tmp_path / "huge.npz"
    with zipfile.ZipFile(huge, "w") as z:
        for key, value in arrays.items():
            with z.open(f"{key}.npy", "w") as f:
                if key == "mean":
                    np.lib.format.write_array_header_1_0(f, header)
                else:
                    np.lib.format.write_array(f, value)
    with pytest.raises(ModelFormatError) as e:
        ObservationStats.load(huge)
    assert e.value.field == "mean"
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(ModelFormatError):
        ObservationStats.load(tmp_path / "text.npz")


def test_a_pickle_beside_the_policy_is_not_run_by_default(run_copy, tmp_path, capsys):
    """An earlier version's vecnormalize.pkl, here a crafted one: refused by load_sb3, rl eval,
    compare (library and CLI) unless trusted; its payload never runs."""
    from servo_pendulum.cli import main
    from servo_pendulum.identify.compare import make_policy

    (run_copy / OBS_STATS_FILE).unlink()
    marker = tmp_path / "marker"
    (run_copy / LEGACY_OBS_STATS_FILE).write_bytes(_payload_bytes(marker))
    for load in (
        lambda: load_sb3(run_copy),
        lambda: rl.load_policy(run_copy / "policy.zip"),
        lambda: rl.evaluate(run_copy, "true", 1),
        lambda: make_policy(str(run_copy / "policy.zip")),
    ):
        with pytest.raises(ConfigError, match="trust_pickle") as e:
            load()
        assert e.value.field == "trust_pickle"
    assert not marker.exists()
    capsys.readouterr()
    assert main(["rl", "eval", "--policy", str(run_copy), "--env", "true", "--episodes", "1", "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "rl eval: error:" in err and "--trust-pickle" in err and "Traceback" not in err
    assert not marker.exists()
    # Trusted, the pickle is unpickled: its code runs (what the documentation warns of).
    with pytest.raises(Exception):  # noqa: B017 (the payload is not a VecNormalize: any error after it ran)
        load_sb3(run_copy, trust_pickle=True)
    assert marker.read_text() == "ran"


def test_compare_cli_does_not_run_a_pickle_beside_the_policy(run_copy, tmp_path, surrogate_model, capsys):
    from servo_pendulum.cli import main

    model = tmp_path / "model.npz"
    surrogate_model.save(model)
    (run_copy / OBS_STATS_FILE).unlink()
    marker = tmp_path / "marker"
    (run_copy / LEGACY_OBS_STATS_FILE).write_bytes(_payload_bytes(marker))
    argv = ["compare", "--model", str(model), "--policy", str(run_copy / "policy.zip"), "--episodes", "1"]
    argv += ["--steps", "5", "--no-plot", "--no-progress", "--out", str(tmp_path / "cmp")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "compare: error:" in err and "vecnormalize.pkl" in err and "--trust-pickle" in err
    assert not marker.exists()
    # The opt-in runs it (documented as code execution).
    assert main([*argv, "--trust-pickle"]) == 1  # the payload is no VecNormalize: the load then fails
    assert marker.read_text() == "ran"


def test_missing_statistics_of_a_normalised_run_are_an_error(run_copy):
    (run_copy / OBS_STATS_FILE).unlink()
    with pytest.raises(ConfigError, match="trained on normalised observations"):
        load_sb3(run_copy)
    (run_copy / "run.json").unlink()  # a bare SB3 zip: nothing says it needs statistics
    assert load_sb3(run_copy).obs_stats is None


def test_the_plain_statistics_win_over_a_pickle_beside_them(run_copy, tmp_path):
    marker = tmp_path / "marker"
    (run_copy / LEGACY_OBS_STATS_FILE).write_bytes(_payload_bytes(marker))
    for trust in (False, True):
        policy = load_sb3(run_copy, trust_pickle=trust)
        assert policy.obs_stats_file == run_copy / OBS_STATS_FILE
    assert not marker.exists()


def test_an_old_vecnormalize_pkl_still_loads_when_trusted(run_copy):
    stats = ObservationStats.load(run_copy / OBS_STATS_FILE)
    old = stats.to_vecnormalize(rl.make_sb3_env("true", 1))
    old.save(str(run_copy / LEGACY_OBS_STATS_FILE))  # what earlier versions of rl train wrote
    (run_copy / OBS_STATS_FILE).unlink()
    policy = load_sb3(run_copy, trust_pickle=True)
    assert policy.obs_stats_file == run_copy / LEGACY_OBS_STATS_FILE
    assert "vecnormalize.pkl" in policy.description
    obs = _observations()
    np.testing.assert_array_equal(policy.obs_stats.normalize_obs(obs), stats.normalize_obs(obs))
    np.testing.assert_array_equal(policy.obs_stats.normalize_obs(obs), old.normalize_obs(obs))
    # rl eval takes the same opt-in.
    assert rl.evaluate(run_copy, "true", 1, trust_pickle=True).episodes == 1


def _rewrite_data(zip_path, change):
    """``zip_path`` with its ``data`` entry (SB3's JSON) passed through ``change``."""
    with zipfile.ZipFile(zip_path) as z:
        entries = {name: z.read(name) for name in z.namelist()}
    data = json.loads(entries["data"])
    change(data)
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(zip_path, "w") as z:
        for name, content in entries.items():
            z.writestr(name, content)


def test_pickles_inside_the_sb3_zip_are_not_run_by_default(run_copy, tmp_path):
    trusted = load_sb3(run_copy, trust_pickle=True)
    obs = _observations()
    marker = tmp_path / "marker"
    evil = base64.b64encode(_payload_bytes(marker)).decode()

    def plant(data):
        for key in ("policy_class", "lr_schedule", "observation_space", "_last_obs", "ep_info_buffer"):
            data[key][":serialized:"] = evil

    _rewrite_data(run_copy / "policy.zip", plant)
    policy = load_sb3(run_copy)  # every pickled entry rebuilt, none unpickled
    assert not marker.exists()
    np.testing.assert_array_equal(policy(obs), trusted(obs))  # the same actions as SB3's own loading
    assert policy.agent.observation_space == trusted.agent.observation_space
    assert policy.agent.action_space == trusted.agent.action_space

    # An entry the loader does not know is refused, not unpickled.
    _rewrite_data(run_copy / "policy.zip", lambda data: data.update(extra={":type:": "x", ":serialized:": evil}))
    with pytest.raises(ConfigError, match="'extra'.*trust_pickle"):
        load_sb3(run_copy)
    assert not marker.exists()
    with pytest.raises(Exception):  # noqa: B017 (SB3 unpickles the payload, then fails on what it returned)
        load_sb3(run_copy, trust_pickle=True)
    assert marker.read_text() == "ran"


def test_a_custom_policy_class_needs_trust(run_copy):
    def rename(data):
        data["policy_class"]["__init__"] = "<function MyPolicy.__init__ at 0x0>"

    _rewrite_data(run_copy / "policy.zip", rename)
    with pytest.raises(ConfigError, match="policy_class") as e:
        load_sb3(run_copy)
    assert e.value.field == "trust_pickle"


def test_sizes_in_the_zip_cannot_make_the_loader_allocate_gigabytes(run_copy):
    def huge_buffers(data):
        data["n_envs"], data["n_steps"] = 10**9, 10**9  # a rollout buffer of 1e18 steps, were it allocated

    _rewrite_data(run_copy / "policy.zip", huge_buffers)
    assert load_sb3(run_copy).agent.n_steps == 1  # prediction needs no training buffer
    _rewrite_data(run_copy / "policy.zip", lambda data: data.update(policy_kwargs={"net_arch": [10**6, 10**6]}))
    with pytest.raises(ConfigError, match="needs at least 1000004000000 weights"):
        load_sb3(run_copy)
    _rewrite_data(run_copy / "policy.zip", lambda data: data.update(policy_kwargs={"net_arch": ["64"]}))
    with pytest.raises(ConfigError, match="positive layer widths"):
        load_sb3(run_copy)


def test_byte_flips_of_the_statistics_are_refused_or_harmless(run_dir, tmp_path):
    """Every flipped byte (a sample of 300 positions) is a ModelFormatError or, in the zip's
    bookkeeping (timestamps and the like), leaves the statistics as they were; never other values."""
    raw = (run_dir / OBS_STATS_FILE).read_bytes()
    good = ObservationStats.load(run_dir / OBS_STATS_FILE)
    positions = np.random.default_rng(0).choice(len(raw), 300, replace=False)
    refused = 0
    for i in positions:
        damaged = bytearray(raw)
        damaged[i] ^= 0xFF
        (tmp_path / "flipped.npz").write_bytes(bytes(damaged))
        try:
            stats = ObservationStats.load(tmp_path / "flipped.npz")
        except ModelFormatError:
            refused += 1
            continue
        for name in ("mean", "var", "count", "clip_obs", "epsilon", "norm_obs", "ret_var", "gamma"):
            np.testing.assert_array_equal(getattr(stats, name), getattr(good, name), err_msg=f"byte {i}: {name}")
    assert refused > 150  # most bytes are the arrays and their CRC-checked headers
