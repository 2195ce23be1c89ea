"""Issue 13, item 2: no panic or abort reachable from Python. Each argument the audit found to
abort the interpreter, panic, or be silently accepted is now refused with a named error of
servo_pendulum.errors; a non-finite state ends the episode with reward 0 and a flag.

The former aborts (allocations the size of the argument) run in a subprocess with an address
space limit, so a regression fails the test instead of killing the suite."""

import json
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum import _native, errors, limits
from servo_pendulum.envs import ServoPendulumVectorEnv
from servo_pendulum.identify import NarxModel


def raised(call, cls, field):
    """`call()` raises exactly `cls` with `.field == field`; returns the error."""
    with pytest.raises(cls) as info:
        call()
    e = info.value
    assert type(e) is cls and isinstance(e, errors.ServoPendulumError), type(e)
    assert e.field == field, (e.field, str(e))
    return e


# Former aborts, in a child limited to 2 GiB of address space ---------------------------------

_CHILD = textwrap.dedent(
    """
    import json, resource, sys
    resource.setrlimit(resource.RLIMIT_AS, (2 * 2**30, 2 * 2**30))
    import numpy as np, gymnasium as gym
    import servo_pendulum.envs
    from servo_pendulum import errors
    from servo_pendulum.identify import NarxModel, collect
    rng = np.random.default_rng(0)
    u = rng.normal(size=(300, 1))
    y = np.cumsum(u, axis=0) * 0.01
    cases = {
        "make_vec": lambda: gym.make_vec("ServoPendulum-v0", num_envs=10**7),
        "hidden_5000": lambda: NarxModel.fit(u, y, hidden=5000, max_epochs=1),
        "hidden_1e12": lambda: NarxModel.fit(u, y, hidden=10**12, max_epochs=1),
        "hidden_2_62": lambda: NarxModel.fit(u, y, hidden=2**62, max_epochs=1),
        "collect": lambda: collect(1e7),
    }
    out = {}
    for name, call in cases.items():
        try:
            call()
            out[name] = None
        except BaseException as e:
            out[name] = [type(e).__name__, getattr(e, "field", None), isinstance(e, MemoryError)]
    print(json.dumps(out))
    """
)


def test_former_aborts_are_resource_limit_errors():
    p = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    got = json.loads(p.stdout.strip().splitlines()[-1])
    field = {"make_vec": "num_envs", "collect": "duration_s"}
    for name, result in got.items():
        assert result == ["ResourceLimitError", field.get(name, "hidden"), True], (name, result)


def test_the_budget_is_the_documented_one(monkeypatch):
    monkeypatch.setenv("SERVO_PENDULUM_MEMORY_BUDGET", str(2**20))
    e = raised(lambda: ServoPendulumVectorEnv(1000), errors.ResourceLimitError, "num_envs")
    assert "GiB" in str(e) and isinstance(e, MemoryError)
    monkeypatch.setenv("SERVO_PENDULUM_MEMORY_BUDGET", "lots")
    raised(lambda: ServoPendulumVectorEnv(2), errors.ConfigError, "SERVO_PENDULUM_MEMORY_BUDGET")
    monkeypatch.delenv("SERVO_PENDULUM_MEMORY_BUDGET")
    assert limits.memory_budget() == limits.MEMORY_BUDGET_BYTES


def test_ordinary_fits_pass_the_memory_estimate():
    from servo_pendulum.identify.narx_options import fit_memory_bytes

    # The paper's network on a long record: far inside the budget.
    assert fit_memory_bytes(200_000, 10, 60, 4, False, 2) < limits.MEMORY_BUDGET_BYTES / 4
    # Grows with hidden squared at least (the normal equations).
    assert fit_memory_bytes(300, 4, 5000, 1, False, 1) > 100 * fit_memory_bytes(300, 4, 400, 1, False, 1)


def test_threads_are_bounded():
    raised(lambda: gym.make_vec("ServoPendulum-v0", num_envs=2, threads=10**6), errors.ResourceLimitError, "threads")
    raised(lambda: ServoPendulumVectorEnv(2, threads=1.5), errors.ConfigError, "threads")
    rng = np.random.default_rng(0)
    u = rng.normal(size=(200, 1))
    raised(lambda: NarxModel.fit(u, np.cumsum(u, 0), hidden=2, threads=10**6), errors.ResourceLimitError, "threads")


# Panics --------------------------------------------------------------------------------------


def test_a_rust_panic_is_an_internal_error_not_a_panic_exception():
    e = raised(lambda: _native._panic_for_tests("boom"), errors.InternalError, "panic")
    assert "boom" in str(e) and isinstance(e, RuntimeError) and isinstance(e, Exception)


def test_closed_loop_saturation_is_checked_before_the_core_clamps(surrogate_model):
    m = surrogate_model
    w, y0, u0 = np.zeros((20, 1)), np.zeros((m.max_lag, 4)), np.zeros((m.max_lag, 1))
    k = np.ones((1, 4))
    for bad in (float("nan"), -5.0):
        raised(lambda b=bad: m.simulate_closed_loop(w, y0, u0, k[0], max_voltage=b), errors.ConfigError, "max_voltage")
        # The binding itself, below the Python checks (this panicked in the core's clamp).
        raised(lambda b=bad: m._net.simulate_closed_loop(w, y0, u0, k, b, None), errors.ConfigError, "max_input")


