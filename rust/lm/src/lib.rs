//! # servo-lm
//!
//! Levenberg-Marquardt exactly as MATLAB's `trainlm` runs it, on any least-squares problem:
//!
//! - performance is the mean squared error `perf = e'e / N` over the `N` error elements, and the
//!   step solves `(J'J/N + mu I) dx = -J'e/N`, `J` the Jacobian of the errors `e`;
//! - a step is accepted only if the training MSE strictly decreases and the solve was not
//!   singular, then `mu = max(mu * mu_dec, 1e-20)`; otherwise `mu *= mu_inc` and it retries
//!   until `mu > mu_max`;
//! - the options are checked so that this inner loop ends: `mu`, `mu_max` and `mu_inc` finite,
//!   `mu_inc > 1`, `mu_dec` in (0, 1), and at most [`MAX_MU_INCREASES`] increases from the floor
//!   to `mu_max`; before each retry the time limit and [`Observer::retry`] (Ctrl-C) are checked,
//!   so a user can stop any epoch;
//! - before each epoch the stop checks run in the toolbox's order: goal, epochs, time, min_grad
//!   (`2 ||J'e/N|| < min_grad`), mu_max, validation failures;
//! - every stop returns the best weights: best by validation MSE when there is a validation set
//!   (`val_fail` resets on a new best, grows only when worse), else best by training MSE.
//!
//! The problem supplies errors and Jacobian rows block by block ([`LeastSquaresProblem`]), or
//! overrides [`LeastSquaresProblem::normal_equations`] to form `J'J` and `J'e` without `J` (the
//! NARX network does). The damped step is solved by Cholesky on the normal equations (the
//! toolbox's behaviour, [`Solver::Cholesky`]) or by QR of the augmented system
//! `[R; sqrt(N mu) I] dx = -[Q'e; 0]` ([`Solver::Qr`]), which never squares `J`'s condition
//! number. (Measured on the 12 NIST StRD problems in `tests/test_lm.py`, the two reach the
//! certified values to the same 8-11 digits: neither is consistently ahead.)

#![allow(clippy::needless_range_loop)] // index loops read like the equations they implement
#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0)` is meant to reject NaN too

mod dense;
mod linalg;
mod problem;
mod trainlm;

pub use dense::{ClosureProblem, FiniteDifference};
pub use linalg::{add_gram_lower, add_gram_lower_rows, cholesky_in_place, cholesky_solve, mirror_lower};
pub use problem::LeastSquaresProblem;
pub use trainlm::{
    train, EpochRecord, LmError, Observer, Options, Solver, StopReason, TrainError, Training, MAX_MU_INCREASES,
    MU_FLOOR,
};
