//! # servo-control
//!
//! Linear state variable feedback (LSVF) for the servo pendulum: the analytic linearisation at the
//! upright equilibrium, and the gain `K` of `V = -K s` by pole placement (Ackermann) or by LQR.
//! Gains are in V/m, V s/m, V/rad, V s/rad, in state order.

mod design;
mod linearize;

pub use design::{controllability_matrix, lqr, place_poles, ControlError};
pub use linearize::linearize;

use servo_plant::State;

/// The closed-loop poles [1/s] of MODEL.md's check case: `[-2+2j, -2-2j, -6, -8]`.
pub const DEFAULT_POLES: [num_complex::Complex64; 4] = [
    num_complex::Complex64::new(-2.0, 2.0),
    num_complex::Complex64::new(-2.0, -2.0),
    num_complex::Complex64::new(-6.0, 0.0),
    num_complex::Complex64::new(-8.0, 0.0),
];

/// An LSVF gain `K` [V/m, V s/m, V/rad, V s/rad]: the controller commands `V = -K s`.
pub type Gain = [f64; 4];

/// The LSVF output `-K s` [V].
#[inline]
pub fn lsvf_voltage(gain: &Gain, s: &State) -> f64 {
    -(gain[0] * s[0] + gain[1] * s[1] + gain[2] * s[2] + gain[3] * s[3])
}
