//! trainlm's documented behaviour, on small problems with known answers.
use nalgebra::{DMatrix, DVector};
use servo_lm::{
    train, ClosureProblem, EpochRecord, LeastSquaresProblem, Observer, Options, Solver, StopReason, MAX_MU_INCREASES,
    MU_FLOOR,
};

/// Misra1a (NIST StRD, lower difficulty): y = b1 (1 - exp(-b2 x)).
const MISRA_X: [f64; 14] =
    [77.6, 114.9, 141.1, 190.8, 239.9, 289.0, 332.8, 378.4, 434.8, 477.3, 536.8, 593.1, 689.1, 760.0];
const MISRA_Y: [f64; 14] =
    [10.07, 14.73, 17.94, 23.93, 29.61, 35.18, 40.02, 44.82, 50.76, 55.05, 61.01, 66.40, 75.47, 81.78];
const MISRA_CERTIFIED: [f64; 2] = [2.3894212918e+02, 5.5015643181e-04];

fn misra<'a>() -> ClosureProblem<'a, ()> {
    ClosureProblem::new(2, 14, |b: &DVector<f64>| {
        Ok(DVector::from_fn(14, |i, _| MISRA_Y[i] - b[0] * (1.0 - (-b[1] * MISRA_X[i]).exp())))
    })
    .with_jacobian(|b: &DVector<f64>| {
        Ok(DMatrix::from_fn(14, 2, |i, j| {
            let ex = (-b[1] * MISRA_X[i]).exp();
            if j == 0 {
                -(1.0 - ex)
            } else {
                -b[0] * MISRA_X[i] * ex
            }
        }))
    })
}

#[test]
fn misra1a_reaches_the_certified_values_with_both_solvers() {
    for solver in [Solver::Cholesky, Solver::Qr] {
        let opts = Options { solver, min_grad: 0.0, epochs: 2000, ..Options::default() };
        let t = train(&mut misra(), DVector::from_vec(vec![500.0, 1e-4]), &opts, &mut ()).unwrap();
        for (got, want) in t.x.iter().zip(MISRA_CERTIFIED) {
            assert!(((got - want) / want).abs() < 1e-6, "{solver:?}: {} vs {want} ({})", got, t.stop_reason);
        }
    }
}

#[test]
fn defaults_are_the_toolbox_defaults() {
    let o = Options::default();
    assert_eq!((o.epochs, o.goal, o.max_fail, o.min_grad), (1000, 0.0, 6, 1e-7));
    assert_eq!((o.mu, o.mu_dec, o.mu_inc, o.mu_max), (1e-3, 0.1, 10.0, 1e10));
    assert!(Options { mu_dec: 1.5, ..o }.validate().is_err());
    assert!(Options { mu: 0.0, ..o }.validate().is_err());
}

#[test]
fn training_mse_never_increases_and_mu_follows_the_schedule() {
    let opts = Options { epochs: 50, min_grad: 0.0, ..Options::default() };
    let t = train(&mut misra(), DVector::from_vec(vec![500.0, 1e-4]), &opts, &mut ()).unwrap();
    for w in t.history.windows(2) {
        let (a, b): (&EpochRecord, &EpochRecord) = (&w[0], &w[1]);
        assert!(b.perf <= a.perf);
        if b.perf < a.perf {
            // An accepted step leaves mu = max(mu_trial * mu_dec, 1e-20) for some mu_trial = mu * 10^k.
            let k = (b.mu / a.mu / 0.1).log10();
            assert!((k - k.round()).abs() < 1e-9 && k.round() >= 0.0, "mu {} -> {}", a.mu, b.mu);
        }
    }
}

#[test]
fn stop_checks_come_in_the_toolbox_order() {
    // goal before epochs: a met goal at epoch 0 wins even with epochs = 0.
    let t = train(
        &mut misra(),
        DVector::from_vec(vec![500.0, 1e-4]),
        &Options { goal: 1e9, epochs: 0, ..Options::default() },
        &mut (),
    )
    .unwrap();
    assert_eq!(t.stop_reason, StopReason::Goal);
    let t = train(
        &mut misra(),
        DVector::from_vec(vec![500.0, 1e-4]),
        &Options { epochs: 3, ..Options::default() },
        &mut (),
    )
    .unwrap();
    assert_eq!((t.stop_reason, t.history.len()), (StopReason::MaxEpochs, 4));
    let t = train(
        &mut misra(),
        DVector::from_vec(vec![500.0, 1e-4]),
        &Options { min_grad: 1e12, ..Options::default() },
        &mut (),
    )
    .unwrap();
    assert_eq!(t.stop_reason, StopReason::MinGrad);
    // At the optimum no step lowers the MSE: mu climbs past mu_max.
    let t = train(
        &mut misra(),
        DVector::from_vec(MISRA_CERTIFIED.to_vec()),
        &Options { min_grad: 0.0, mu_max: 1e-1, ..Options::default() },
        &mut (),
    )
    .unwrap();
    assert_eq!(t.stop_reason, StopReason::MaxMu);
    let mut calls = 0;
    let mut stop_at_two = |r: &EpochRecord| {
        calls += 1;
        r.epoch < 2
    };
    let t = train(&mut misra(), DVector::from_vec(vec![500.0, 1e-4]), &Options::default(), &mut stop_at_two).unwrap();
    assert_eq!((t.stop_reason, calls), (StopReason::Interrupted, 3));
}

