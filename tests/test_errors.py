"""One exception hierarchy: every error of the Rust core arrives as a ServoPendulumError subclass
(a ValueError) that names its field as an attribute, raised alike from Python."""

import pickle

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum
import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum import errors
from servo_pendulum.envs import ServoPendulumVectorEnv, design
from servo_pendulum.identify import NarxModel, collect, least_squares


def raised(call, cls, field):
    """`call()` raises `cls` with `.field == field`, a ServoPendulumError and a ValueError."""
    with pytest.raises(cls) as info:
        call()
    e = info.value
    assert isinstance(e, errors.ServoPendulumError) and isinstance(e, ValueError), type(e)
    assert e.field == field, (e.field, str(e))
    return e


def test_one_hierarchy_importable_from_where_it_was():
    for name in errors.__all__:
        cls = getattr(errors, name)
        assert issubclass(cls, errors.ServoPendulumError) and issubclass(cls, ValueError)
        assert getattr(servo_pendulum, name) is cls
    assert servo_pendulum.identify.ModelFormatError is errors.ModelFormatError
    assert servo_pendulum.identify.DatasetFormatError is errors.DatasetFormatError
    assert servo_pendulum.envs.ParameterError is errors.ParameterError
    assert servo_pendulum.envs.ControlDesignError is errors.ControlDesignError


def test_physical_parameters_and_control_design():
    e = raised(lambda: design.resolve_params("paper", M=-1.0), errors.ParameterError, "M")
    assert "`M`" in str(e) and "kg" in str(e)
    raised(lambda: design.resolve_params("paper", mass=1.0), errors.ParameterError, "mass")
    raised(lambda: design.resolve_params("nope"), errors.ParameterError, "preset")
    raised(lambda: design.lsvf_gain("paper", poles=[-1, -2, -3]), errors.ControlDesignError, "poles")
    raised(lambda: design.lqr_gain("paper", Q=np.eye(4), R=0.0), errors.ControlDesignError, "R")


def test_env_configuration_and_state():
    e = raised(lambda: gym.make("ServoPendulum-v0", theta_limit=0.0).reset(), errors.ConfigError, "theta_limit")
    assert str(e) == "theta_limit (rad) must be positive, got 0"
    raised(lambda: gym.make("ServoPendulum-v0", reward="alive!"), errors.ConfigError, "reward")
    env = gym.make("ServoPendulum-v0")
    env.reset(seed=0)
    raised(lambda: env.step(np.array([np.nan])), errors.EnvStateError, "action")
    raised(lambda: env.step(np.zeros(2)), errors.DataError, "action")
    with pytest.raises(gym.error.ResetNeeded):  # Gymnasium's own contract, kept
        gym.make("ServoPendulum-v0").unwrapped.step(np.zeros(1))


def test_vector_env():
    v = ServoPendulumVectorEnv(2, autoreset_mode="disabled", theta_limit=1e-9)
    v.reset(seed=0)
    v.step(np.ones((2, 1)))
    raised(lambda: v.step(np.ones((2, 1))), errors.EnvStateError, "reset")
    raised(lambda: v.step(np.ones((3, 1))), errors.DataError, "actions")
    raised(lambda: ServoPendulumVectorEnv(2, randomize={"M": (-1.0, 1.0)}), errors.ParameterError, "M")
    raised(lambda: ServoPendulumVectorEnv(2, randomize={"M": "wide"}), errors.ParameterError, "M")
    raised(lambda: ServoPendulumVectorEnv(2, M=[1.0, 2.0, 3.0]), errors.ParameterError, "M")
    raised(lambda: ServoPendulumVectorEnv(2, M=[1.0, -2.0]), errors.ParameterError, "M")


