"""The NIST StRD nonlinear-regression problems the LM tests run: the models and their
Jacobians (written from the NIST formulas), the certified values (tests/data/nist), and cached
runs of least_squares on them."""

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from servo_pendulum.identify import LeastSquaresResult, least_squares

DATA = Path(__file__).parent / "data" / "nist"
SOLVERS = ("cholesky", "qr")
STARTS = ("start1", "start2")
MU_FLOOR = 1e-20  # trainlm floors mu at this after a successful step


# --- NIST models: f(x, b) and df/db, written from the NIST formulas -------------------------


def _exp_rise(x, b):  # Misra1a, BoxBOD: b1*(1-exp(-b2*x))
    e = np.exp(-b[1] * x)
    return b[0] * (1 - e), np.column_stack([1 - e, b[0] * x * e])


def _chwirut2(x, b):  # exp(-b1*x)/(b2+b3*x)
    d = b[1] + b[2] * x
    f = np.exp(-b[0] * x) / d
    return f, np.column_stack([-x * f, -f / d, -x * f / d])


def _rational(num_deg, den_deg):
    """(b1 + b2 x + ... ) / (1 + b_{num+2} x + ...): Thurber, Hahn1 (3/3), Kirby2 (2/2)."""

    def model(x, b):
        nn = num_deg + 1
        num = sum(b[k] * x**k for k in range(nn))
        den = 1 + sum(b[nn + k - 1] * x**k for k in range(1, den_deg + 1))
        f = num / den
        cols = [x**k / den for k in range(nn)] + [-f * x**k / den for k in range(1, den_deg + 1)]
        return f, np.column_stack(cols)

    return model


def _mgh09(x, b):  # b1*(x**2+x*b2) / (x**2+x*b3+b4)
    num = x**2 + x * b[1]
    den = x**2 + x * b[2] + b[3]
    f = b[0] * num / den
    return f, np.column_stack([num / den, b[0] * x / den, -f * x / den, -f / den])


def _lanczos3(x, b):  # b1*exp(-b2*x) + b3*exp(-b4*x) + b5*exp(-b6*x)
    f, cols = 0.0, []
    for k in range(3):
        e = np.exp(-b[2 * k + 1] * x)
        f = f + b[2 * k] * e
        cols += [e, -b[2 * k] * x * e]
    return f, np.column_stack(cols)


def _bennett5(x, b):  # b1 * (b2+x)**(-1/b3)
    base = b[1] + x
    p = base ** (-1 / b[2])
    f = b[0] * p
    return f, np.column_stack([p, -f / (b[2] * base), f * np.log(base) / b[2] ** 2])


def _eckerle4(x, b):  # (b1/b2) * exp(-0.5*((x-b3)/b2)**2)
    u = (x - b[2]) / b[1]
    f = b[0] / b[1] * np.exp(-0.5 * u**2)
    return f, np.column_stack([f / b[0], f * (u**2 - 1) / b[1], f * u / b[1]])


def _rat43(x, b):  # b1 / ((1+exp(b2-b3*x))**(1/b4))
    ex = np.exp(b[1] - b[2] * x)
    w = 1 + ex
    p = w ** (-1 / b[3])
    f = b[0] * p
    df_dw = -f / (b[3] * w)
    return f, np.column_stack([p, df_dw * ex, -df_dw * x * ex, f * np.log(w) / b[3] ** 2])


def _danwood(x, b):  # b1*x**b2
    p = x ** b[1]
    return b[0] * p, np.column_stack([p, b[0] * p * np.log(x)])


MODELS = {
    "Misra1a": ("y = b1*(1-exp(-b2*x))", _exp_rise),
    "Chwirut2": ("y = exp(-b1*x)/(b2+b3*x)", _chwirut2),
    "Thurber": ("y = (b1 + b2*x + b3*x**2 + b4*x**3) / (1 + b5*x + b6*x**2 + b7*x**3)", _rational(3, 3)),
    "MGH09": ("y = b1*(x**2+x*b2) / (x**2+x*b3+b4)", _mgh09),
    "Lanczos3": ("y = b1*exp(-b2*x) + b3*exp(-b4*x) + b5*exp(-b6*x)", _lanczos3),
    "Hahn1": ("y = (b1+b2*x+b3*x**2+b4*x**3) / (1+b5*x+b6*x**2+b7*x**3)", _rational(3, 3)),
    "Bennett5": ("y = b1 * (b2+x)**(-1/b3)", _bennett5),
    "BoxBOD": ("y = b1*(1-exp(-b2*x))", _exp_rise),
    "Eckerle4": ("y = (b1/b2) * exp(-0.5*((x-b3)/b2)**2)", _eckerle4),
    "Rat43": ("y = b1 / ((1+exp(b2-b3*x))**(1/b4))", _rat43),
    "DanWood": ("y = b1*x**b2", _danwood),
    "Kirby2": ("y = (b1 + b2*x + b3*x**2) / (1 + b4*x + b5*x**2)", _rational(2, 2)),
}
PROBLEMS = list(MODELS)

