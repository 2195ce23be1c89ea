import warnings

import numpy as np
import pytest


@pytest.fixture
def paper_params():
    from servo_pendulum.envs import resolve_params

    return resolve_params("paper")


def reference_derivative(p: dict, s: np.ndarray, voltage: float) -> np.ndarray:
    """MODEL.md's general-form equations, written out independently of the Rust code."""
    x, x_dot, th, th_dot = s
    nr = p["n"] * p["r"]
    alpha = p["Ki"] / (p["Ra"] * nr)
    beta = p["Beq"] + (p["Bm"] + p["Ki"] * p["Kb"] / p["Ra"]) / nr**2
    jr = p["Jm"] / nr**2
    m, l, big_m, g = p["m"], p["l"], p["M"], p["g"]
    # Solve the 2x2 mass-matrix system with numpy, not the closed form the Rust code uses.
    mass = np.array([[big_m + m + jr, m * l * np.cos(th)], [m * l * np.cos(th), p["J"] + m * l * l]])
    rhs = np.array(
        [alpha * voltage - beta * x_dot + m * l * th_dot**2 * np.sin(th), m * g * l * np.sin(th) - p["Bp"] * th_dot]
    )
    x_acc, th_acc = np.linalg.solve(mass, rhs)
    return np.array([x_dot, x_acc, th_dot, th_acc])


@pytest.fixture(scope="session")
def surrogate_data():
    """60 s of wide-range closed-loop data (collect_wide, seed 3): what the surrogate tests fit."""
    from servo_pendulum.identify import FallWarning, collect_wide

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FallWarning)
        return collect_wide(60.0, seed=3)


def small_surrogate(data, seed: int = 0):
    """A small linear+tansig surrogate (lags 1, 5 hidden neurons) of ``data``, trained in about a second."""
    from servo_pendulum.identify import NarxModel

    return NarxModel.fit_dataset(
        data,
        input_lags=1,
        output_lags=1,
        hidden=5,
        structure="linear+tansig",
        normalization="standard",
        max_epochs=30,
        min_grad=0.0,
        seed=seed,
    )


@pytest.fixture(scope="session")
def make_small_surrogate():
    """:func:`small_surrogate`, for tests that need several (an ensemble's members)."""
    return small_surrogate


@pytest.fixture(scope="session")
def surrogate_model(surrogate_data):
    """:func:`small_surrogate` of the session's data, seed 0."""
    return small_surrogate(surrogate_data)
