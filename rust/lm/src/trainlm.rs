use crate::linalg::{cholesky_in_place, cholesky_solve};
use crate::problem::LeastSquaresProblem;
use nalgebra::{DMatrix, DVector};
use std::fmt;
use std::time::Instant;

/// How the damped step `(J'J/N + mu I) dx = -J'e/N` is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Solver {
    /// Cholesky on the normal equations: the toolbox's behaviour, and the fast one.
    Cholesky,
    /// QR of the augmented system `[R; sqrt(N mu) I] dx = -[Q'e; 0]`, `R` the triangular factor
    /// of `J` accumulated block by block: better conditioned, costlier (two QRs of 2P x P rows
    /// per trial).
    Qr,
}

/// trainlm's parameters; `Default` gives the toolbox's defaults, written only there (Python reads
/// them as `servo_pendulum._native.TrainlmOptions()`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Maximum number of epochs (accepted or failed LM iterations).
    pub epochs: usize,
    /// Stop when the training MSE is at or below this.
    pub goal: f64,
    /// Stop after this many consecutive-worse validation checks.
    pub max_fail: usize,
    /// Stop when the gradient `2 ||J'e/N||` falls below this.
    pub min_grad: f64,
    /// Initial damping.
    pub mu: f64,
    pub mu_dec: f64,
    pub mu_inc: f64,
    pub mu_max: f64,
    /// Wall-clock limit [s] (infinite by default).
    pub time_s: f64,
    pub solver: Solver,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            epochs: 1000,
            goal: 0.0,
            max_fail: 6,
            min_grad: 1e-7,
            mu: 1e-3,
            mu_dec: 0.1,
            mu_inc: 10.0,
            mu_max: 1e10,
            time_s: f64::INFINITY,
            solver: Solver::Cholesky,
        }
    }
}

/// The floor trainlm keeps mu at after an accepted step (`mu = max(mu * mu_dec, MU_FLOOR)`).
pub const MU_FLOOR: f64 = 1e-20;

/// The most increases of mu one epoch may take, from the floor (or a lower starting `mu`) to
/// `mu_max`: each is a trial step costing a full evaluation of the errors, and trainlm's defaults
/// take at most 30. It bounds the inner loop, which otherwise runs ~1e16 times for
/// `mu_inc = 1 + 1e-15`.
pub const MAX_MU_INCREASES: f64 = 10_000.0;

impl Options {
    /// Reject values trainlm could not run with, or whose inner loop (raise mu until a step is
    /// accepted or mu passes `mu_max`) could not end in [`MAX_MU_INCREASES`] trials.
    pub fn validate(&self) -> Result<(), LmError> {
        let bad = |field, bound, value| Err(LmError::Option { field, bound, value });
        // Normal (not subnormal) values: `mu * mu_inc > mu` then holds for every `mu_inc > 1`.
        for (name, v) in [("mu", self.mu), ("mu_max", self.mu_max), ("mu_inc", self.mu_inc)] {
            if !(v.is_finite() && v >= f64::MIN_POSITIVE) {
                return bad(name, "finite and at least 2.2e-308", v);
            }
        }
        if self.time_s.is_nan() || self.time_s <= 0.0 {
            return bad("time", "positive", self.time_s);
        }
        if !(self.mu_dec > 0.0 && self.mu_dec < 1.0) {
            return bad("mu_dec", "in (0, 1)", self.mu_dec);
        }
        if !(self.mu_inc > 1.0) {
            return bad("mu_inc", "greater than 1", self.mu_inc);
        }
        let lowest = self.mu.min(MU_FLOOR);
        // In logarithms: mu_max / lowest can overflow.
        let span = self.mu_max.ln() - lowest.ln();
        if span / self.mu_inc.ln() > MAX_MU_INCREASES {
            let least = (span / MAX_MU_INCREASES).exp();
            return Err(LmError::SlowDamping { mu_inc: self.mu_inc, least, from: lowest, mu_max: self.mu_max });
        }
        for (name, v) in [("goal", self.goal), ("min_grad", self.min_grad)] {
            if v.is_nan() || v < 0.0 {
                return bad(name, "non-negative", v);
            }
        }
        if self.max_fail == 0 {
            return bad("max_fail", "at least 1", 0.0);
        }
        Ok(())
    }
}

impl std::str::FromStr for Solver {
    type Err = LmError;

    fn from_str(name: &str) -> Result<Self, LmError> {
        match name {
            "cholesky" => Ok(Solver::Cholesky),
            "qr" => Ok(Solver::Qr),
            _ => Err(LmError::Unknown { field: "solver", got: name.into(), known: &["cholesky", "qr"] }),
        }
    }
}

