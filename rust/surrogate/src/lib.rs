//! # servo-surrogate
//!
//! A trained NARX model of `servo-narx` stepped as the servo pendulum's learned-model
//! environment. [`Surrogate`] checks that a model can stand in for the plant (one voltage in,
//! the four states out), holds its tapped delay lines as a flat per-episode state and fixes its
//! [`Domain`], the training range it can be trusted in; [`SurrogateEnvCore`] puts `servo-env`'s
//! rules around it (saturation, LSVF inner loop, termination, rewards) so that the surrogate env
//! and `ServoPendulum-v0` cannot disagree about anything but the dynamics.

mod domain;
mod ensemble;
mod env;
mod layers;
mod surrogate;

pub use domain::{Domain, DomainExit, STATE_NAMES, STATE_UNITS};
pub use ensemble::{Ensemble, EnsembleScratch};
pub use env::{SurrogateEnvCore, SurrogateTransition};
pub use surrogate::{Scratch, Surrogate, SurrogateError, STATE};