# Physical parameters and the integration -----------------------------------------------------


@pytest.mark.parametrize(
    "override, field",
    [({"Ki": 1e308}, "Ki"), ({"m": 1e-308}, "m"), ({"l": 1e308}, "l"), ({"Ra": 1e-308}, "Ra"), ({"J": 1e308}, "J")],
)
def test_parameters_whose_coefficients_overflow_are_named(override, field):
    e = raised(lambda: gym.make("ServoPendulum-v0", **override), errors.ParameterError, field)
    assert "not usable" in str(e)


def test_zero_rotor_inertia_needs_enough_substeps():
    # Jm = 0: a massless rotor. The cart's drag then acts on M + m alone (about 1.2 kg instead
    # of 131 kg with the rotor on the paper rig): a 0.44 ms time constant RK4 must resolve.
    e = raised(lambda: gym.make("ServoPendulum-v0", Jm=0.0), errors.ConfigError, "substeps")
    assert "substeps >= 10" in str(e)
    env = gym.make("ServoPendulum-v0", Jm=0.0, substeps=10)
    env.reset(seed=0)
    for _ in range(100):
        obs, reward, terminated, _, info = env.step(np.array([24.0], np.float32))
        assert np.all(np.isfinite(obs)) and "non_finite" not in info
        if terminated:
            break


def test_a_sample_period_the_integrator_cannot_follow_is_refused():
    raised(lambda: gym.make("ServoPendulum-v0", dt=10.0), errors.ConfigError, "substeps")
    raised(lambda: ServoPendulumVectorEnv(2, dt=10.0), errors.ConfigError, "substeps")
    raised(lambda: ServoPendulumVectorEnv(2, Jm=[0.00325, 0.0]), errors.ConfigError, "substeps")
    from servo_pendulum.identify import collect

    raised(lambda: collect(100.0, dt=10.0, noise_hold=10.0), errors.ConfigError, "substeps")


def test_a_non_finite_state_terminates_with_reward_zero_and_a_flag():
    env = gym.make("ServoPendulum-v0")
    env.reset(options={"state": [0.0, 0.0, 0.0, 1e300]})
    obs, reward, terminated, truncated, info = env.step(np.array([0.0], np.float32))
    assert terminated and not truncated and reward == 0.0 and info["non_finite"] is True
    assert not np.all(np.isfinite(obs))
    v = ServoPendulumVectorEnv(2)
    v.reset(options={"state": np.array([[0.0, 0.0, 0.0, 1e300], [0.0, 0.0, 0.01, 0.0]])})
    obs, reward, terminated, _, info = v.step(np.zeros(2))
    assert terminated.tolist() == [True, False] and reward.tolist() == [0.0, 1.0]
    assert info["non_finite"].tolist() == [True, False]


# Actions, substeps, reset options ----------------------------------------------------------


@pytest.mark.parametrize(
    "action",
    [
        "3.0",
        b"3",
        np.array(["3"]),
        np.array([3 + 4j]),
        3 + 0j,
        np.ma.masked_array([3.0], mask=[True]),
        np.ma.masked_array([3.0], mask=[False]),
        True,
        np.array([True]),
        np.bool_(False),
        np.array([object()]),
        np.array(["2026-01-01"], dtype="datetime64[D]"),
        10**400,
    ],
    ids=repr,
)
def test_only_real_numeric_actions(action):
    env = gym.make("ServoPendulum-v0")
    env.reset(seed=0)
    state = env.unwrapped.state
    raised(lambda: env.step(action), errors.DataError, "action")
    assert np.array_equal(env.unwrapped.state, state)
    v = ServoPendulumVectorEnv(1)
    v.reset(seed=0)
    raised(lambda: v.step(np.atleast_1d(action)), errors.DataError, "actions")


@pytest.mark.parametrize("action", [3, 3.0, np.int64(3), np.float16(3.0), [3.0], np.array([3], np.int32)], ids=repr)
def test_real_actions_of_any_width_still_step(action):
    env = gym.make("ServoPendulum-v0")
    env.reset(seed=0)
    assert env.step(action)[4]["voltage"] == 3.0


def test_substeps_must_be_a_whole_number():
    raised(lambda: gym.make("ServoPendulum-v0", substeps=2.5), errors.ConfigError, "substeps")
    raised(lambda: gym.make("ServoPendulum-v0", substeps=True), errors.ConfigError, "substeps")
    raised(lambda: ServoPendulumVectorEnv(2, substeps=2.5), errors.ConfigError, "substeps")
    assert gym.make("ServoPendulum-v0", substeps=4.0).unwrapped._core.substeps == 4


