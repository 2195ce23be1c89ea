//! Where a surrogate can be trusted: the range of the data it was trained on, with a margin.

use servo_narx::NarxModel;
use servo_plant::State;
use std::fmt;

pub use servo_env::{STATE_NAMES, STATE_UNITS};

/// Bounds on the predicted state and the applied voltage.
///
/// A network extrapolates badly outside the data it was fitted to (a tansig layer saturates, the
/// linear term carries on), so a surrogate episode ends when a prediction leaves the training
/// range by more than the margin, before anyone sees it. The training range is the model's own
/// mapminmax settings: the minimum and maximum of every signal over the training data.
#[derive(Debug, Clone, PartialEq)]
pub struct Domain {
    /// Lowest and highest state allowed `[x m, x_dot m/s, theta rad, theta_dot rad/s]`.
    pub state_low: State,
    pub state_high: State,
    /// Lowest and highest applied voltage allowed [V].
    pub voltage_low: f64,
    pub voltage_high: f64,
    /// The fraction of each signal's training span added on both sides.
    pub margin: f64,
}

/// Why a step left the domain.
#[derive(Debug, Clone, PartialEq)]
pub enum DomainExit {
    /// The prediction of state `index` is NaN or infinite.
    NonFinite { index: usize, value: f64 },
    /// The prediction of state `index` is outside `[low, high]`.
    State { index: usize, value: f64, low: f64, high: f64 },
    /// The applied voltage [V] is outside `[low, high]`.
    Voltage { value: f64, low: f64, high: f64 },
}

impl DomainExit {
    /// The state (or `voltage`) that left the domain.
    pub fn field(&self) -> &'static str {
        match *self {
            DomainExit::NonFinite { index, .. } | DomainExit::State { index, .. } => STATE_NAMES[index],
            DomainExit::Voltage { .. } => "voltage",
        }
    }
}

impl fmt::Display for DomainExit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            DomainExit::NonFinite { index, value } => {
                write!(f, "the predicted {} is {value}: the model's free run broke down", STATE_NAMES[index])
            }
            DomainExit::State { index, value, low, high } => write!(
                f,
                "the predicted {} = {value:.6} {unit} is outside the model's domain [{low:.6}, {high:.6}] {unit} \
                 (its training range widened by the margin)",
                STATE_NAMES[index],
                unit = STATE_UNITS[index]
            ),
            DomainExit::Voltage { value, low, high } => write!(
                f,
                "the applied voltage {value:.6} V is outside the model's domain [{low:.6}, {high:.6}] V \
                 (its training range widened by the margin)"
            ),
        }
    }
}

fn widen(low: f64, high: f64, margin: f64) -> (f64, f64) {
    if margin.is_infinite() {
        return (f64::NEG_INFINITY, f64::INFINITY);
    }
    let span = high - low;
    (low - margin * span, high + margin * span)
}

impl Domain {
    /// `model`'s training range of every state and of the voltage, widened by `margin` spans.
    pub fn of(model: &NarxModel, margin: f64) -> Self {
        let (mut state_low, mut state_high) = ([0.0; 4], [0.0; 4]);
        let out = &model.output_map;
        for c in 0..4 {
            (state_low[c], state_high[c]) = widen(out.xmin[c], out.xmax[c], margin);
        }
        let (voltage_low, voltage_high) = widen(model.input_map.xmin[0], model.input_map.xmax[0], margin);
        Domain { state_low, state_high, voltage_low, voltage_high, margin }
    }

    /// The first state outside the domain (non-finite values first), if any.
    #[inline]
    pub fn check_state(&self, s: &State) -> Option<DomainExit> {
        if let Some(index) = s.iter().position(|v| !v.is_finite()) {
            return Some(DomainExit::NonFinite { index, value: s[index] });
        }
        (0..4).find(|&c| !(self.state_low[c] <= s[c] && s[c] <= self.state_high[c])).map(|index| DomainExit::State {
            index,
            value: s[index],
            low: self.state_low[index],
            high: self.state_high[index],
        })
    }

    #[inline]
    pub fn check_voltage(&self, v: f64) -> Option<DomainExit> {
        (!(self.voltage_low <= v && v <= self.voltage_high)).then_some(DomainExit::Voltage {
            value: v,
            low: self.voltage_low,
            high: self.voltage_high,
        })
    }
}
