//! The velocity estimator: a discrete filtered differentiator on the encoder positions, the way
//! rig controllers (Quanser's QUARC models among them) estimate velocities they cannot measure.

use crate::RigError;
use servo_simd::Lanes;

/// A filtered differentiator `H(s)`, discretised by Tustin's rule
/// `s = (2 / T) (z - 1) / (z + 1)` (no prewarping) at the rig's sample period `T`:
/// - order 1: `H(s) = wc s / (s + wc)`;
/// - order 2: `H(s) = wc^2 s / (s^2 + 2 zeta wc s + wc^2)`,
///
/// with `wc = 2 pi cutoff_hz`. Both differentiate exactly at low frequency (a ramp's slope is
/// recovered with no steady-state error) and roll the encoder's counting noise off above `wc`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimator {
    /// 1 or 2.
    pub order: u32,
    /// Cutoff frequency [Hz]; below half the sample rate.
    pub cutoff_hz: f64,
    /// Damping ratio `zeta` of the second-order filter [-] (unused at order 1).
    pub damping: f64,
}

impl Estimator {
    pub fn validate(&self, dt: f64) -> Result<(), RigError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(RigError::out_of_range("dt", "s", "positive and finite", dt));
        }
        if !(self.order == 1 || self.order == 2) {
            return Err(RigError::out_of_range("estimator_order", "", "1 or 2", self.order as f64));
        }
        let nyquist = 0.5 / dt;
        if !(self.cutoff_hz.is_finite() && self.cutoff_hz > 0.0 && self.cutoff_hz < nyquist) {
            let bound = format!("positive and below half the sample rate ({nyquist} Hz)");
            return Err(RigError::out_of_range("estimator_cutoff_hz", "Hz", bound, self.cutoff_hz));
        }
        if !(self.damping.is_finite() && self.damping > 0.0 && self.damping <= 10.0) {
            return Err(RigError::out_of_range("estimator_damping", "", "in (0, 10]", self.damping));
        }
        Ok(())
    }

    /// The continuous filter's numerator and denominator in `s`, highest power first
    /// (`H(s) = num(s) / den(s)`), for tests and docs.
    pub fn continuous(&self) -> (Vec<f64>, Vec<f64>) {
        let wc = 2.0 * std::f64::consts::PI * self.cutoff_hz;
        if self.order == 1 {
            (vec![wc, 0.0], vec![1.0, wc])
        } else {
            (vec![wc * wc, 0.0], vec![1.0, 2.0 * self.damping * wc, wc * wc])
        }
    }

    /// The discrete filter at sample period `dt` [s].
    pub fn filter(&self, dt: f64) -> Filter {
        let wc = 2.0 * std::f64::consts::PI * self.cutoff_hz;
        let k = 2.0 / dt;
        if self.order == 1 {
            let a0 = k + wc;
            Filter { b: [wc * k / a0, -wc * k / a0, 0.0], a: [(wc - k) / a0, 0.0], z: [0.0; 2] }
        } else {
            let zeta = self.damping;
            let a0 = k * k + 2.0 * zeta * wc * k + wc * wc;
            let g = wc * wc * k / a0;
            Filter {
                b: [g, 0.0, -g],
                a: [(2.0 * wc * wc - 2.0 * k * k) / a0, (k * k - 2.0 * zeta * wc * k + wc * wc) / a0],
                z: [0.0; 2],
            }
        }
    }
}

/// A second-order section in transposed direct form II:
/// `y = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2) x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filter {
    pub b: [f64; 3],
    pub a: [f64; 2],
    /// The two state registers.
    pub z: [f64; 2],
}

impl Filter {
    /// Feed one sample, return the output.
    #[inline]
    pub fn update(&mut self, x: f64) -> f64 {
        let mut z = self.z;
        let y = self.update_lanes(&mut z, x);
        self.z = z;
        y
    }

    /// [`Filter::update`] of `L::LANES` filters with these coefficients at once, registers `z`
    /// (the one definition; `update` is its one-lane case).
    #[inline(always)]
    pub fn update_lanes<L: Lanes>(&self, z: &mut [L; 2], x: L) -> L {
        let (b, a) = (self.b, self.a);
        let y = L::splat(b[0]) * x + z[0];
        z[0] = L::splat(b[1]) * x - L::splat(a[0]) * y + z[1];
        z[1] = L::splat(b[2]) * x - L::splat(a[1]) * y;
        y
    }

    /// The registers of a differentiator that has seen `x0` for ever (output 0: its gain at
    /// DC, `b0 + b1 + b2`, is zero).
    pub fn rest_at(&mut self, x0: f64) {
        self.z[1] = self.b[2] * x0;
        self.z[0] = self.b[1] * x0 + self.z[1];
    }
}

/// The estimator of an episode: one filter per encoder.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorState {
    x: Filter,
    theta: Filter,
}

impl EstimatorState {
    pub fn new(e: &Estimator, dt: f64) -> Self {
        EstimatorState { x: e.filter(dt), theta: e.filter(dt) }
    }

    pub fn rest_at(&mut self, x: f64, theta: f64) {
        self.x.rest_at(x);
        self.theta.rest_at(theta);
    }

    /// The velocity estimates [m/s, rad/s] after readings `x` [m], `theta` [rad].
    #[inline]
    pub fn update(&mut self, x: f64, theta: f64) -> (f64, f64) {
        (self.x.update(x), self.theta.update(theta))
    }

    /// The estimates a rig's controller computes from `positions` `[x m, theta rad]` read at
    /// every sample: at rest on the first reading (estimates 0, as [`crate::RigState::reset`]),
    /// then one update per reading. Outputs `[x_dot m/s, theta_dot rad/s]`, one per reading.
    pub fn run(e: &Estimator, dt: f64, positions: &[[f64; 2]]) -> Vec<[f64; 2]> {
        let Some(first) = positions.first() else { return vec![] };
        let mut state = EstimatorState::new(e, dt);
        state.rest_at(first[0], first[1]);
        let rest = positions[1..].iter().map(|p| {
            let (x_dot, theta_dot) = state.update(p[0], p[1]);
            [x_dot, theta_dot]
        });
        std::iter::once([0.0, 0.0]).chain(rest).collect()
    }

    pub(crate) fn snapshot(&self) -> Vec<f64> {
        vec![self.x.z[0], self.x.z[1], self.theta.z[0], self.theta.z[1]]
    }

    pub(crate) fn restore(&mut self, v: &[f64]) {
        self.x.z = [v[0], v[1]];
        self.theta.z = [v[2], v[3]];
    }
}
