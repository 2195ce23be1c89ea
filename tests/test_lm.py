"""``identify.least_squares`` (trainlm-faithful Levenberg-Marquardt) on the NIST StRD problems.

LRE = log relative error = -log10(|b - b_cert| / |b_cert|), the digits of agreement with the
certified values (capped at 15); "LRE" of a vector is its worst component. Every run below:
analytic Jacobian, ``max_iter=5000, min_grad=0`` (so every run ends on "mu_max"), other options at
their defaults. Measured (numpy 2.4, scipy 1.17; NIST certifies 11 significant digits, so ~11
is the ceiling); "scipy" is ``scipy.optimize.least_squares(method="lm", xtol=ftol=gtol=1e-15)``,
"FD" is ``jac=None`` (forward differences) with the Cholesky solver; RSS LRE is
Cholesky's, QR's is within 0.01:

    problem   cond(J)  start   cholesky    qr    scipy     FD | RSS LRE
    Misra1a   7.5e6    start1     9.45   11.13   11.16   7.39 | 10.45
                       start2    11.13   11.09   11.12   7.41 | 10.45
    Chwirut2  3.3e2    start1    10.78    9.62    8.86   8.71 | 11.21
                       start2     9.89   10.77    8.58   8.59 | 11.21
    Thurber   9.0e4    start1     7.60    8.63    7.78   7.24 | 11.23
                       start2     7.94    7.95    7.61   7.14 | 11.23
    MGH09     7.0e1    start1     7.28    7.67    7.62   7.92 | 11.61
                       start2     7.55    7.53    7.22   7.21 | 11.61
    Lanczos3  2.2e4    start1     7.72   10.56    8.22   5.89 | 10.56
                       start2    10.50   10.50    6.41   7.88 | 10.55
    Hahn1     1.5e9    start1    11.05    9.32    9.06  -0.29 | 10.59
                       start2    10.74   10.79    9.81   2.25 | 10.59
    Bennett5  3.0e8    start1    11.04   10.96   11.04   5.76 | 11.13
                       start2    10.48    8.19   11.04   6.20 | 11.14
    BoxBOD    1.7e2    start1    10.39    9.92   -2.20   8.47 | 10.42
                       start2     9.17    9.67    9.16   9.81 | 10.42
    Eckerle4  3.9e0    start1    10.52   10.52    9.70   9.64 | 10.73
                       start2    10.21   10.21   10.63   9.76 | 10.73
    Rat43     1.2e3    start1     9.98    8.72    7.48   7.49 | 11.38
                       start2     7.65   10.79    9.03   7.10 | 11.38
    DanWood   2.3e1    start1    11.19   11.19   11.19  10.02 | 11.68
                       start2    10.85   10.85    8.70   9.75 | 11.68
    Kirby2    1.3e7    start1     9.56   10.47    8.51   5.12 | 11.63
                       start2     9.73    8.13    9.31   4.94 | 11.63

(cond(J) at the certified parameters.) Both solvers converge on every problem from both NIST
starts. The last two or three digits are rounding noise, not solver quality: the iteration stops
when no step strictly lowers an SSE that is itself only known to ~1e-16 relative, which pins the
parameters to about sqrt(eps * m) standard errors. Re-running each case from the start scaled by
1 +- 1e-3 and with mu0 in {1e-4, ..., 1} (30 runs per problem and solver) gives minima of
Misra1a 9.4, Chwirut2 8.6, Thurber 7.5, MGH09 7.0, Lanczos3 6.3, Hahn1 9.0 (chol) / 7.7 (qr),
Bennett5 8.2, BoxBOD 8.5, Eckerle4 9.2, Rat43 7.7 (chol) / 8.0 (qr), DanWood 8.7, Kirby2 8.0 --
and in those sweeps QR is at least as accurate as Cholesky in only 30-73 % of the runs (Eckerle4
93 %, nearly all exact ties), the ill-conditioned problems included (Hahn1 30 %, Bennett5 40 %,
Thurber 50 %, Lanczos3 47 %, Kirby2 53 %, MGH09 63 %). Both solvers drive mu to similar minima
(within two decades; 1e-20 for both on Thurber and MGH09). So the docstring's "QR keeps more digits on ill-conditioned problems" is not visible on NIST StRD in
double precision; thresholds below sit about half a digit under the smaller of the measured value
and the sweep minimum. The FD column was measured with the forward step sqrt(eps) * max(|b|, 1), which is ~1.5e-8
absolute: 12 % of Hahn1's b7 = -1.2e-7, so that Jacobian column was meaningless (LRE -0.3). The
step is now MINPACK's, sqrt(eps) * |b|; with it FD reaches, start1/start2: Hahn1 6.6/6.2,
Kirby2 7.7/7.5, Misra1a 8.6/8.5, Thurber 7.4/7.9, Lanczos3 4.6/6.0, Bennett5 5.6/5.0.
(Off the NIST starts: Hahn1 from start1 * 1.001 with mu0=1 stalls at SSE 42 beside a pole of the
rational model, both solvers; Eckerle4 can land on the equivalent (-b1, -b2, b3) optimum.)
"""

