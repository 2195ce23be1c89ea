"""The argument checks written in Python raise the same hierarchy as the Rust core: a
ServoPendulumError subclass (still a ValueError) naming its field, never a bare ValueError."""

import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum import errors, rl_envs, rl_training, workflow_config
from servo_pendulum.envs import ServoPendulumVectorEnv, keywords
from servo_pendulum.identify import NarxModel, collect, collect_wide, compare, least_squares, metrics
from servo_pendulum.policy import LinearStateFeedback

ROOT = Path(__file__).resolve().parent.parent


def raised(call, cls, field):
    """`call()` raises exactly `cls` (a ServoPendulumError, hence a ValueError) with `.field == field`."""
    with pytest.raises(cls) as info:
        call()
    e = info.value
    assert type(e) is cls and isinstance(e, ValueError), type(e)
    assert e.field == field, (e.field, str(e))
    return e


@pytest.fixture(scope="module")
def data():
    return collect(duration_s=1.0, noise_std=1.0, seed=0)


def test_fit_arguments(data):
    u, y = data.u, data.y

    def fit(**kw):
        return lambda: NarxModel.fit(u, y, **{"hidden": 2, "max_epochs": 1, **kw})

    raised(fit(max_epochs=-1), errors.ConfigError, "max_epochs")
    raised(fit(structure="deep"), errors.ConfigError, "structure")
    raised(fit(hidden=0), errors.ConfigError, "hidden")
    raised(fit(output_lags=[1, 1, -1, 1]), errors.ConfigError, "output_lags")
    raised(fit(input_lags=-1), errors.ConfigError, "input_lags")
    raised(fit(seed=-1), errors.ConfigError, "seed")
    raised(lambda: NarxModel.fit(u, y[:-1], hidden=2, max_epochs=1), errors.DataError, "y")
    bad = u.copy()
    bad[3] = np.nan
    raised(lambda: NarxModel.fit(bad, y, hidden=2, max_epochs=1), errors.DataError, "u")
    raised(lambda: NarxModel.fit(u, y, episode=np.zeros(3), hidden=2, max_epochs=1), errors.DataError, "episode")


def test_refine_and_simulation_arguments(surrogate_data, surrogate_model):
    m, d = surrogate_model, surrogate_data
    raised(lambda: m.refine(d.u, d.y, horizon=0), errors.ConfigError, "horizon")
    raised(lambda: m.refine(d.u, d.y, horizon=[4, 2]), errors.ConfigError, "horizon")
    raised(lambda: m.refine(d.u, d.y, stride=-1), errors.ConfigError, "stride")
    raised(lambda: m.refine(d.u, d.y, validation_fraction=1.0), errors.ConfigError, "validation_fraction")
    raised(lambda: m.refine(d.u, d.y, gain=np.zeros(4)), errors.ConfigError, "w")
    raised(lambda: m.refine(d.u, d.y, w=d.u[:-1], gain=np.zeros(4)), errors.DataError, "w")
    raised(lambda: m.refine(d.u, d.y, w=d.u), errors.ConfigError, "gain")
    raised(lambda: m.refine(d.u, d.y, w=d.u, gain=np.zeros(3)), errors.DataError, "gain")
    raised(lambda: m.k_step(d.u, d.y, 0), errors.ConfigError, "k")
    raised(lambda: m.predict(d.u, d.y[:-1]), errors.DataError, "y")
    raised(lambda: m.simulate(d.u, d.y[:0]), errors.DataError, "y_init")


def test_collect_arguments():
    raised(lambda: collect(duration_s=-1.0), errors.ConfigError, "duration_s")
    raised(lambda: collect(duration_s=1.0, episodes=0), errors.ConfigError, "episodes")
    raised(lambda: collect(duration_s=1.0, quantization=-1.0), errors.ConfigError, "quantization")
    raised(
        lambda: collect(duration_s=1.0, measurement_noise=[0.0, -1.0, 0.0, 0.0]),
        errors.ConfigError,
        "measurement_noise",
    )
    raised(lambda: collect(duration_s=1.0, gain=[1.0, 2.0]), errors.ConfigError, "gain")
    raised(lambda: collect(duration_s=1.0, initial_state=[0.0, np.inf, 0.0, 0.0]), errors.ConfigError, "initial_state")
    raised(lambda: collect_wide(10.0, episodes=1), errors.ConfigError, "episodes")
    raised(lambda: collect_wide(10.0, noise_scale=-1.0), errors.ConfigError, "noise_scale")


