//! # servo-excitation
//!
//! Band-limited white noise in the Simulink sense: independent Gaussian samples of standard
//! deviation `sigma` [V], each held for `hold_steps` sample periods. For a noise power `Pn` and a
//! hold time `Tn` [s], Simulink's block uses `sigma = sqrt(Pn / Tn)`.
//!
//! The generator is ChaCha8 seeded from a `u64`, so a seed gives the same sequence on every
//! platform and every release of this crate (`StdRng` makes no such promise).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A seeded, held Gaussian noise source.
#[derive(Debug, Clone)]
pub struct BandLimitedNoise {
    rng: ChaCha8Rng,
    /// Standard deviation of each held sample [V].
    std: f64,
    /// Sample periods each value is held for (>= 1).
    hold_steps: u32,
    held: f64,
    left: u32,
}

impl BandLimitedNoise {
    /// `std` [V] >= 0, `hold_steps` >= 1 (checked by the caller-facing layers; clamped here).
    pub fn new(std: f64, hold_steps: u32, seed: u64) -> Self {
        BandLimitedNoise {
            rng: ChaCha8Rng::seed_from_u64(seed),
            std,
            hold_steps: hold_steps.max(1),
            held: 0.0,
            left: 0,
        }
    }

    /// Noise std for a Simulink noise power `power` [V^2 s] and hold time `hold_s` [s].
    pub fn std_from_power(power: f64, hold_s: f64) -> f64 {
        (power / hold_s).sqrt()
    }

    /// The value for the next sample period [V].
    #[inline]
    pub fn next_value(&mut self) -> f64 {
        if self.left == 0 {
            let z: f64 = self.rng.sample(StandardNormal);
            self.held = self.std * z;
            self.left = self.hold_steps;
        }
        self.left -= 1;
        self.held
    }

    /// Number of sample periods each value is held for.
    pub fn hold_steps(&self) -> u32 {
        self.hold_steps
    }

    /// Standard deviation [V].
    pub fn std(&self) -> f64 {
        self.std
    }
}

/// Convert a hold time [s] into whole sample periods of `dt` [s]; `None` unless it is a positive
/// integer multiple (to 1e-9 relative).
pub fn hold_steps(hold_s: f64, dt: f64) -> Option<u32> {
    if !(hold_s.is_finite() && dt.is_finite() && hold_s > 0.0 && dt > 0.0) {
        return None;
    }
    let ratio = hold_s / dt;
    let steps = ratio.round();
    if steps >= 1.0 && steps <= u32::MAX as f64 && (ratio - steps).abs() <= 1e-9 * ratio {
        Some(steps as u32)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_held_and_seeded() {
        let mut a = BandLimitedNoise::new(2.0, 5, 7);
        let mut b = BandLimitedNoise::new(2.0, 5, 7);
        let xs: Vec<f64> = (0..50).map(|_| a.next_value()).collect();
        let ys: Vec<f64> = (0..50).map(|_| b.next_value()).collect();
        assert_eq!(xs, ys);
        for chunk in xs.chunks(5) {
            assert!(chunk.iter().all(|v| *v == chunk[0]));
        }
        assert_ne!(xs[0], xs[5]);
        let mut c = BandLimitedNoise::new(2.0, 5, 8);
        assert_ne!(c.next_value(), xs[0]);
    }

    #[test]
    fn standard_deviation_is_as_asked() {
        let mut n = BandLimitedNoise::new(3.0, 1, 1);
        let xs: Vec<f64> = (0..200_000).map(|_| n.next_value()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var.sqrt() - 3.0).abs() < 0.03, "std {}", var.sqrt());
        // Adjacent unheld samples are uncorrelated (white).
        let lag1 = xs.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)).sum::<f64>() / (xs.len() - 1) as f64 / var;
        assert!(lag1.abs() < 0.01, "lag-1 correlation {lag1}");
    }

    #[test]
    fn simulink_power_convention() {
        assert!((BandLimitedNoise::std_from_power(0.01, 0.01) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn hold_must_be_a_multiple_of_dt() {
        assert_eq!(hold_steps(0.01, 0.01), Some(1));
        assert_eq!(hold_steps(0.05, 0.01), Some(5));
        assert_eq!(hold_steps(0.015, 0.01), None);
        assert_eq!(hold_steps(0.0, 0.01), None);
        assert_eq!(hold_steps(0.001, 0.01), None);
        assert_eq!(hold_steps(f64::NAN, 0.01), None);
    }
}