import functools

import numpy as np
import pytest
from nist_problems import (  # noqa: F401  (the problems, their certified values and cached runs)
    DATA,
    MODELS,
    MU_FLOOR,
    PARAM_LRE,
    PROBLEMS,
    RSS_LRE,
    SOLVERS,
    STARTS,
    Problem,
    check_history,
    lre,
    normalised_formula,
    problem,
    run,
)

from servo_pendulum.identify import least_squares

# --- the test problems themselves ------------------------------------------------------------


@pytest.mark.parametrize("name", PROBLEMS)
def test_model_matches_nist_formula_and_certified_rss(name):
    p = problem(name)
    assert normalised_formula(p.data["model"]) == normalised_formula(p.formula)
    assert p.data["n_params"] == len(p.cert) == len(p.start("start1")) == len(p.start("start2"))
    r = p.fun(p.cert)
    assert lre(r @ r, p.rss) >= 9.5


@pytest.mark.parametrize("name", PROBLEMS)
def test_analytic_jacobian_matches_central_differences(name):
    p = problem(name)
    for b in (p.start("start2"), p.cert):
        jac = p.jac(b)
        num = np.empty_like(jac)
        for i in range(len(b)):
            h = 1e-6 * abs(b[i])
            e = np.zeros_like(b)
            e[i] = h
            num[:, i] = (p.fun(b + e) - p.fun(b - e)) / (2 * h)
        scale = np.abs(jac).max(axis=0)
        assert np.max(np.abs(jac - num) / scale) < 1e-6


# --- 1. accuracy against the certified values ------------------------------------------------


@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("name", PROBLEMS)
def test_reaches_certified_values(name, solver, start):
    p = problem(name)
    res = run(name, start, solver)
    assert res.stop_reason == "mu_max"
    assert res.message == "Maximum MU reached."
    assert lre(res.x, p.cert) >= PARAM_LRE[name][SOLVERS.index(solver)]
    assert lre(2 * res.cost, p.rss) >= RSS_LRE
    # cost and mse are the documented functions of the residuals at the returned x.
    r = p.fun(res.x)
    assert res.cost == pytest.approx(0.5 * (r @ r), rel=1e-12)
    assert res.mse == pytest.approx((r @ r) / len(r), rel=1e-12)
    check_history(res)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("name", PROBLEMS)
def test_gradient_record_is_two_norm_of_jtr_over_m(name, solver):
    p = problem(name)
    res = run(name, "start2", solver)
    b0 = p.start("start2")
    r, jac = p.fun(b0), p.jac(b0)
    assert res.history["gradient"][0] == pytest.approx(2 * np.linalg.norm(jac.T @ r) / len(r), rel=1e-8)
    assert res.history["perf"][0] == pytest.approx((r @ r) / len(r), rel=1e-12)


def test_mu_floor_is_reached_and_respected():
    # Thurber and MGH09 drive mu down to the 1e-20 floor (and check_history verifies the max()).
    mus = np.concatenate([run(n, s, v).history["mu"] for n in ("Thurber", "MGH09") for s in STARTS for v in SOLVERS])
    assert mus.min() == MU_FLOOR
    assert np.sum(mus == MU_FLOOR) > 4


# --- 2. QR versus Cholesky on the ill-conditioned problems -----------------------------------

# The documented QR advantage does not show on these problems: which solver keeps more digits is
# a coin flip (QR ahead by about a digit on Thurber, Lanczos3, Kirby2 from start1, behind by 1.3-2.3
# on Hahn1 start1, Bennett5 start2, Kirby2 start2, Rat43 start1; ties elsewhere). The last two or
# three digits are rounding noise: LM stops when no step lowers an SSE known to about 1e-16. So
# no ordering between the solvers is asserted; both must reach 8 digits on the hardest problems.


@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("name", ["Hahn1", "Bennett5"])
def test_ill_conditioned_problems_reach_8_digits_with_both_solvers(name, start):
    # cond(J) is 1.5e9 (Hahn1) and 3e8 (Bennett5); QR measures 9.3/10.8 and 11.0/8.2 digits,
    # Cholesky 11.1/10.7 and 11.0/10.5: the normal equations lose nothing that shows here.
    cert = problem(name).cert
    for solver in SOLVERS:
        assert lre(run(name, start, solver).x, cert) >= 8.0