# Minimum parameter LRE from both NIST starts, per solver: (cholesky, qr). See the table above.
PARAM_LRE = {
    "Misra1a": (8.5, 9.0),
    "Chwirut2": (8.0, 8.0),
    "Thurber": (7.0, 7.0),
    "MGH09": (6.5, 6.5),
    "Lanczos3": (6.0, 6.0),
    "Hahn1": (8.5, 8.0),
    "Bennett5": (8.0, 8.0),
    "BoxBOD": (8.0, 8.5),
    "Eckerle4": (8.5, 8.5),
    "Rat43": (7.0, 7.5),
    "DanWood": (8.0, 8.0),
    "Kirby2": (7.5, 7.5),
}
RSS_LRE = 9.5  # measured >= 10.42 everywhere (the certified RSS has 11 digits)


def normalised_formula(s):
    return s.replace(" ", "").replace("y=", "")


class Problem:
    def __init__(self, name):
        d = json.loads((DATA / f"{name}.json").read_text())
        self.name = name
        self.data = d
        self.x = np.asarray(d["x"], dtype=float)
        self.y = np.asarray(d["y"], dtype=float)
        self.cert = np.asarray(d["certified_params"], dtype=float)
        self.rss = float(d["certified_residual_sum_of_squares"])
        self.formula, self.model = MODELS[name]

    def start(self, which):
        return np.asarray(self.data[which], dtype=float)

    # r = y - f(x, b); J = dr/db = -df/db. Overflow at wild trial points is expected (the
    # optimiser rejects non-finite residuals), so silence numpy's warnings here.
    def fun(self, b):
        with np.errstate(all="ignore"):
            return self.y - self.model(self.x, b)[0]

    def jac(self, b):
        with np.errstate(all="ignore"):
            return -self.model(self.x, b)[1]


@functools.cache
def problem(name) -> Problem:
    return Problem(name)


@functools.cache
def run(name, start, solver) -> LeastSquaresResult:
    p = problem(name)
    return least_squares(p.fun, p.start(start), p.jac, max_iter=5000, min_grad=0.0, solver=solver)


def lre(value, certified):
    value, certified = np.asarray(value, dtype=float), np.asarray(certified, dtype=float)
    with np.errstate(divide="ignore"):
        digits = -np.log10(np.abs(value - certified) / np.abs(certified))
    return float(np.min(np.minimum(digits, 15.0)))


def check_history(res: LeastSquaresResult, mu0=1e-3, mu_dec=0.1, mu_inc=10.0, mu_max=1e10):
    """The record obeys trainlm's rules: MSE never rises, mu moves only as the schedule allows."""
    h = res.history
    n = res.n_iter + 1
    assert set(h) == {"epoch", "perf", "mu", "gradient"}
    assert all(len(v) == n for v in h.values())
    np.testing.assert_array_equal(h["epoch"], np.arange(n))
    perf, mu = h["perf"], h["mu"]
    assert np.all(np.isfinite(perf))
    assert mu[0] == mu0
    assert perf[-1] == pytest.approx(res.mse, rel=1e-12, abs=0)
    for k in range(n - 1):
        if perf[k + 1] < perf[k]:
            # Accepted after j >= 0 rejections: mu_k * inc^j * dec, floored.
            j = round(math.log(mu[k + 1] / (mu[k] * mu_dec)) / math.log(mu_inc))
            assert j >= 0
            assert mu[k + 1] == pytest.approx(max(mu[k] * mu_inc**j * mu_dec, MU_FLOOR), rel=1e-9)
        else:
            # No step lowered the MSE: mu went past mu_max, and that stops training.
            assert perf[k + 1] == perf[k]
            assert k == n - 2 and res.stop_reason == "mu_max"
            assert mu[k + 1] > mu_max
            j = round(math.log(mu[k + 1] / mu[k]) / math.log(mu_inc))
            assert j >= 1 and mu[k + 1] == pytest.approx(mu[k] * mu_inc**j, rel=1e-9)
