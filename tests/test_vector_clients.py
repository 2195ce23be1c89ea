"""The native vector envs where clients expect SyncVectorEnv: `get_attr`, `call`, `set_attr`, and
`render()` with a frame per sub-env, so Gymnasium's vector `RecordVideo` works unchanged."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum.envs import rendering

SHARED = ["dt", "max_voltage", "x_limit", "theta_limit", "render_mode", "metadata", "state", "params"]
SPACES = ["action_space", "observation_space"]


def pair(env_id, n=3, **kwargs):
    """The native vector env and SyncVectorEnv over the single env, reset alike."""
    native = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    sync = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kwargs)
    native.reset(seed=3)
    sync.reset(seed=3)
    return native, sync


@pytest.fixture(params=["plant", "surrogate"])
def envs(request, surrogate_model):
    if request.param == "plant":
        return pair("ServoPendulum-v0", render_mode="rgb_array")
    return pair("ServoPendulumSurrogate-v0", model=surrogate_model, render_mode="rgb_array")


def test_get_attr_and_call_agree_with_sync_vector_env(envs):
    native, sync = envs
    act = np.full((3, 1), 2.0, np.float32)
    for _ in range(5):
        native.step(act)
        sync.step(act)
    plant = native.spec.id == "ServoPendulum-v0"
    for name in SHARED:
        if name in ("state", "params") and not plant:
            continue  # the surrogate's single env has neither
        got, want = native.get_attr(name), sync.get_attr(name)
        assert len(got) == 3
        if name == "state":
            np.testing.assert_allclose(np.stack(got), np.stack(want), rtol=1e-12, atol=1e-15)
        else:
            assert data_equivalence(got, want), name
        assert data_equivalence(native.call(name), got), name
    for name in SPACES:
        assert native.get_attr(name) == sync.get_attr(name)


def test_call_render_draws_every_sub_env(envs):
    native, _ = envs
    native.step(np.zeros((3, 1), np.float32))
    frames = native.call("render")
    assert len(frames) == 3 and all(f.shape == (400, 600, 3) for f in frames)
    lazy = native.render()
    assert isinstance(lazy, rendering.Frames) and len(lazy) == 3
    assert all(np.array_equal(a, b) for a, b in zip(frames, lazy))


def test_render_draws_a_frame_only_when_read():
    drawn = []
    frames = rendering.Frames(lambda i: drawn.append(i) or np.full((2, 2, 3), i, np.int64), 1000)
    assert len(frames) == 1000 and drawn == []
    assert frames[0][0, 0, 0] == 0 and frames[-1][0, 0, 0] == 999 and frames[0] is frames[0]
    assert drawn == [0, 999]
    with pytest.raises(IndexError):
        frames[1000]


def test_render_envs_still_selects_frames():
    env = gym.make_vec(
        "ServoPendulum-v0",
        num_envs=4,
        vectorization_mode="vector_entry_point",
        render_mode="rgb_array",
        render_envs=(1, 3),
    )
    env.reset(seed=0)
    assert isinstance(env.render(), tuple) and len(env.render()) == 2
    assert np.array_equal(env.render()[1], env.call("render")[3])


def test_unknown_attributes_and_sets_are_clear_errors(envs):
    native, _ = envs
    with pytest.raises(AttributeError, match="native batch.*state"):
        native.get_attr("np_random_seed_of_sub_env")
    with pytest.raises(AttributeError, match="reset_mask"):
        native.call("reset")
    for name, hint in (("state", "reset"), ("params", "randomize"), ("max_voltage", "keyword")):
        with pytest.raises(AttributeError, match=hint):
            native.set_attr(name, 1.0)


def test_record_video_works_on_the_native_vector_env(tmp_path):
    pytest.importorskip("moviepy", reason="moviepy (in the test extra) writes RecordVideo's files")
    from gymnasium.wrappers.vector import RecordVideo

    env = gym.make_vec("ServoPendulum-v0", num_envs=4, vectorization_mode="vector_entry_point", render_mode="rgb_array")
    env = RecordVideo(env, str(tmp_path), step_trigger=lambda step: step == 0, video_length=10)
    env.reset(seed=0)
    for _ in range(12):
        env.step(np.zeros((4, 1), np.float32))
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