# --- 3. against scipy's MINPACK LM -------------------------------------------------------------


@functools.cache
def scipy_run(name, start):
    optimize = pytest.importorskip("scipy.optimize", reason="scipy (test extra) gives the MINPACK reference")
    p = problem(name)
    return optimize.least_squares(
        p.fun, p.start(start), jac=p.jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=10000
    )


@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("name", PROBLEMS)
def test_matches_or_beats_scipy_lm(name, solver, start):
    ref = scipy_run(name, start)
    ours = run(name, start, solver)
    # Never a worse sum of squares (measured: at most 2e-16 above, BoxBOD start1 88 % below,
    # where MINPACK stops far from the optimum).
    assert 2 * ours.cost <= 2 * ref.cost * (1 + 1e-10)
    cert = problem(name).cert
    if lre(ref.x, cert) >= 6:
        assert lre(ours.x, ref.x) >= 6.0  # measured >= 6.41 (Lanczos3 start2, scipy's own 6.41)
        assert 2 * ours.cost == pytest.approx(2 * ref.cost, rel=1e-10)


def test_scipy_reference_mostly_reaches_certified_values():
    # Guards the parameter comparison above against being vacuous. Measured: 23 of 24, all but
    # BoxBOD start1.
    reached = [(n, s) for n in PROBLEMS for s in STARTS if lre(scipy_run(n, s).x, problem(n).cert) >= 6]
    assert len(reached) >= 20


# --- 4. finite-difference Jacobian -----------------------------------------------------------


@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("name", ["Misra1a", "DanWood", "Chwirut2"])
def test_finite_difference_jacobian_solves_easier_problems(name, solver, start):
    p = problem(name)
    calls = []

    def fun(b):
        calls.append(1)
        return p.fun(b)

    res = least_squares(fun, p.start(start), None, max_iter=5000, min_grad=0.0, solver=solver)
    # Measured 7.4 (Misra1a), 8.6-9.1 (Chwirut2), 9.2-10.0 (DanWood).
    assert lre(res.x, p.cert) >= 6.5
    assert lre(2 * res.cost, p.rss) >= RSS_LRE
    # Forward differences cost n extra residual evaluations per linearisation (one at x0 and
    # one per accepted step; every epoch but the last, failed one was accepted).
    assert len(calls) >= len(p.cert) * res.n_iter
    check_history(res)


# --- 5. API behaviour ------------------------------------------------------------------------