/// Options trainlm cannot run with, or a start it cannot train from.
#[derive(Debug, Clone, PartialEq)]
pub enum LmError {
    /// An option outside its range: `field` must be `bound`, got `value`.
    Option { field: &'static str, bound: &'static str, value: f64 },
    /// `mu_inc` so close to 1 that mu would need more than [`MAX_MU_INCREASES`] increases to go
    /// from `from` (the floor, or a lower starting mu) to `mu_max`; `least` is the smallest it may be.
    SlowDamping { mu_inc: f64, least: f64, from: f64, mu_max: f64 },
    /// An option given by name (`field`) is none of `known`.
    Unknown { field: &'static str, got: String, known: &'static [&'static str] },
    /// The starting point's length is not the problem's number of parameters.
    StartLength { expected: usize, got: usize },
    /// The problem has no errors (residuals) to fit.
    NoErrors,
    /// The errors at the starting point are NaN or infinite.
    NonFiniteStart { mse: f64 },
}

impl LmError {
    /// The option or argument the error is about.
    pub fn field(&self) -> &'static str {
        match self {
            LmError::Option { field, .. } | LmError::Unknown { field, .. } => field,
            LmError::SlowDamping { .. } => "mu_inc",
            LmError::StartLength { .. } | LmError::NonFiniteStart { .. } => "x0",
            LmError::NoErrors => "errors",
        }
    }
}

impl fmt::Display for LmError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LmError::Option { field, bound, value } => write!(f, "{field} must be {bound}, got {value}"),
            LmError::SlowDamping { mu_inc, least, from, mu_max } => write!(
                f,
                "mu_inc must be at least {least:.6} so that mu goes from {from:e} to mu_max {mu_max:e} in at most {MAX_MU_INCREASES} increases, got {mu_inc}"
            ),
            LmError::Unknown { field, got, known } => {
                let quoted: Vec<String> = known.iter().map(|k| format!("{k:?}")).collect();
                write!(f, "{field} must be {}, got {got:?}", quoted.join(" or "))
            }
            LmError::StartLength { expected, got } => {
                write!(f, "x0 has {got} values but the problem has {expected} parameters")
            }
            LmError::NoErrors => write!(f, "the problem has no errors to fit"),
            LmError::NonFiniteStart { mse } => write!(f, "the errors at the starting point are not finite (MSE {mse})"),
        }
    }
}

impl std::error::Error for LmError {}

/// Why training stopped (checked before each epoch in this order, user stop first).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The observer asked to stop (Ctrl-C, say).
    Interrupted,
    Goal,
    MaxEpochs,
    Time,
    MinGrad,
    MaxMu,
    Validation,
}

impl StopReason {
    /// Short machine-readable name.
    pub fn code(self) -> &'static str {
        match self {
            StopReason::Interrupted => "interrupted",
            StopReason::Goal => "goal",
            StopReason::MaxEpochs => "epochs",
            StopReason::Time => "time",
            StopReason::MinGrad => "min_grad",
            StopReason::MaxMu => "mu_max",
            StopReason::Validation => "validation",
        }
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            StopReason::Interrupted => "User stop.",
            StopReason::Goal => "Performance goal met.",
            StopReason::MaxEpochs => "Maximum epoch reached.",
            StopReason::Time => "Maximum time elapsed.",
            StopReason::MinGrad => "Minimum gradient reached.",
            StopReason::MaxMu => "Maximum MU reached.",
            StopReason::Validation => "Validation stop.",
        })
    }
}

/// The training record of one epoch (epoch 0 is the initial point).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochRecord {
    pub epoch: usize,
    /// Training MSE.
    pub perf: f64,
    /// Validation MSE (NaN without a validation set).
    pub vperf: f64,
    /// Test MSE (NaN without a test set).
    pub tperf: f64,
    /// Damping in force for the next step.
    pub mu: f64,
    /// `2 ||J'e/N||`.
    pub gradient: f64,
    pub val_fail: usize,
}

/// Called after each epoch is recorded; return `false` to stop with [`StopReason::Interrupted`].
pub trait Observer {
    fn epoch(&mut self, record: &EpochRecord) -> bool;

    /// Called inside an epoch before each retry of a rejected step, with the raised `mu`, so a
    /// user can stop a long inner loop too; return `false` to stop with
    /// [`StopReason::Interrupted`] (the epoch is then not recorded). Goes on by default.
    fn retry(&mut self, _mu: f64) -> bool {
        true
    }
}

impl Observer for () {
    fn epoch(&mut self, _: &EpochRecord) -> bool {
        true
    }
}

impl<F: FnMut(&EpochRecord) -> bool> Observer for F {
    fn epoch(&mut self, record: &EpochRecord) -> bool {
        self(record)
    }
}