def test_env_keywords_and_reset_arguments():
    raised(lambda: gym.make("ServoPendulum-v0", render_mode="film"), errors.ConfigError, "render_mode")
    raised(lambda: gym.make("ServoPendulum-v0", controller="pid"), errors.ConfigError, "controller")
    raised(lambda: gym.make("ServoPendulum-v0", lsvf_gain=[1.0] * 4), errors.ConfigError, "controller")
    raised(
        lambda: gym.make("ServoPendulum-v0", controller="lsvf", lsvf_gain=[np.nan] * 4), errors.ConfigError, "lsvf_gain"
    )
    raised(lambda: ServoPendulumVectorEnv(0), errors.ConfigError, "num_envs")
    raised(lambda: ServoPendulumVectorEnv(2, autoreset_mode="sometimes"), errors.ConfigError, "autoreset_mode")
    raised(lambda: ServoPendulumVectorEnv(2, max_episode_steps=0), errors.ConfigError, "max_episode_steps")
    raised(lambda: ServoPendulumVectorEnv(2, render_envs=[5]), errors.ConfigError, "render_envs")
    raised(lambda: keywords.keywords("rocket"), errors.ConfigError, "kind")
    v = ServoPendulumVectorEnv(2)
    raised(lambda: v.reset(seed=-1), errors.ConfigError, "seed")
    raised(lambda: v.reset(seed=[0]), errors.ConfigError, "seed")
    raised(lambda: v.reset(seed=[0, -3]), errors.ConfigError, "seed")


def test_policy_and_compare_specs(tmp_path):
    raised(lambda: compare.check_policy("telepathy"), errors.ConfigError, "policy")
    raised(lambda: compare.make_policy("lsvf"), errors.ConfigError, "gain")
    raised(lambda: LinearStateFeedback([1.0, 2.0]), errors.ConfigError, "gain")
    missing = tmp_path / "model.npz"  # the arguments are checked before the model is read
    raised(lambda: compare.compare(missing, episodes=0), errors.ConfigError, "episodes")
    raised(lambda: compare.compare(missing, tolerance=-1.0), errors.ConfigError, "tolerance")
    raised(lambda: rl_envs._check_kind("moon", None), errors.ConfigError, "kind")
    raised(lambda: rl_envs._check_kind("true", "model.npz"), errors.ConfigError, "model")
    raised(lambda: rl_training._schedule("cosine:1e-3", "learning_rate"), errors.ConfigError, "learning_rate")
    raised(lambda: workflow_config.TrainConfig.from_dict({"epochz": 3}), errors.ConfigError, "epochz")


def test_metrics_and_least_squares_inputs():
    raised(lambda: metrics.rmse(np.zeros(5), np.zeros(4)), errors.DataError, "y_hat")
    raised(lambda: metrics.mse(np.zeros((2, 2, 2)), np.zeros((2, 2, 2))), errors.DataError, "y")
    raised(lambda: least_squares(lambda x: x, np.zeros((2, 2))), errors.DataError, "x0")
    raised(lambda: least_squares(lambda x: x, [1.0], max_iter=-1), errors.ConfigError, "max_iter")


#: Deliberate bare ValueErrors: (file, a fragment of the message) -> why it stays a ValueError.
ALLOWED = {
    ("python/servo_pendulum/workflow_demo.py", "is not registered in this installation"): (
        "an internal invariant, not user input: demo imports servo_pendulum.envs, which registers the id, "
        "just before it checks"
    ),
}


def test_no_bare_value_error_raised_in_the_package():
    pattern = re.compile(r"\braise\s+ValueError\b")
    found = [
        (path.relative_to(ROOT).as_posix(), number, line.strip())
        for folder in ("identify", "envs", "python/servo_pendulum")
        for path in sorted((ROOT / folder).rglob("*.py"))
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    left = [site for site in found if not any(site[0] == f and fragment in site[2] for f, fragment in ALLOWED)]
    assert not left, "raise a servo_pendulum.errors class naming its field instead:\n" + "\n".join(
        f"{file}:{number}: {line}" for file, number, line in left
    )
    for f, fragment in ALLOWED:  # a stale allowance would mislead
        assert any(file == f and fragment in line for file, _, line in found), (f, fragment)


def test_closed_loop_free_run_names_a_bad_gain_or_saturation():
    # Both used to reach Rust unchecked: a negative saturation panicked, a NaN gain ran silently.
    data = collect(2.0, seed=0)
    m = NarxModel.fit(data.u, data.y, input_lags=1, output_lags=1, hidden=0, structure="linear+tansig", max_epochs=0)
    w, y0, u0 = np.zeros(10), data.y[:1], data.u[:1]
    with pytest.raises(errors.ConfigError, match="max_voltage") as e:
        m.simulate_closed_loop(w, y0, u0, [1.0, 2.0, 3.0, 4.0], max_voltage=-1.0)
    assert e.value.field == "max_voltage"
    with pytest.raises(errors.DataError, match="NaN") as e:
        m.simulate_closed_loop(w, y0, u0, [np.nan, 0.0, 0.0, 0.0])
    assert e.value.field == "gain"