/// A problem whose validation error is scripted, to test early stopping exactly.
struct Scripted {
    inner: ClosureProblem<'static, ()>,
    vperfs: Vec<f64>,
    calls: usize,
}

impl LeastSquaresProblem for Scripted {
    type Error = ();
    fn n_params(&self) -> usize {
        2
    }
    fn n_errors(&self) -> usize {
        14
    }
    fn block(&mut self, x: &DVector<f64>, b: usize, e: &mut DVector<f64>, j: &mut DMatrix<f64>) -> Result<(), ()> {
        self.inner.block(x, b, e, j)
    }
    fn sse(&mut self, x: &DVector<f64>) -> Result<f64, ()> {
        self.inner.sse(x)
    }
    fn validation_mse(&mut self, _x: &DVector<f64>) -> Result<Option<f64>, ()> {
        let v = self.vperfs[self.calls.min(self.vperfs.len() - 1)];
        self.calls += 1;
        Ok(Some(v))
    }
}

#[test]
fn validation_failures_count_only_worse_values_and_best_weights_come_back() {
    // Epoch:            0    1    2 (best) 3    4 (equal) 5    6    7    8    9
    let vperfs = vec![5.0, 4.0, 3.0, 3.5, 3.0, 3.2, 3.3, 3.4, 3.6, 3.7, 3.8];
    let mut p = Scripted { inner: misra(), vperfs, calls: 0 };
    let t =
        train(&mut p, DVector::from_vec(vec![500.0, 1e-4]), &Options { min_grad: 0.0, ..Options::default() }, &mut ())
            .unwrap();
    assert_eq!(t.stop_reason, StopReason::Validation);
    assert_eq!(t.best_epoch, 2);
    assert_eq!(t.best_vperf, 3.0);
    let fails: Vec<usize> = t.history.iter().map(|r| r.val_fail).collect();
    assert_eq!(fails, vec![0, 0, 0, 1, 1, 2, 3, 4, 5, 6]);
    assert_eq!(t.history.len(), 10);
    assert_ne!(t.x, t.last_x, "the best weights, not the last, are returned");
}

#[test]
fn non_finite_trials_are_rejected_steps_not_crashes() {
    // Residuals blow up to NaN for b0 > 300: the first big steps toward 500 get rejected.
    let mut p = ClosureProblem::new(2, 14, |b: &DVector<f64>| {
        if b[0] > 300.0 {
            return Ok::<_, ()>(DVector::from_element(14, f64::NAN));
        }
        Ok(DVector::from_fn(14, |i, _| MISRA_Y[i] - b[0] * (1.0 - (-b[1] * MISRA_X[i]).exp())))
    });
    let t =
        train(&mut p, DVector::from_vec(vec![200.0, 1e-4]), &Options { min_grad: 0.0, ..Options::default() }, &mut ())
            .unwrap();
    assert!(t.best_perf.is_finite());
    assert!(t.x[0] <= 300.0);
}

#[test]
fn callback_errors_propagate() {
    let mut n = 0;
    let mut p = ClosureProblem::new(1, 1, move |x: &DVector<f64>| {
        n += 1;
        if n > 3 {
            Err("boom")
        } else {
            Ok(DVector::from_element(1, x[0] - 1.0))
        }
    });
    let err = train(&mut p, DVector::from_element(1, 5.0), &Options::default(), &mut ()).unwrap_err();
    assert_eq!(err.to_string(), "boom");
}

#[test]
fn finite_difference_jacobian_agrees_with_the_analytic_one() {
    let x = DVector::from_vec(vec![240.0, 5.5e-4]);
    let (mut e1, mut j1, mut e2, mut j2) =
        (DVector::zeros(0), DMatrix::zeros(0, 0), DVector::zeros(0), DMatrix::zeros(0, 0));
    misra().block(&x, 0, &mut e1, &mut j1).unwrap();
    let mut fd = ClosureProblem::new(2, 14, |b: &DVector<f64>| {
        Ok::<_, ()>(DVector::from_fn(14, |i, _| MISRA_Y[i] - b[0] * (1.0 - (-b[1] * MISRA_X[i]).exp())))
    });
    fd.block(&x, 0, &mut e2, &mut j2).unwrap();
    assert_eq!(e1, e2);
    for (a, b) in j1.iter().zip(j2.iter()) {
        assert!((a - b).abs() < 1e-5 * a.abs().max(1.0), "{a} vs {b}");
    }
}