def test_reset_options_must_be_a_mapping(surrogate_model):
    raised(lambda: gym.make("ServoPendulum-v0").reset(options=[1, 2]), errors.ConfigError, "options")
    raised(lambda: ServoPendulumVectorEnv(2).reset(options=[1, 2]), errors.ConfigError, "options")
    s = gym.make("ServoPendulumSurrogate-v0", model=surrogate_model)
    raised(lambda: s.reset(options=("state",)), errors.ConfigError, "options")


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"substeps": 2**40}, "substeps"),
        ({"theta_limit": "0.2"}, "theta_limit"),
        ({"x_limit": float("nan")}, "x_limit"),
        ({"max_voltage": -1.0}, "max_voltage"),
        ({"max_voltage": 1e308}, "max_voltage"),
        ({"dt": b"0.01"}, "dt"),
        # Names given as numbers (found by tests/hardening_audit.py: the binding's TypeError before)
        ({"preset": 2**63 + 10}, "preset"),
        ({"reward": 0.5}, "reward"),
        ({"controller": True}, "controller"),
    ],
    ids=repr,
)
def test_env_numbers_are_real_and_in_range(kw, field):
    raised(lambda: gym.make("ServoPendulum-v0", **kw), errors.ConfigError, field)
    raised(lambda: ServoPendulumVectorEnv(2, **kw), errors.ConfigError, field)


def test_names_given_as_numbers_are_refused_by_the_surrogate_envs_too(surrogate_model):
    raised(
        lambda: gym.make("ServoPendulumSurrogate-v0", model=surrogate_model, preset=True), errors.ConfigError, "preset"
    )
    raised(lambda: gym.make("ServoPendulumSurrogate-v0", model=surrogate_model, reward=1), errors.ConfigError, "reward")


def test_randomize_must_be_a_mapping():
    raised(lambda: ServoPendulumVectorEnv(2, randomize=True), errors.ConfigError, "randomize")
    raised(lambda: ServoPendulumVectorEnv(2, randomize=[("M", 0.1)]), errors.ConfigError, "randomize")


def test_max_episode_steps_is_a_whole_number_in_range():
    for bad in (2**70, True, 0, 2.5):
        raised(lambda b=bad: ServoPendulumVectorEnv(2, max_episode_steps=b), errors.ConfigError, "max_episode_steps")


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"output_lags": 2.5}, "output_lags"),
        ({"output_lags": "0.2"}, "output_lags"),
        ({"input_lags": float("nan")}, "input_lags"),
        ({"hidden": float("inf")}, "hidden"),
        ({"seed": "0"}, "seed"),
        ({"max_fail": -1}, "max_fail"),
        ({"max_fail": float("nan")}, "max_fail"),
        ({"mu": "0.001"}, "mu"),
    ],
    ids=repr,
)
def test_fit_numbers_are_whole_or_real_as_they_should_be(kw, field):
    rng = np.random.default_rng(0)
    u = rng.normal(size=(200, 1))
    args = {"hidden": 2, "max_epochs": 1, **kw}
    raised(lambda: NarxModel.fit(u, np.cumsum(u, 0), **args), errors.ConfigError, field)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"episodes": float("nan")}, "episodes"),
        ({"episodes": float("inf")}, "episodes"),
        ({"seed": "0.2"}, "seed"),
        ({"substeps": 1e308}, "substeps"),
        ({"noise_std": "1"}, "noise_std"),
    ],
    ids=repr,
)
def test_collect_numbers_are_whole_or_real_as_they_should_be(kw, field):
    from servo_pendulum.identify import collect

    raised(lambda: collect(1.0, **kw), errors.ConfigError, field)


def test_collect_with_a_subnormal_sample_period_is_a_resource_limit():
    from servo_pendulum.identify import collect

    raised(lambda: collect(3.0, dt=1e-308, noise_hold=1e-308), errors.ResourceLimitError, "duration_s")


def test_a_refine_beyond_the_memory_budget_is_refused_naming_the_horizon(monkeypatch):
    """Whole-episode windows of a long record: the forward sensitivities alone grow with the
    window's length times the weights (here ~60 MB), checked before Rust allocates them."""
    from servo_pendulum.identify import NarxModel
    from servo_pendulum.identify.narx_options import refine_memory_bytes

    rng = np.random.default_rng(0)
    u, y = rng.standard_normal((4000, 1)), np.cumsum(rng.standard_normal((4000, 2)), 0) * 0.01
    model = NarxModel.fit(u, y, hidden=20, max_epochs=1, threads=1)
    p = len(model._net.state()["weights"])
    need = refine_memory_bytes(p, 2, 1, model.max_lag, 4000, 1, 1)
    monkeypatch.setenv("SERVO_PENDULUM_MEMORY_BUDGET", str(need - 1))
    with pytest.raises(errors.ResourceLimitError) as e:
        model.refine(u, y, horizon="full", max_epochs=1, threads=1)
    assert e.value.field == "horizon" and "horizon='full'" in str(e.value)
    # Short windows of the same record fit in the same budget.
    assert model.refine(u, y, horizon=20, max_epochs=1, threads=1).n_outputs == 2
