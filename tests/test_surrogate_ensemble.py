"""ServoPendulumSurrogate-v0 on an ensemble: the consensus state, the uncertainty and its limit."""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import servo_pendulum.envs  # noqa: F401  (registers the envs)
from servo_pendulum import identify
from servo_pendulum.errors import ConfigError, ModelFormatError
from servo_pendulum.identify import NarxEnsemble


@pytest.fixture(scope="module")
def ensemble(surrogate_data, make_small_surrogate):
    """Three small members (lags 1, 5 hidden) that differ by their seeds."""
    members = [make_small_surrogate(surrogate_data, seed) for seed in range(3)]
    return NarxEnsemble(members)


def make(model, **kwargs):
    return gym.make("ServoPendulumSurrogate-v0", model=model, controller="lsvf", **kwargs)


def run(env, n, seed=0):
    """States (n + 1, 4) [float64], applied voltages (n,) [V] and uncertainties (n,) of n steps."""
    env.reset(seed=seed)
    states, volts, spread = [env.unwrapped.state.copy()], [], []
    for w in np.random.default_rng(seed).normal(0.0, 0.5, n):
        _, _, terminated, truncated, info = env.step(np.array([w]))
        assert not (terminated or truncated), info
        states.append(env.unwrapped.state.copy())
        volts.append(info["voltage"])
        spread.append(info["uncertainty"])
    return np.array(states), np.array(volts), np.array(spread)


def test_the_state_is_the_members_mean_and_the_uncertainty_their_spread(ensemble):
    states, volts, spread = run(make(ensemble, uncertainty_limit=float("inf")), 80)
    # Replayed on the env's own trajectory, each member's one-step predictions: their mean is the
    # next state and their spread (NarxEnsemble.disagreement) the reported uncertainty.
    u = np.append(volts, 0.0).reshape(-1, 1)  # u[k] drove states[k] to states[k + 1]
    predictions = np.stack([m.predict(u, states) for m in ensemble.members])
    np.testing.assert_allclose(predictions.mean(axis=0), states[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ensemble.disagreement(u, states), spread, rtol=1e-9, atol=1e-15)
    assert np.all(spread > 0)


def test_an_uncertain_step_happens_and_truncates(ensemble):
    _, _, spread = run(make(ensemble, uncertainty_limit=float("inf")), 50)
    limit = float(np.median(spread))
    env = make(ensemble, uncertainty_limit=limit)
    env.reset(seed=0)
    for k, w in enumerate(np.random.default_rng(0).normal(0.0, 0.5, 50)):
        before = env.unwrapped._core.time
        _, _, _, truncated, info = env.step(np.array([w]))
        assert truncated == (spread[k] > limit)
        if truncated:
            assert info["uncertainty"] > limit and "above the limit" in info["too_uncertain"]
            assert "out_of_domain" not in info and env.unwrapped._core.time > before, "the step happened"
            break
    else:
        pytest.fail("no step above the median truncated")


def test_one_member_is_the_single_model_env(ensemble):
    single, one = make(ensemble.members[0]), make(NarxEnsemble(ensemble.members[:1]))
    for env in (single, one):
        env.reset(seed=4)
    for w in np.random.default_rng(4).normal(0.0, 0.5, 100):
        a, b = single.step(np.array([w])), one.step(np.array([w]))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4] and "uncertainty" not in a[4] and "uncertainty" not in b[4]


def test_saved_ensembles_load_by_path_and_pickle_mid_episode(ensemble, tmp_path):
    path = tmp_path / "ensemble.npz"
    ensemble.save(path)
    assert isinstance(identify.load_model(path), NarxEnsemble)
    env = make(str(path))
    assert env.unwrapped._core.n_members == 3
    env.reset(seed=1)
    env.step(np.array([0.3]))
    twin = pickle.loads(pickle.dumps(env))
    for w in (0.5, -1.0, 2.0):
        a, b = env.step(np.array([w])), twin.step(np.array([w]))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[4]["uncertainty"] == b[4]["uncertainty"]
    junk = tmp_path / "junk.npz"
    np.savez(junk, format=np.array("something-else"))
    with pytest.raises(ModelFormatError) as e:
        identify.load_model(junk)
    assert e.value.field == "format"


@pytest.mark.parametrize("bad", [-0.1, float("nan"), "high", [1.0]])
def test_a_bad_limit_is_named(ensemble, bad):
    with pytest.raises(ConfigError) as e:
        make(ensemble, uncertainty_limit=bad)
    assert e.value.field == "uncertainty_limit"


def test_the_default_limit_is_twice_the_training_datas_largest_disagreement(ensemble, surrogate_data):
    assert make(ensemble).unwrapped.uncertainty_limit == float("inf"), "nothing recorded: no limit"
    recorded = NarxEnsemble(ensemble.members)
    record = recorded.record_disagreement([(ep.u, ep.y) for ep in surrogate_data.episodes()])
    assert record == recorded.provenance["disagreement"] and 0 < record["median"] <= record["p99"] <= record["max"]
    env = make(recorded)
    assert env.unwrapped.uncertainty_limit == 2.0 * record["max"]
    assert env.unwrapped._core.uncertainty_limit == 2.0 * record["max"]
    assert make(recorded, uncertainty_limit=0.5).unwrapped.uncertainty_limit == 0.5
    assert make(ensemble.members[0]).unwrapped.uncertainty_limit == float("inf")


def test_the_vector_env_refuses_an_ensemble_by_name(ensemble):
    with pytest.raises(ConfigError) as e:
        gym.make_vec("ServoPendulumSurrogate-v0", num_envs=2, vectorization_mode="vector_entry_point", model=ensemble)
    assert e.value.field == "model" and "ensemble of 3" in str(e.value)


def test_fit_rig_members_give_an_ensemble_with_its_disagreement_on_the_log():
    from servo_pendulum import control

    gain = control.lsvf_gain("quanser-ip02")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = identify.collect(4.0, preset="quanser-ip02", dt=0.002, noise_std=5.0, gain=gain, rig="ip02", seed=3)
        ens = identify.fit_rig(log, gain, members=2, hidden=2, curriculum=((10, 1),))
    assert isinstance(ens, NarxEnsemble) and ens.n_members == 2 and ens.provenance["seeds"] == [0, 1]
    d = ens.provenance["disagreement"]
    assert 0 < d["median"] <= d["p99"] <= d["max"]
    with pytest.raises(ConfigError) as e:
        identify.fit_rig(log, gain, members=0)
    assert e.value.field == "members"