/// The outcome: the best weights and how training went.
#[derive(Debug, Clone, PartialEq)]
pub struct Training {
    /// Best weights: by validation MSE if there was a validation set, else by training MSE.
    pub x: DVector<f64>,
    pub stop_reason: StopReason,
    pub best_epoch: usize,
    /// Training MSE at the best weights.
    pub best_perf: f64,
    /// Validation MSE at the best weights (NaN without a validation set).
    pub best_vperf: f64,
    pub history: Vec<EpochRecord>,
    /// Weights at the last epoch (differ from `x` after validation failures).
    pub last_x: DVector<f64>,
}

/// Why training could not run at all.
#[derive(Debug, Clone, PartialEq)]
pub enum TrainError<E> {
    /// The problem's own evaluation failed; training stopped there.
    Problem(E),
    /// Invalid options or a non-finite starting point.
    Invalid(LmError),
}

impl<E: fmt::Display> fmt::Display for TrainError<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrainError::Problem(e) => write!(f, "{e}"),
            TrainError::Invalid(why) => write!(f, "{why}"),
        }
    }
}

/// The linearisation at the current weights, in the form the chosen solver needs.
enum Linearised {
    /// `J'J / N` and `J'e / N`.
    Normal { jj: DMatrix<f64>, je: DVector<f64> },
    /// `R / sqrt(N)` and `Q'e / sqrt(N)` with `J = Q R`.
    Triangular { r: DMatrix<f64>, c: DVector<f64> },
}

impl Linearised {
    fn gradient(&self) -> f64 {
        match self {
            Linearised::Normal { je, .. } => 2.0 * je.norm(),
            Linearised::Triangular { r, c } => 2.0 * (r.transpose() * c).norm(),
        }
    }

    /// The step for damping `mu`, or `None` when the solve is singular or not finite.
    fn step(&self, mu: f64) -> Option<DVector<f64>> {
        let dx = match self {
            Linearised::Normal { jj, je } => {
                let mut m = jj.clone();
                for i in 0..m.nrows() {
                    m[(i, i)] += mu;
                }
                if !cholesky_in_place(&mut m) {
                    return None;
                }
                // MATLAB warns (and trainlm rejects the step) when the matrix is close to singular.
                let diag = m.diagonal();
                let (lo, hi) = (diag.min(), diag.max());
                if (lo / hi).powi(2) < f64::EPSILON {
                    return None;
                }
                -cholesky_solve(&m, je)
            }
            Linearised::Triangular { r, c } => {
                let p = r.ncols();
                let mut a = DMatrix::zeros(2 * p, p);
                a.view_mut((0, 0), (p, p)).copy_from(r);
                let s = mu.sqrt();
                for i in 0..p {
                    a[(p + i, i)] = s;
                }
                let mut b = DVector::zeros(2 * p);
                b.rows_mut(0, p).copy_from(&(-c));
                let qr = a.qr();
                qr.q_tr_mul(&mut b);
                let r2 = qr.r();
                let d = r2.diagonal().abs();
                if !(d.min() > f64::EPSILON * d.max()) {
                    return None;
                }
                r2.solve_upper_triangular(&b.rows(0, p).into_owned())?
            }
        };
        dx.iter().all(|v| v.is_finite()).then_some(dx)
    }
}

fn linearise<P: LeastSquaresProblem>(
    problem: &mut P,
    x: &DVector<f64>,
    solver: Solver,
) -> Result<(f64, Linearised), P::Error> {
    let p = problem.n_params();
    let n = problem.n_errors() as f64;
    match solver {
        Solver::Cholesky => {
            let mut jj = DMatrix::zeros(p, p);
            let mut je = DVector::zeros(p);
            let sse = problem.normal_equations(x, &mut jj, &mut je)?;
            Ok((sse, Linearised::Normal { jj: jj / n, je: je / n }))
        }
        Solver::Qr => {
            let mut r = DMatrix::zeros(0, p);
            let mut c = DVector::zeros(0);
            let mut e = DVector::zeros(0);
            let mut j = DMatrix::zeros(0, p);
            let mut sse = 0.0;
            for b in 0..problem.n_blocks() {
                problem.block(x, b, &mut e, &mut j)?;
                sse += e.norm_squared();
                let rows = r.nrows() + j.nrows();
                let mut stacked = DMatrix::zeros(rows, p);
                stacked.view_mut((0, 0), (r.nrows(), p)).copy_from(&r);
                stacked.view_mut((r.nrows(), 0), (j.nrows(), p)).copy_from(&j);
                let mut rhs = DVector::zeros(rows);
                rhs.rows_mut(0, c.len()).copy_from(&c);
                rhs.rows_mut(c.len(), e.len()).copy_from(&e);
                let qr = stacked.qr();
                qr.q_tr_mul(&mut rhs);
                r = qr.r();
                c = rhs.rows(0, r.nrows()).into_owned();
            }
            // Fewer rows than parameters: pad R with zero rows (the damping regularises it).
            if r.nrows() < p {
                let mut full = DMatrix::zeros(p, p);
                full.view_mut((0, 0), (r.nrows(), p)).copy_from(&r);
                let mut cf = DVector::zeros(p);
                cf.rows_mut(0, c.len()).copy_from(&c);
                r = full;
                c = cf;
            }
            let s = n.sqrt();
            Ok((sse, Linearised::Triangular { r: r / s, c: c / s }))
        }
    }
}

