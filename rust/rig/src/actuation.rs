//! Between the computed and the applied voltage: a delay of whole and fractional samples (the
//! computer's and the converter's latency), the amplifier's deadband and its offset.

use crate::RigError;
use servo_plant::{Hold, Plant, State};

/// The longest delay a rig accepts [samples] (a longer one is a unit mistake, and its buffer a
/// waste).
pub const MAX_DELAY_SAMPLES: f64 = 1000.0;

/// The largest amplifier offset a rig accepts [V] (an offset is a bias, a small fraction of the
/// amplifier's range; a larger one is a unit mistake).
pub const MAX_VOLTAGE_OFFSET: f64 = 10.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuation {
    /// Delay from computing a voltage to applying it [samples], whole and fractional: `1.0` is
    /// one sample, `0.5` half of one (the voltage computed at `t_k` is applied from
    /// `t_k + delay_samples dt`).
    pub delay_samples: f64,
    /// Amplifier deadband [V]: commands within `+-deadband` give 0 V, larger ones lose
    /// `deadband` (`sign(u) max(|u| - deadband, 0)`, continuous).
    pub deadband: f64,
    /// Amplifier offset [V], added to every voltage it applies (after the deadband): the DC bias
    /// of a real power amplifier or converter, which an LSVF answers with a steady cart offset.
    pub voltage_offset: f64,
}

impl Actuation {
    /// No delay, no deadband, no offset.
    pub const IDEAL: Actuation = Actuation { delay_samples: 0.0, deadband: 0.0, voltage_offset: 0.0 };

    pub fn validate(&self) -> Result<(), RigError> {
        let d = self.delay_samples;
        if !(d.is_finite() && (0.0..=MAX_DELAY_SAMPLES).contains(&d)) {
            return Err(RigError::out_of_range("delay_samples", "samples", "in [0, 1000]", d));
        }
        if !(self.deadband.is_finite() && self.deadband >= 0.0) {
            return Err(RigError::out_of_range("deadband", "V", "finite and non-negative", self.deadband));
        }
        if !(self.voltage_offset.is_finite() && self.voltage_offset.abs() <= MAX_VOLTAGE_OFFSET) {
            let bound = format!("finite, within +-{MAX_VOLTAGE_OFFSET} V");
            return Err(RigError::out_of_range("voltage_offset", "V", bound, self.voltage_offset));
        }
        Ok(())
    }

    /// The amplifier's output for command `u` [V]: the deadband, then the offset (no offset:
    /// nothing added, so a rig without one is bit for bit what it was).
    #[inline]
    pub fn amplify(&self, u: f64) -> f64 {
        let out = if self.deadband == 0.0 { u } else { u.signum() * (u.abs() - self.deadband).max(0.0) };
        if self.voltage_offset == 0.0 {
            out
        } else {
            out + self.voltage_offset
        }
    }
}

/// What the plant receives over one sample period: `first` [V] for the leading `fraction` of it,
/// then `second` [V] (a fraction of 0 is `second` throughout).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segments {
    pub first: f64,
    /// In [0, 1).
    pub fraction: f64,
    pub second: f64,
}

impl Segments {
    /// Advance the plant `plant` from `state` over one sample period `dt` [s] with these
    /// voltages: with no fraction, [`Plant::step`] as it is; else the two parts of
    /// [`split_period`].
    #[inline]
    pub fn step(&self, plant: &Plant, state: &State, dt: f64, substeps: u32) -> State {
        match split_period(self.fraction, dt, substeps) {
            None => plant.step(state, self.second, dt, substeps),
            Some([(dt1, n1), (dt2, n2)]) => {
                let mid = plant.step(state, self.first, dt1, n1);
                plant.step(&mid, self.second, dt2, n2)
            }
        }
    }
}

