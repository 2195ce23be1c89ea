"""Actions in [-1, 1] for generic clients (issue 16 item 1): `normalize_actions=True` and the
`*Scaled-v0` ids step exactly as the volts envs do at `action * max_voltage`, refuse what they
refuse, and the surrogate can be named without kwargs (an environment variable, or
`register_surrogate`)."""

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum.envs  # noqa: F401
from servo_pendulum import errors
from servo_pendulum.envs import register_surrogate


def _steps(env, actions, seed=5):
    out = [env.reset(seed=seed)]
    out += [env.step(a) for a in actions]
    return out


def _same(a, b):
    from gymnasium.utils.env_checker import data_equivalence

    assert data_equivalence(a, b, exact=True)


UNIT = [np.array([u], np.float32) for u in (0.5, -0.25, 1.0, 0.0, 0.8, -1.0, 0.1)]


def test_scaled_id_steps_as_volts_do():
    volts, unit = gym.make("ServoPendulum-v0"), gym.make("ServoPendulumScaled-v0")
    assert unit.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    vmax = volts.unwrapped.max_voltage
    _same(_steps(unit, UNIT), _steps(volts, [a.astype(np.float64) * vmax for a in UNIT]))


def test_vector_scaled_steps_as_volts_do(surrogate_model):
    for env_id, kw in (("ServoPendulum-v0", {}), ("ServoPendulumSurrogate-v0", {"model": surrogate_model})):
        common = {"num_envs": 3, "vectorization_mode": "vector_entry_point", **kw}
        unit = gym.make_vec(env_id, normalize_actions=True, **common)
        volts = gym.make_vec(env_id, **common)
        assert unit.single_action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        acts = [np.full((3, 1), a[0], np.float32) for a in UNIT]
        vmax = volts.max_voltage
        _same(_steps(unit, acts), _steps(volts, [a.astype(np.float64) * vmax for a in acts]))


@pytest.mark.parametrize(
    "action",
    [
        "0.5",
        b"1",
        np.array(["1"]),
        np.array([0.5 + 1j]),
        np.ma.masked_array([0.5], mask=[True]),
        np.array([True]),
        np.array([np.nan]),
        np.array([0.5], dtype=object),
        None,
    ],
    ids=repr,
)
def test_unit_actions_are_refused_as_volts_are_and_leave_the_state(action):
    env = gym.make("ServoPendulumScaled-v0")
    env.reset(seed=0)
    before = env.unwrapped.state
    with pytest.raises(errors.ServoPendulumError) as e:
        env.step(action)
    assert e.value.field == "action"
    np.testing.assert_array_equal(env.unwrapped.state, before)
    volts = gym.make("ServoPendulum-v0")
    volts.reset(seed=0)
    with pytest.raises(errors.ServoPendulumError):
        volts.step(action)


def test_the_surrogate_named_by_the_environment(monkeypatch, surrogate_model, tmp_path):
    path = tmp_path / "model.npz"
    surrogate_model.save(path)
    with pytest.raises(TypeError, match="SERVO_PENDULUM_SURROGATE_MODEL"):
        gym.make("ServoPendulumSurrogateScaled-v0")
    monkeypatch.setenv("SERVO_PENDULUM_SURROGATE_MODEL", str(path))
    unit = gym.make("ServoPendulumSurrogateScaled-v0")
    volts = gym.make("ServoPendulumSurrogate-v0", model=surrogate_model)
    vmax = volts.unwrapped.max_voltage
    _same(_steps(unit, UNIT), _steps(volts, [a.astype(np.float64) * vmax for a in UNIT]))
    # A kwarg still wins over the environment.
    assert gym.make("ServoPendulumSurrogate-v0", model=surrogate_model).unwrapped.model is surrogate_model


def test_register_surrogate_bakes_the_model_in(surrogate_model, tmp_path):
    path = tmp_path / "model.npz"
    surrogate_model.save(path)
    register_surrogate("TestRig-v0", str(path), normalize_actions=True)
    try:
        env = gym.make("TestRig-v0")
        assert env.action_space.high[0] == 1.0
        vec = gym.make_vec("TestRig-v0", num_envs=2, vectorization_mode="vector_entry_point")
        assert vec.single_action_space.high[0] == 1.0
    finally:
        gym.registry.pop("TestRig-v0")


def test_normalize_actions_is_a_flag():
    with pytest.raises(errors.ConfigError) as e:
        gym.make("ServoPendulum-v0", normalize_actions="yes")
    assert e.value.field == "normalize_actions"


def test_the_rl_zoo3_file_names_registered_ids_and_ppo_options():
    yaml = pytest.importorskip("yaml", reason="PyYAML (rl-zoo3's dependency) reads the file")
    sb3 = pytest.importorskip("stable_baselines3", reason="stable-baselines3 is in the rl and test extras")
    import inspect
    from pathlib import Path

    path = Path(__file__).parents[1] / "examples" / "rl-zoo3" / "ppo.yml"
    conf = yaml.safe_load(path.read_text())
    ppo_options = set(inspect.signature(sb3.PPO).parameters)
    for env_id, options in conf.items():
        assert env_id in gym.registry, env_id
        zoo_only = {"n_envs", "n_timesteps", "policy", "normalize"}
        assert set(options) - zoo_only <= ppo_options, set(options) - zoo_only - ppo_options