/// Train `problem` from `x0` with trainlm's algorithm.
pub fn train<P: LeastSquaresProblem>(
    problem: &mut P,
    x0: DVector<f64>,
    options: &Options,
    observer: &mut dyn Observer,
) -> Result<Training, TrainError<P::Error>> {
    options.validate().map_err(TrainError::Invalid)?;
    if x0.len() != problem.n_params() {
        return Err(TrainError::Invalid(LmError::StartLength { expected: problem.n_params(), got: x0.len() }));
    }
    if problem.n_errors() == 0 {
        return Err(TrainError::Invalid(LmError::NoErrors));
    }
    let start = Instant::now();
    let n = problem.n_errors() as f64;
    let mut x = x0;
    let (sse, mut lin) = linearise(problem, &x, options.solver).map_err(TrainError::Problem)?;
    let mut perf = sse / n;
    if !perf.is_finite() {
        return Err(TrainError::Invalid(LmError::NonFiniteStart { mse: perf }));
    }
    let mut gradient = lin.gradient();
    let mut vperf = problem.validation_mse(&x).map_err(TrainError::Problem)?;
    let mut tperf = problem.test_mse(&x).map_err(TrainError::Problem)?;
    let has_validation = vperf.is_some();
    let mut mu = options.mu;
    let mut val_fail = 0;
    let mut best = (x.clone(), perf, vperf.unwrap_or(f64::NAN), 0usize);
    let mut history = Vec::new();

    let mut epoch = 0;
    let stop_reason = loop {
        let record = EpochRecord {
            epoch,
            perf,
            vperf: vperf.unwrap_or(f64::NAN),
            tperf: tperf.unwrap_or(f64::NAN),
            mu,
            gradient,
            val_fail,
        };
        history.push(record);
        if !observer.epoch(&record) {
            break StopReason::Interrupted;
        }
        if perf <= options.goal {
            break StopReason::Goal;
        }
        if epoch >= options.epochs {
            break StopReason::MaxEpochs;
        }
        if start.elapsed().as_secs_f64() > options.time_s {
            break StopReason::Time;
        }
        if gradient < options.min_grad {
            break StopReason::MinGrad;
        }
        if mu > options.mu_max {
            break StopReason::MaxMu;
        }
        if has_validation && val_fail >= options.max_fail {
            break StopReason::Validation;
        }

        // The Levenberg-Marquardt inner loop: raise mu until a step lowers the training MSE.
        // `validate` bounds its trials; the observer and the clock are checked before each retry.
        let mut accepted = false;
        let mut stopped = None;
        while mu <= options.mu_max {
            if let Some(dx) = lin.step(mu) {
                let x2 = &x + dx;
                let perf2 = problem.sse(&x2).map_err(TrainError::Problem)? / n;
                if perf2.is_finite() && perf2 < perf {
                    x = x2;
                    perf = perf2;
                    mu = (mu * options.mu_dec).max(MU_FLOOR);
                    accepted = true;
                    break;
                }
            }
            mu *= options.mu_inc;
            if mu <= options.mu_max {
                if !observer.retry(mu) {
                    stopped = Some(StopReason::Interrupted);
                    break;
                }
                if start.elapsed().as_secs_f64() > options.time_s {
                    stopped = Some(StopReason::Time);
                    break;
                }
            }
        }
        if let Some(reason) = stopped {
            break reason;
        }
        epoch += 1;
        if accepted {
            let (sse, l) = linearise(problem, &x, options.solver).map_err(TrainError::Problem)?;
            perf = sse / n;
            lin = l;
            gradient = lin.gradient();
            vperf = problem.validation_mse(&x).map_err(TrainError::Problem)?;
            tperf = problem.test_mse(&x).map_err(TrainError::Problem)?;
        }
        match vperf {
            Some(v) => {
                if v < best.2 {
                    best = (x.clone(), perf, v, epoch);
                    val_fail = 0;
                } else if v > best.2 || v.is_nan() {
                    val_fail += 1;
                }
            }
            None => {
                if perf < best.1 {
                    best = (x.clone(), perf, f64::NAN, epoch);
                }
            }
        }
    };
    let (best_x, best_perf, best_vperf, best_epoch) = best;
    Ok(Training { x: best_x, stop_reason, best_epoch, best_perf, best_vperf, history, last_x: x })
}
