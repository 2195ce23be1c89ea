"""The references ``bench_python.py`` times ``collect`` against: the same closed-loop experiment
(LSVF, Gaussian excitation, RK4 with substeps) written in numpy and in plain Python, and the
noise-free check that both retrace ``collect`` sample by sample."""

from __future__ import annotations

import math

import numpy as np

from servo_pendulum.identify import collect

DT = 0.01
SUBSTEPS = 2
MAX_VOLTAGE = 24.0  # paper preset's amplifier limit
X_LIMIT = 0.5  # paper preset's track limit
THETA_LIMIT = 0.21  # collect's default angle limit
NOISE_STD = 5.0  # collect's default excitation


def derived(params: dict) -> dict:
    """The plant's coefficients, as MODEL.md derives them from the paper's parameters."""
    p = params
    nr = p["n"] * p["r"]
    return {
        "alpha": p["Ki"] / (p["Ra"] * nr),
        "beta": p["Beq"] + (p["Bm"] + p["Ki"] * p["Kb"] / p["Ra"]) / nr**2,
        "Jr": p["Jm"] / nr**2,
    }


def reference_numpy(
    duration_s: float,
    params: dict,
    gain: np.ndarray,
    *,
    noise_std: float = NOISE_STD,
    seed: int = 0,
    initial_state=(0.0, 0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """The identification loop as a numpy user writes it. Returns u (T, 1) [V] and y (T, 4).

    Where two spellings are equally natural, the faster one is used (``math.sin`` over
    ``np.sin`` on a scalar, built-in ``min``/``max`` over ``np.clip``) so the speed-up quoted
    against this loop is not inflated.
    """
    M, l, m, g = params["M"], params["l"], params["m"], params["g"]
    J, Bp = params["J"], params["Bp"]
    d = derived(params)
    alpha, beta, Jr = d["alpha"], d["beta"], d["Jr"]
    a = M + m + Jr
    c = J + m * l**2

    def derivative(s: np.ndarray, v: float) -> np.ndarray:
        x, x_dot, theta, theta_dot = s
        sin, cos = math.sin(theta), math.cos(theta)
        f_cart = alpha * v - beta * x_dot + m * l * theta_dot**2 * sin
        f_pend = m * g * l * sin - Bp * theta_dot
        b = m * l * cos
        det = a * c - b * b
        x_acc = (c * f_cart - b * f_pend) / det
        theta_acc = (a * f_pend - b * f_cart) / det
        return np.array([x_dot, x_acc, theta_dot, theta_acc])

    def rk4(s: np.ndarray, v: float, h: float) -> np.ndarray:
        k1 = derivative(s, v)
        k2 = derivative(s + 0.5 * h * k1, v)
        k3 = derivative(s + 0.5 * h * k2, v)
        k4 = derivative(s + h * k3, v)
        return s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    n = int(duration_s / DT + 1e-9)
    h = DT / SUBSTEPS
    # Drawing all the noise up front is what a numpy user would do, and the cheapest way.
    w = np.random.default_rng(seed).normal(0.0, noise_std, n)
    u = np.empty((n, 1))
    y = np.empty((n, 4))
    s = np.array(initial_state, dtype=np.float64)
    for k in range(n):
        v = min(max(float(-gain @ s + w[k]), -MAX_VOLTAGE), MAX_VOLTAGE)
        u[k, 0] = v
        y[k] = s
        for _ in range(SUBSTEPS):
            s = rk4(s, v, h)
        # collect() cuts an episode at a fall; the check costs little but belongs to the loop.
        if not (abs(s[0]) <= X_LIMIT and abs(s[2]) <= THETA_LIMIT):
            return u[: k + 1], y[: k + 1]
    return u, y


def reference_python(
    duration_s: float,
    params: dict,
    gain: np.ndarray,
    *,
    noise_std: float = NOISE_STD,
    seed: int = 0,
    initial_state=(0.0, 0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """The same loop with plain floats and ``math`` only: about the fastest CPython gets.

    A 4-vector is too small for numpy to pay off (each array operation costs ~1 us of overhead),
    so this is the baseline an optimising Python user would end up with.
    """
    M, l, m, g = params["M"], params["l"], params["m"], params["g"]
    J, Bp = params["J"], params["Bp"]
    d = derived(params)
    alpha, beta, Jr = d["alpha"], d["beta"], d["Jr"]
    a = M + m + Jr
    c = J + m * l**2
    ml, mgl = m * l, m * g * l
    k0, k1g, k2g, k3g = (float(v) for v in gain)
    sin, cos = math.sin, math.cos

    def derivative(x_dot, theta, theta_dot, v):
        st = sin(theta)
        f_cart = alpha * v - beta * x_dot + ml * theta_dot * theta_dot * st
        f_pend = mgl * st - Bp * theta_dot
        b = ml * cos(theta)
        det = a * c - b * b
        return (c * f_cart - b * f_pend) / det, (a * f_pend - b * f_cart) / det

    n = int(duration_s / DT + 1e-9)
    h = DT / SUBSTEPS
    hh, h6 = 0.5 * h, h / 6.0
    w = np.random.default_rng(seed).normal(0.0, noise_std, n).tolist()
    us: list[float] = []
    ys: list[tuple[float, float, float, float]] = []
    x, xd, th, thd = (float(v) for v in initial_state)
    for k in range(n):
        v = min(max(-(k0 * x + k1g * xd + k2g * th + k3g * thd) + w[k], -MAX_VOLTAGE), MAX_VOLTAGE)
        us.append(v)
        ys.append((x, xd, th, thd))
        for _ in range(SUBSTEPS):
            # RK4 on [x, x_dot, theta, theta_dot]; the derivative of x is x_dot, of theta theta_dot.
            a1, b1 = derivative(xd, th, thd, v)
            xd2, thd2 = xd + hh * a1, thd + hh * b1
            a2, b2 = derivative(xd2, th + hh * thd, thd2, v)
            xd3, thd3 = xd + hh * a2, thd + hh * b2
            a3, b3 = derivative(xd3, th + hh * thd2, thd3, v)
            xd4, thd4 = xd + h * a3, thd + h * b3
            a4, b4 = derivative(xd4, th + h * thd3, thd4, v)
            x += h6 * (xd + 2.0 * xd2 + 2.0 * xd3 + xd4)
            th += h6 * (thd + 2.0 * thd2 + 2.0 * thd3 + thd4)
            xd += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            thd += h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        if not (abs(x) <= X_LIMIT and abs(th) <= THETA_LIMIT):
            break
    return np.array(us).reshape(-1, 1), np.array(ys)


def sanity_check(params: dict, gain: np.ndarray) -> dict:
    """Noise-free run from a tilted start: the references must retrace collect() sample by sample."""
    s0 = [0.0, 0.0, 0.02, 0.0]
    native = collect(10.0, noise_std=0.0, initial_state=s0)
    out = {}
    for name, ref in (("numpy", reference_numpy), ("python", reference_python)):
        u, y = ref(10.0, params, gain, noise_std=0.0, initial_state=s0)
        assert u.shape == native.u.shape and y.shape == native.y.shape, (name, u.shape, native.u.shape)
        out[name] = {
            "samples": len(u),
            "max_abs_state_diff": float(np.max(np.abs(y - native.y))),
            "max_abs_voltage_diff": float(np.max(np.abs(u - native.u))),
        }
    out["max_abs_state"] = float(np.max(np.abs(native.y)))
    return out