def rosen(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def rosen_jac(x):
    return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


@pytest.mark.parametrize("jac", [rosen_jac, None], ids=["analytic", "fd"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_rosenbrock_residuals_reach_one_one(solver, jac):
    res = least_squares(rosen, [-1.2, 1.0], jac, solver=solver)
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-7)
    assert res.cost < 1e-14
    assert res.stop_reason == "min_grad"
    assert res.message == "Minimum gradient reached."
    assert res.history["gradient"][-1] < 1e-7 <= res.history["gradient"][-2]
    check_history(res)


def test_mu_schedule_with_non_default_factors():
    res = least_squares(rosen, [-1.2, 1.0], rosen_jac, mu=0.01, mu_dec=0.5, mu_inc=3.0)
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-6)
    check_history(res, mu0=0.01, mu_dec=0.5, mu_inc=3.0)
    # Some steps were rejected first (mu rose overall at least once), so the j > 0 branch ran.
    assert np.any(np.diff(res.history["mu"]) > 0)


def test_mu_schedule_default_factors_are_powers_of_ten():
    res = least_squares(rosen, [-1.2, 1.0], rosen_jac)
    ratios = np.log10(res.history["mu"][1:] / res.history["mu"][:-1])
    np.testing.assert_allclose(ratios, np.round(ratios), atol=1e-9)
    assert np.all(np.round(ratios) >= -1)
    assert np.any(ratios > 0) and np.any(np.round(ratios) == -1)
    assert np.all(np.diff(res.history["perf"]) < 0)  # every epoch accepted (stopped on min_grad)


class ResidualFailure(Exception):
    pass


@pytest.mark.parametrize("fail_at", [1, 4])  # at x0, and at a trial point mid-run
def test_exception_in_fun_propagates(fail_at):
    calls = []

    def fun(x):
        calls.append(1)
        if len(calls) == fail_at:
            raise ResidualFailure("boom")
        return rosen(x)

    with pytest.raises(ResidualFailure, match="boom"):
        least_squares(fun, [-1.2, 1.0], rosen_jac)
    assert len(calls) == fail_at


@pytest.mark.parametrize("fail_at", [1, 3])
def test_exception_in_jac_propagates(fail_at):
    calls = []

    def jac(x):
        calls.append(1)
        if len(calls) == fail_at:
            raise ResidualFailure("jac boom")
        return rosen_jac(x)

    with pytest.raises(ResidualFailure, match="jac boom"):
        least_squares(rosen, [-1.2, 1.0], jac, solver="qr")
    assert len(calls) == fail_at


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("solver", SOLVERS)
def test_non_finite_residuals_at_trial_points_are_rejected_steps(solver, bad):
    # Unconstrained optimum (3, 1) lies outside the region x0 <= 2 where residuals are finite.
    outside = []

    def fun(x):
        if x[0] > 2.0:
            outside.append(x.copy())
            return np.array([bad, bad])
        return np.array([x[0] - 3.0, x[1] - 1.0])

    res = least_squares(fun, [0.0, 0.0], lambda x: np.eye(2), solver=solver)
    assert outside, "the test must actually try points outside the region"
    assert np.all(np.isfinite(res.x)) and np.isfinite(res.cost) and np.isfinite(res.mse)
    assert 1.9 < res.x[0] <= 2.0  # pushed up to the boundary, never past it
    # J = I makes every LM step a common fraction of (3 - x0, 1 - x1), so x1 = x0 / 3 throughout.
    assert res.x[1] == pytest.approx(res.x[0] / 3, rel=1e-9)
    assert res.stop_reason == "mu_max"
    check_history(res)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_residuals_at_x0_raise(bad):
    with pytest.raises(ValueError):
        least_squares(lambda x: np.array([x[0] - 1.0, bad]), [0.0], lambda x: np.array([[1.0], [0.0]]))


def test_non_finite_x0_raises():
    with pytest.raises(ValueError):
        least_squares(rosen, [np.nan, 1.0], rosen_jac)


@pytest.mark.parametrize("x0", [[[-1.2, 1.0]], [], 1.0, np.zeros((2, 1))], ids=["2d", "empty", "scalar", "column"])
def test_wrong_x0_shape_raises(x0):
    with pytest.raises(ValueError):
        least_squares(rosen, x0, rosen_jac)


def test_jacobian_shape_mismatch_raises():
    with pytest.raises(ValueError):
        least_squares(rosen, [-1.2, 1.0], lambda x: rosen_jac(x).T[:, :1])


def test_max_iter_gives_epochs_stop():
    res = least_squares(rosen, [-1.2, 1.0], rosen_jac, max_iter=3, min_grad=0.0)
    assert res.stop_reason == "epochs"
    assert res.message == "Maximum epoch reached."
    assert res.n_iter == 3
    assert all(len(v) == 4 for v in res.history.values())
    check_history(res)
    assert res.cost > 1e-3  # three epochs are nowhere near the optimum


def test_goal_met_at_x0():
    x0 = np.array([-1.2, 1.0])
    mse0 = np.mean(rosen(x0) ** 2)
    res = least_squares(rosen, x0, rosen_jac, goal=mse0 * (1 + 1e-12))  # goal is "MSE <= goal"
    assert res.stop_reason == "goal"
    assert res.message == "Performance goal met."
    assert res.n_iter == 0
    np.testing.assert_array_equal(res.x, x0)
    assert res.mse == pytest.approx(mse0, rel=1e-15)
    assert all(len(v) == 1 for v in res.history.values())


def test_goal_reached_during_run():
    res = least_squares(rosen, [-1.2, 1.0], rosen_jac, goal=1e-6)
    assert res.stop_reason == "goal"
    assert res.mse <= 1e-6 < res.history["perf"][-2]


@pytest.mark.parametrize(
    ("options", "reason"),
    [
        (dict(max_iter=0, goal=1e6, min_grad=1e30), "goal"),  # goal before max_iter
        (dict(max_iter=0, min_grad=1e30, mu=1e11), "epochs"),  # max_iter before min_grad
        (dict(min_grad=1e30, mu=1e11), "min_grad"),  # min_grad before mu_max
        (dict(mu=1e11), "mu_max"),
    ],
)
def test_stop_checks_in_trainlm_order(options, reason):
    res = least_squares(rosen, [-1.2, 1.0], rosen_jac, **options)
    assert res.stop_reason == reason
    assert res.n_iter == 0


@pytest.mark.parametrize("solver", ["nope", "QR", ""])
def test_unknown_solver_raises(solver):
    with pytest.raises(ValueError):
        least_squares(rosen, [-1.2, 1.0], rosen_jac, solver=solver)


@pytest.mark.parametrize(
    "options",
    [dict(max_iter=-1), dict(max_iter=2.5), dict(mu=0.0), dict(mu_dec=1.0), dict(mu_inc=1.0), dict(min_grad=-1.0)],
)
def test_invalid_options_raise(options):
    with pytest.raises(ValueError):
        least_squares(rosen, [-1.2, 1.0], rosen_jac, **options)