/// How a sample period `dt` [s] of `substeps` RK4 steps splits at a delay's `fraction`: `None`
/// for no fraction (the period whole), else `[(dt1, n1), (dt2, n2)]`, the leading `fraction dt`
/// [s] in `n1` steps and the rest in `n2`, each part's share of the `substeps` rounded up (so no
/// RK4 step is longer than `dt / substeps`). The one definition of the split:
/// [`Segments::step`] and [`step_many`] both use it.
#[inline]
pub fn split_period(fraction: f64, dt: f64, substeps: u32) -> Option<[(f64, u32); 2]> {
    if fraction == 0.0 {
        return None;
    }
    let f = fraction;
    let n1 = ((substeps as f64 * f).ceil() as u32).max(1);
    let n2 = ((substeps as f64 * (1.0 - f)).ceil() as u32).max(1);
    Some([(f * dt, n1), ((1.0 - f) * dt, n2)])
}

/// [`Segments::step`] of many plants over one period, all with the same `fraction` (one rig's
/// delay), in SIMD lanes ([`servo_plant::step_many`]): `states[i]` advances with `first[i]` [V]
/// for the leading `fraction` of `dt` [s], then `second[i]` [V]. Bit for bit `Segments::step` on
/// each plant made portable ([`Plant::with_portable_trig`]). Panics if the slices differ in
/// length.
pub fn step_many(
    plants: &[Plant],
    states: &mut [State],
    first: &[f64],
    fraction: f64,
    second: &[f64],
    dt: f64,
    substeps: u32,
) {
    match split_period(fraction, dt, substeps) {
        None => servo_plant::step_many(plants, states, second, dt, substeps),
        Some([(dt1, n1), (dt2, n2)]) => {
            let holds =
                [Hold { voltages: first, dt: dt1, substeps: n1 }, Hold { voltages: second, dt: dt2, substeps: n2 }];
            servo_plant::step_many_holds(plants, states, &holds);
        }
    }
}

/// The commands of the last `whole + 1` samples, newest first, 0 V before any was sent.
#[derive(Debug, Clone, PartialEq)]
pub struct DelayLine {
    whole: usize,
    fraction: f64,
    /// Ring buffer of `whole + 2` commands; `head` is the newest.
    buffer: Vec<f64>,
    head: usize,
}

impl DelayLine {
    pub fn new(a: &Actuation) -> Self {
        let whole = a.delay_samples.floor() as usize;
        DelayLine { whole, fraction: a.delay_samples - whole as f64, buffer: vec![0.0; whole + 2], head: 0 }
    }

    pub fn clear(&mut self) {
        self.buffer.fill(0.0);
        self.head = 0;
    }

    /// Send command `u` [V] at the start of a sample period; the voltages over that period: the
    /// command of `whole + 1` samples ago for the leading `fraction`, then the one of `whole`
    /// samples ago (this one's, with no whole delay).
    #[inline]
    pub fn push(&mut self, u: f64) -> Segments {
        let n = self.buffer.len();
        // Wrapped by a compare, not `%`: an integer division costs more than the rest of the push.
        let wrap = |k: usize| if k >= n { k - n } else { k };
        self.head = wrap(self.head + 1);
        self.buffer[self.head] = u;
        let ago = |k: usize| self.buffer[wrap(self.head + n - k)];
        Segments { first: ago(self.whole + 1), fraction: self.fraction, second: ago(self.whole) }
    }

    /// [`DelayLine::push`], then the amplifier's deadband on both parts: what the plant receives
    /// for command `u` [V] on a rig with actuation `a`.
    #[inline]
    pub fn send(&mut self, a: &Actuation, u: f64) -> Segments {
        let s = self.push(u);
        Segments { first: a.amplify(s.first), fraction: s.fraction, second: a.amplify(s.second) }
    }

    pub(crate) fn snapshot(&self) -> Vec<f64> {
        // Oldest to newest, so a restore does not depend on where the ring's head was.
        let n = self.buffer.len();
        (1..=n).map(|k| self.buffer[(self.head + k) % n]).collect()
    }

    pub(crate) fn restore(&mut self, v: &[f64]) {
        self.buffer.copy_from_slice(v);
        self.head = self.buffer.len() - 1;
    }
}