def test_identification():
    data = collect(duration_s=2.0, noise_std=1.0, seed=0)
    fit = NarxModel.fit
    raised(lambda: fit(data.u, data.y, hidden=2, max_epochs=1, mu_dec=2.0), errors.ConfigError, "mu_dec")
    raised(lambda: fit(data.u, data.y, hidden=2, max_epochs=1, division="blocks"), errors.ConfigError, "division")
    raised(lambda: fit(data.u, data.y, hidden=2, max_epochs=1, ratios=(0.5, 0.5, 0.5)), errors.ConfigError, "ratios")
    raised(lambda: fit(data.u, data.y, hidden=2, max_epochs=1, solver="lu"), errors.ConfigError, "solver")
    raised(lambda: collect(duration_s=1.0, noise_hold=0.015), errors.ConfigError, "noise_hold")
    raised(lambda: least_squares(lambda x: x, [1.0], mu=-1.0), errors.ConfigError, "mu")
    raised(lambda: least_squares(lambda x: x * np.nan, [1.0]), errors.TrainingError, "x0")
    raised(lambda: least_squares(lambda x: x, [1.0], solver="lu"), errors.ConfigError, "solver")


def test_models(surrogate_data, surrogate_model):
    net = surrogate_model._net
    state = net.state()
    state["output_min"] = state["output_min"][:3]
    raised(lambda: servo_pendulum._native._narx_from_state(state), errors.ModelFormatError, "mapminmax")
    narrow = NarxModel.fit(
        surrogate_data.u[:50], surrogate_data.y[:50] * 1e-3, input_lags=1, output_lags=1, hidden=2, max_epochs=1
    )
    e = raised(lambda: gym.make("ServoPendulumSurrogate-v0", model=narrow), errors.ModelFormatError, "x")
    assert "does not hold the starting box" in str(e) and "m/s" in str(e)
    env = gym.make("ServoPendulumSurrogate-v0", model=surrogate_model)
    e = raised(lambda: env.reset(options={"state": [0.0, 0.0, 10.0, 0.0]}), errors.EnvStateError, "theta")
    assert "outside the model's domain" in str(e)


def test_errors_pickle_with_their_field():
    e = errors.ParameterError("parameter `M` must be positive", "M")
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is errors.ParameterError and str(back) == str(e) and back.field == "M"
    assert errors.ModelFormatError("plain message").field is None


def test_python_raised_errors_name_their_field_too():
    raised(lambda: design.lqr_gain("paper", Q=np.eye(3)), errors.ControlDesignError, "Q")


def test_only_errors_rs_turns_rust_errors_into_python_ones():
    from pathlib import Path

    src = Path(__file__).resolve().parent.parent / "rust" / "python" / "src"
    for path in src.glob("*.rs"):
        if path.name != "errors.rs":
            text = path.read_text()
            assert "PyValueError" not in text and "create_exception!" not in text, path.name


def test_reset_options_name_their_field(surrogate_model):
    env = gym.make("ServoPendulum-v0")
    raised(lambda: env.reset(options={"state": [0.0, 0.0]}), errors.DataError, "state")
    v = ServoPendulumVectorEnv(2)
    raised(lambda: v.reset(options={"reset_mask": np.zeros(2, bool)}), errors.DataError, "reset_mask")
    raised(lambda: v.reset(options={"state": np.zeros((3, 4))}), errors.DataError, "state")
    s = gym.make("ServoPendulumSurrogate-v0", model=surrogate_model)
    raised(lambda: s.reset(options={"history": {"y": np.zeros((3, 4)), "u": np.zeros(2)}}), errors.DataError, "y")


def test_dataset_errors_name_their_field(tmp_path):
    from servo_pendulum.identify import Dataset

    u, y = np.zeros((5, 1)), np.zeros((5, 4))
    raised(lambda: Dataset(u, y[:4], 0.01), errors.DataError, "y")
    raised(lambda: Dataset(u, y, 0.0), errors.DataError, "dt")
    raised(lambda: Dataset(u, y, 0.01, episode=[0, 1, 0, 1, 1]), errors.DataError, "episode")
    bad = y.copy()
    bad[2, 1] = np.inf
    raised(lambda: Dataset(u, bad, 0.01), errors.DataError, "y")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(errors.DatasetFormatError):
        Dataset.load(tmp_path / "other.npz")
