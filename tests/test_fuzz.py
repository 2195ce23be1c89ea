"""Property-based fuzzing of the public entry points (issue 13, item 7), with hypothesis.

Each property: any input either works (and what it returns is well formed) or raises one of the
project's documented errors (``servo_pendulum.errors.ServoPendulumError`` and its subclasses),
never another exception, a panic or a hang; and a refused call leaves nothing changed (the env's
state, the saved file). Bounded for CI: a fixed example count per property and a deadline per
example, derandomised so a run repeats. The loaders' byte-level mutants are in
``tests/loader_mutants.py`` (``tests/test_loaders.py``); ``rust/narx/tests/fuzz_reader.rs`` fuzzes
the Rust model reader.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import servo_pendulum.envs  # noqa: F401 (registers the env ids)
from servo_pendulum.errors import ServoPendulumError
from servo_pendulum.identify import NarxModel, least_squares

FUZZ = settings(
    max_examples=150,
    deadline=2000,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# Numbers at the edges: signed zeros, tiny and huge magnitudes, NaN, infinities.
edge_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-308, 1e308, -1e308, 2.0**63, 1e30]),
)
edge_ints = st.one_of(st.integers(-(2**70), 2**70), st.sampled_from([0, 1, -1, 2**31, 2**32, 2**63, 2**64 + 3]))
dtypes = st.sampled_from(
    [np.float16, np.float32, np.float64, np.int8, np.int64, np.uint8, np.uint64, np.bool_, np.complex64, "U3", "S3"]
)


@st.composite
def arrays(draw, shapes=((), (1,), (2,), (1, 1), (0,), (3, 2))):
    dtype = draw(dtypes)
    shape = draw(st.sampled_from(shapes))
    values = draw(st.lists(edge_floats, min_size=6, max_size=6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = np.resize(np.asarray(values, dtype=np.float64), int(np.prod(shape)) if shape else 1)
        return (base.astype(dtype) if np.dtype(dtype).kind not in "US" else base.astype(str).astype(dtype)).reshape(
            shape
        )


actions = st.one_of(
    edge_floats,
    edge_ints,
    st.text(max_size=4),
    st.binary(max_size=4),
    st.booleans(),
    st.complex_numbers(),
    st.none(),
    st.lists(edge_floats, max_size=3),
    arrays(),
)


@pytest.fixture(scope="module")
def env():
    e = gym.make("ServoPendulum-v0")
    e.reset(seed=0)
    yield e
    e.close()


@FUZZ
@given(action=actions)
def test_any_action_steps_or_is_refused_with_the_state_kept(env, action):
    before = env.unwrapped.state.copy()
    try:
        obs, reward, terminated, truncated, info = env.step(action)
    except ServoPendulumError:
        np.testing.assert_array_equal(env.unwrapped.state, before)  # refused: nothing moved
        return
    assert obs.shape == (4,) and obs.dtype == np.float32
    assert type(reward) is float and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert np.all(np.isfinite(obs)) or info.get("non_finite")
    if terminated or truncated:
        env.reset(seed=1)


# (gym.make's own max_episode_steps is Gymnasium's TimeLimit, which raises its own errors.)
env_keywords = st.fixed_dictionaries(
    {},
    optional={
        "max_voltage": st.one_of(edge_floats, st.text(max_size=3)),
        "dt": edge_floats,
        "substeps": st.one_of(edge_ints, edge_floats),
        "theta_limit": edge_floats,
        "x_limit": edge_floats,
    },
)


@FUZZ
@given(kwargs=env_keywords)
def test_any_env_keywords_make_an_env_or_a_named_error(kwargs):
    try:
        e = gym.make("ServoPendulum-v0", **kwargs)
    except ServoPendulumError as err:
        assert err.field, f"no field named for {kwargs}: {err}"
        return
    try:
        obs, _ = e.reset(seed=0)
        assert obs.shape == (4,)
        e.step(0.0)
    except ServoPendulumError:
        pass
    finally:
        e.close()


_RNG = np.random.default_rng(0)
_U = _RNG.uniform(-1, 1, 120)
_Y = np.convolve(_U, 0.2 * 0.8 ** np.arange(20))[:120]


@FUZZ
@given(
    input_lags=st.one_of(st.integers(-2, 4), edge_floats, st.sampled_from([2**40, "2"])),
    output_lags=st.one_of(st.integers(-2, 4), edge_floats, st.sampled_from([2**40])),
    hidden=st.one_of(st.integers(-2, 6), st.sampled_from([10**6, 2**62, 10**12, 2.5, float("nan")])),
    max_epochs=st.one_of(st.integers(-1, 3), edge_floats),
    mu=st.one_of(st.none(), edge_floats),
)
def test_fit_arguments_fit_or_are_named(input_lags, output_lags, hidden, max_epochs, mu):
    extra = {} if mu is None else {"mu": mu}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = NarxModel.fit(
                _U,
                _Y,
                input_lags=input_lags,
                output_lags=output_lags,
                hidden=hidden,
                max_epochs=max_epochs,
                threads=1,
                **extra,
            )
    except ServoPendulumError as err:
        assert err.field
        return
    p = m.simulate(_U, _Y[: m.max_lag])
    assert p.shape == (120 - m.max_lag, 1)


@FUZZ
@given(
    mu=edge_floats,
    mu_dec=edge_floats,
    mu_inc=edge_floats,
    mu_max=edge_floats,
    max_iter=st.integers(0, 50),
)
def test_least_squares_options_run_or_are_named(mu, mu_dec, mu_inc, mu_max, max_iter):
    def residual(x):
        return np.array([x[0] ** 2 + 1.0, x[1] - 2.0])

    try:
        r = least_squares(residual, [0.5, 0.5], mu=mu, mu_dec=mu_dec, mu_inc=mu_inc, mu_max=mu_max, max_iter=max_iter)
    except ServoPendulumError as err:
        assert err.field
        return
    assert r.x.shape == (2,) and np.isfinite(r.cost)


flip_lists = st.lists(st.tuples(st.integers(0, 10**9), st.integers(0, 7)), min_size=1, max_size=4)


def _flipped(raw: bytes, flips, folder, name: str):
    """``raw`` with the bits ``flips`` ((byte position mod length, bit)) inverted, written to ``folder/name``."""
    b = bytearray(raw)
    for pos, bit in flips:
        b[pos % len(b)] ^= 1 << bit
    path = folder / name
    path.write_bytes(bytes(b))
    return path


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = NarxModel.fit(_U, _Y, input_lags=2, output_lags=2, hidden=2, max_epochs=3, seed=0, threads=1)
    path = tmp_path_factory.mktemp("fuzz") / "model.npz"
    m.save(path)
    return path, path.read_bytes(), m.simulate(_U, _Y[:2])


@FUZZ
@given(flips=flip_lists)
def test_a_damaged_model_file_is_refused_or_unchanged(saved_model, tmp_path_factory, flips):
    _, raw, expected = saved_model
    bad = _flipped(raw, flips, tmp_path_factory.mktemp("flip"), "model.npz")
    try:
        m = NarxModel.load(bad)
    except ServoPendulumError:
        return
    # Accepted: only bytes nothing reads were hit, so the model is the same one.
    np.testing.assert_array_equal(m.simulate(_U, _Y[:2]), expected)


@pytest.fixture(scope="module")
def vec_env():
    e = gym.make_vec("ServoPendulum-v0", 3)
    e.reset(seed=0)
    yield e
    e.close()


@FUZZ
@given(action=st.one_of(arrays(shapes=((3,), (3, 1), (1,), (2,), (4,), (3, 2), (), (0,))), actions))
def test_any_batch_of_actions_steps_or_is_refused(vec_env, action):
    try:
        obs, reward, terminated, truncated, _ = vec_env.step(action)
    except ServoPendulumError:
        return
    assert obs.shape == (3, 4) and reward.shape == (3,) and terminated.shape == (3,) and truncated.shape == (3,)


@pytest.fixture(scope="module")
def saved_dataset(tmp_path_factory):
    from servo_pendulum.identify import collect

    d = collect(2.0, seed=0)
    path = tmp_path_factory.mktemp("fuzz") / "data.npz"
    d.save(path)
    return path, path.read_bytes(), d


@FUZZ
@given(flips=flip_lists)
def test_a_damaged_dataset_file_is_refused_or_unchanged(saved_dataset, tmp_path_factory, flips):
    from servo_pendulum.identify import Dataset

    _, raw, expected = saved_dataset
    bad = _flipped(raw, flips, tmp_path_factory.mktemp("flip"), "data.npz")
    try:
        d = Dataset.load(bad)
    except ServoPendulumError:
        return
    for name in ("u", "y", "t", "episode"):
        np.testing.assert_array_equal(getattr(d, name), getattr(expected, name))
    assert d.dt == expected.dt and d.metadata == expected.metadata


def test_substeps_that_would_hang_a_step_are_refused():
    # Found by the keywords property in CI: substeps=2**31 was accepted and a step ran ~40 s.
    with pytest.raises(ServoPendulumError) as e:
        gym.make("ServoPendulum-v0", substeps=2**31)
    assert e.value.field == "substeps" and "100000" in str(e.value)
    gym.make("ServoPendulum-v0", substeps=100_000).close()
