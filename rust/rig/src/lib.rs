//! # servo-rig
//!
//! What a real rig puts between the controller and the plant, opt-in and seeded:
//! - [`Sensing`]: position encoders (counts of a given resolution, a zero offset, optional noise)
//!   and no velocity sensor;
//! - [`Estimator`]: the velocities a rig controller computes from those positions, a discrete
//!   filtered differentiator (first or second order, Tustin);
//! - [`Actuation`]: a delay of whole and fractional samples between the computed and the applied
//!   voltage, and the amplifier's deadband (its saturation is the env's `max_voltage`);
//! - the plant's dry friction ([`servo_plant::Friction`], integrated by the plant);
//! - [`Mismatch`]: a seeded "true rig" drawn around a preset, so an experiment can hide the truth
//!   from the identifier.
//!
//! [`RigConfig`] describes a rig, [`RigState`] runs one episode of it: `measure` turns the true
//! state into what the controller sees, `actuate` turns a commanded voltage into the voltages the
//! plant receives over the next sample period. `servo-env`'s `EnvCore` composes them; without a
//! rig nothing here runs, so the env is bit for bit what it was.

mod actuation;
mod batch;
mod error;
mod estimator;
mod mismatch;
mod replay;
mod sensing;

pub use actuation::{split_period, step_many, Actuation, DelayLine, Segments, MAX_DELAY_SAMPLES};
pub use batch::{RigBatch, RigRun};
pub use error::RigError;
pub use estimator::{Estimator, EstimatorState, Filter};
pub use mismatch::{Mismatch, IP02_SPREAD};
pub use replay::{replay_windows, replay_windows_threaded, Window};
pub use sensing::{Sensing, IP02_SENSING};
use servo_plant::{Friction, State};

/// Everything a rig adds to the plant. [`RigConfig::IP02`] is a Quanser IP02-like rig (see
/// docs/rig.md for the source of each value).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigConfig {
    pub sensing: Sensing,
    pub estimator: Estimator,
    pub actuation: Actuation,
    /// Dry friction of the cart and the pivot (the plant integrates it).
    pub friction: Friction,
}

impl RigConfig {
    /// A Quanser IP02-like rig: its encoders, the second-order filtered differentiator of
    /// Quanser's balance controller (10 Hz, damping 0.9), one sample of delay, no deadband, and
    /// dry friction of 0.5 N on the cart and 1e-3 N m at the pivot (assumed: no measured IP02
    /// figure was found; docs/rig.md).
    pub const IP02: RigConfig = RigConfig {
        sensing: IP02_SENSING,
        estimator: Estimator { order: 2, cutoff_hz: 10.0, damping: 0.9 },
        actuation: Actuation { delay_samples: 1.0, deadband: 0.0, voltage_offset: 0.0 },
        friction: Friction { cart_coulomb: 0.5, pivot_coulomb: 1e-3, ..Friction::NONE },
    };

    /// Every setting in range for sample period `dt` [s] (the estimator's cutoff must lie below
    /// Nyquist); the error names the field.
    pub fn validate(&self, dt: f64) -> Result<(), RigError> {
        self.sensing.validate()?;
        self.estimator.validate(dt)?;
        self.actuation.validate()?;
        Ok(self.friction.validate()?)
    }
}

/// One episode of a rig: the estimator's filters, the delay line and the noise stream.
#[derive(Debug, Clone, PartialEq)]
pub struct RigState {
    config: RigConfig,
    estimator: EstimatorState,
    delay: DelayLine,
    /// Seed and sample count of the measurement noise (a counter-based stream, so the whole
    /// state is a few numbers: [`RigState::snapshot`]).
    noise_seed: u64,
    samples: u64,
    observation: State,
}

impl RigState {
    /// A rig for sample period `dt` [s]; checked by [`RigConfig::validate`].
    pub fn new(config: RigConfig, dt: f64) -> Result<Self, RigError> {
        config.validate(dt)?;
        Ok(RigState {
            config,
            estimator: EstimatorState::new(&config.estimator, dt),
            delay: DelayLine::new(&config.actuation),
            noise_seed: 0,
            samples: 0,
            observation: [0.0; 4],
        })
    }

    pub fn config(&self) -> &RigConfig {
        &self.config
    }

    /// Start an episode at true state `state`: the amplifier at 0 V, the encoders read, the
    /// filters at rest on those positions (velocity estimates 0, as a rig switched on with the
    /// pendulum held still). `noise_seed` seeds the episode's measurement noise. Returns the
    /// first observation.
    pub fn reset(&mut self, state: &State, noise_seed: u64) -> State {
        self.delay.clear();
        self.noise_seed = noise_seed;
        self.samples = 0;
        let [x, theta] = self.read(state);
        self.estimator.rest_at(x, theta);
        self.observation = [x, 0.0, theta, 0.0];
        self.observation
    }

    /// Read the encoders at the next sample, update the estimator, return what the controller
    /// sees: `[x, x_dot_hat, theta, theta_dot_hat]` [m, m/s, rad, rad/s].
    #[inline]
    pub fn measure(&mut self, state: &State) -> State {
        let [x, theta] = self.read(state);
        let (x_dot, theta_dot) = self.estimator.update(x, theta);
        self.observation = [x, x_dot, theta, theta_dot];
        self.observation
    }

    /// The last observation ([`RigState::reset`]'s or [`RigState::measure`]'s).
    #[inline]
    pub fn observation(&self) -> State {
        self.observation
    }

    /// Send `commanded` [V] (already within the amplifier's limit) to the amplifier: the voltages
    /// the plant receives over the coming sample period, delayed and through the deadband.
    #[inline]
    pub fn actuate(&mut self, commanded: f64) -> Segments {
        self.delay.send(&self.config.actuation, commanded)
    }

    #[inline]
    fn read(&mut self, state: &State) -> [f64; 2] {
        let k = self.samples;
        self.samples += 1;
        self.config.sensing.read(state, self.noise_seed, k)
    }

    /// The episode's whole state as numbers (for pickling): the filters, the delay line, the
    /// noise seed and counter, the last observation.
    pub fn snapshot(&self) -> Vec<f64> {
        let mut out = self.estimator.snapshot();
        out.extend(self.delay.snapshot());
        // u64s through their bits (exact).
        out.push(f64::from_bits(self.noise_seed));
        out.push(f64::from_bits(self.samples));
        out.extend(self.observation);
        out
    }

    /// Restore [`RigState::snapshot`]'s numbers (the same configuration); a wrong length or a
    /// non-finite value is refused.
    pub fn restore(&mut self, values: &[f64]) -> Result<(), RigError> {
        let (ne, nd) = (self.estimator.snapshot().len(), self.delay.snapshot().len());
        let expected = ne + nd + 6;
        if values.len() != expected {
            return Err(RigError::SnapshotLength { expected, got: values.len() });
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let (e, rest) = values.split_at(ne);
        let (d, rest) = rest.split_at(nd);
        if !(finite(e) && finite(d) && finite(&rest[2..])) {
            return Err(RigError::SnapshotNotFinite);
        }
        self.estimator.restore(e);
        self.delay.restore(d);
        self.noise_seed = rest[0].to_bits();
        self.samples = rest[1].to_bits();
        self.observation = [rest[2], rest[3], rest[4], rest[5]];
        Ok(())
    }
}