/// Residuals that no step can lower (a zero Jacobian): every trial is rejected, so each epoch
/// runs the inner loop until mu passes mu_max. `calls` counts the evaluations.
fn flat<'a>(calls: &'a std::cell::Cell<usize>, sleep_ms: u64) -> ClosureProblem<'a, ()> {
    ClosureProblem::new(1, 2, move |_: &DVector<f64>| {
        calls.set(calls.get() + 1);
        std::thread::sleep(std::time::Duration::from_millis(sleep_ms));
        Ok(DVector::from_element(2, 1.0))
    })
    .with_jacobian(|_: &DVector<f64>| Ok(DMatrix::zeros(2, 1)))
}

#[test]
fn options_whose_inner_loop_could_not_end_are_refused() {
    let o = Options::default();
    let field = |o: Options| o.validate().unwrap_err().field();
    assert_eq!(field(Options { mu_max: f64::INFINITY, ..o }), "mu_max");
    assert_eq!(field(Options { mu_max: f64::NAN, ..o }), "mu_max");
    assert_eq!(field(Options { mu: 1e-310, ..o }), "mu", "a subnormal mu times mu_inc can round back to mu");
    assert_eq!(field(Options { mu_inc: f64::INFINITY, ..o }), "mu_inc");
    assert_eq!(field(Options { mu_inc: 1.0, ..o }), "mu_inc");
    assert_eq!(field(Options { mu_dec: 1.0, ..o }), "mu_dec");
    // 1 + 1e-15 would need ~6e16 increases from the floor 1e-20 to 1e10.
    let err = Options { mu_inc: 1.0 + 1e-15, ..o }.validate().unwrap_err();
    assert_eq!(err.field(), "mu_inc");
    let least = (30.0 * 10f64.ln() / MAX_MU_INCREASES).exp();
    assert!(err.to_string().contains(&format!("{least:.6}")), "{err}");
    assert!(Options { mu_inc: least * 1.0001, ..o }.validate().is_ok());
    assert!(Options { mu_inc: least / 1.0001, ..o }.validate().is_err());
    // A huge mu_max is fine with a large enough mu_inc (no overflow in the check).
    assert!(Options { mu_max: 1e300, ..o }.validate().is_ok());
}

#[test]
fn the_inner_loop_takes_at_most_the_bounded_number_of_trials() {
    let calls = std::cell::Cell::new(0);
    let least = (30.0 * 10f64.ln() / MAX_MU_INCREASES).exp() * 1.0001;
    let opts = Options { epochs: 5, min_grad: 0.0, mu: MU_FLOOR, mu_inc: least, ..Options::default() };
    let t = train(&mut flat(&calls, 0), DVector::from_element(1, 0.0), &opts, &mut ()).unwrap();
    // One evaluation to linearise, then one per trial from the floor past mu_max, in one epoch.
    assert_eq!(t.stop_reason, StopReason::MaxMu);
    assert_eq!(t.history.len(), 2);
    let trials = calls.get() - 1;
    assert!(trials as f64 <= MAX_MU_INCREASES + 1.0 && trials > 9_000, "{trials} trials");
}

/// Counts the retries and stops at the `stop_at`-th.
struct StopAtRetry {
    mus: Vec<f64>,
    stop_at: usize,
}

impl Observer for StopAtRetry {
    fn epoch(&mut self, _: &EpochRecord) -> bool {
        true
    }
    fn retry(&mut self, mu: f64) -> bool {
        self.mus.push(mu);
        self.mus.len() < self.stop_at
    }
}

#[test]
fn the_observer_can_stop_an_epoch_between_its_trials() {
    let calls = std::cell::Cell::new(0);
    let opts = Options { min_grad: 0.0, ..Options::default() };
    let mut observer = StopAtRetry { mus: Vec::new(), stop_at: 5 };
    let t = train(&mut flat(&calls, 0), DVector::from_element(1, 0.0), &opts, &mut observer).unwrap();
    assert_eq!(t.stop_reason, StopReason::Interrupted);
    assert_eq!(t.history.len(), 1, "the interrupted epoch is not recorded");
    let want = [1e-2, 1e-1, 1.0, 10.0, 100.0];
    assert_eq!(observer.mus.len(), want.len());
    for (got, want) in observer.mus.iter().zip(want) {
        assert!((got / want - 1.0).abs() < 1e-12, "{got} vs {want}");
    }
    // Linearise once, then the trials at 1e-3 .. 10 (the fifth retry, at 100, is not run).
    assert_eq!(calls.get(), 1 + 5);
}

#[test]
fn the_time_limit_is_checked_between_trials() {
    // 14 trials of 20 ms from 1e-3 to 1e10; the limit of 50 ms falls inside the first epoch.
    let calls = std::cell::Cell::new(0);
    let opts = Options { min_grad: 0.0, time_s: 0.05, ..Options::default() };
    let t = train(&mut flat(&calls, 20), DVector::from_element(1, 0.0), &opts, &mut ()).unwrap();
    assert_eq!(t.stop_reason, StopReason::Time);
    assert_eq!(t.history.len(), 1);
    assert!(calls.get() < 1 + 14, "{} evaluations", calls.get());
}
