"""A Dataset to and from Minari (issue 16, item 4): the round trip is exact, Minari's own loader
reads it, and its rewards and terminations are what ServoPendulum-v0 gives for the same steps."""

import gymnasium as gym
import numpy as np
import pytest

minari = pytest.importorskip("minari", reason='minari (the test extra: "minari[hdf5]") is not installed')
pytest.importorskip("h5py", reason='Minari\'s storage needs h5py ("minari[hdf5]")')

import servo_pendulum.envs  # noqa: E402,F401
from servo_pendulum.identify import Dataset, collect  # noqa: E402


@pytest.fixture
def local_minari(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))


@pytest.fixture(scope="module")
def data():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # FallWarning: falls are wanted here, for terminations
        return collect(3.0, episodes=3, noise_std=25.0, seed=1)


@pytest.mark.parametrize("reward", ["alive", "quadratic"])
def test_round_trip_is_exact(local_minari, data, reward):
    ds = data.to_minari("servo-pendulum/round-trip-v0", reward=reward)
    back = Dataset.from_minari("servo-pendulum/round-trip-v0")
    for name in ("u", "y", "t", "episode", "w"):
        assert np.array_equal(getattr(back, name), getattr(data, name)), name
    assert back.dt == data.dt and back.metadata == data.metadata
    assert ds.total_episodes == 3


def test_minari_reads_it_and_its_labels_are_the_envs(local_minari, data):
    data.to_minari("servo-pendulum/labels-v0", reward="quadratic")
    ds = minari.load_dataset("servo-pendulum/labels-v0")
    assert ds.spec.env_spec.id == "ServoPendulum-v0"
    falls = {f["episode"] for f in data.metadata["falls"]}
    env = gym.make("ServoPendulum-v0", reward="quadratic", disable_env_checker=True)
    for i, ep in enumerate(ds.iterate_episodes()):
        n = len(ep.actions)
        assert ep.observations.shape == (n + 1, 4) and ep.actions.shape == (n, 1)
        assert bool(ep.terminations[-1]) == (i in falls) and bool(ep.truncations[-1]) == (i not in falls)
        # Replayed on the env from the episode's first state: the same states, rewards and ending.
        env.reset(options={"state": ep.observations[0]})
        for k in range(n):
            _, r, terminated, _, _ = env.step(ep.actions[k])  # float64: the recorded voltage exactly
            np.testing.assert_allclose(env.unwrapped.state, ep.observations[k + 1], rtol=0, atol=1e-12)
            assert r == pytest.approx(float(ep.rewards[k]), abs=1e-12)
            assert terminated == bool(ep.terminations[k])


def test_only_the_pendulum_layout_converts(local_minari):
    from servo_pendulum.errors import DataError

    two = Dataset(np.zeros((10, 1)), np.zeros((10, 2)), 0.01)
    with pytest.raises(DataError) as e:
        two.to_minari("servo-pendulum/bad-v0")
    assert e.value.field == "y"
