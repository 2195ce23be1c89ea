//! The surrogate env's vector form: a trained NARX model as the [`Dynamics`] of a batch.

use crate::batch::START_HALF_WIDTH;
use crate::dynamics::Refusal;
use crate::Dynamics;
use servo_env::EnvConfig;
use servo_plant::{ParamError, Params, State};
use servo_surrogate::{DomainExit, Surrogate, SurrogateError, STATE_NAMES, STATE_UNITS};
use std::sync::Arc;

/// One NARX surrogate shared by every sub-env (the per-sub-env model is `()`): each sub-env's
/// state is the surrogate's episode state (observed state, then its normalised delay lines), and
/// every step is exactly [`servo_surrogate::SurrogateEnvCore::step`]'s, so sub-env `i` repeats a
/// single `ServoPendulumSurrogate-v0` bit for bit. A step that would leave the model's domain is
/// refused ([`Refusal`] code: 1 + state index out of range, 5 + state index not finite, 9 the
/// voltage; with the offending value).
#[derive(Debug, Clone)]
pub struct LearnedModel {
    surrogate: Arc<Surrogate>,
}

const NON_FINITE: u8 = 5;
const VOLTAGE: u8 = 9;

fn refusal(exit: &DomainExit) -> Refusal {
    match *exit {
        DomainExit::State { index, value, .. } => Refusal { code: 1 + index as u8, value },
        DomainExit::NonFinite { index, value } => Refusal { code: NON_FINITE + index as u8, value },
        DomainExit::Voltage { value, .. } => Refusal { code: VOLTAGE, value },
    }
}

impl LearnedModel {
    /// Rejects a surrogate whose domain does not hold the box random starts are drawn from.
    pub fn new(surrogate: Arc<Surrogate>) -> Result<Self, SurrogateError> {
        let corner = [START_HALF_WIDTH; 4];
        let d = surrogate.domain();
        if let Some(c) = (0..4).find(|&c| !(d.state_low[c] <= -corner[c] && corner[c] <= d.state_high[c])) {
            return Err(SurrogateError(format!(
                "the model's domain of {} [{}, {}] {} does not hold the starting box +-{START_HALF_WIDTH}",
                STATE_NAMES[c], d.state_low[c], d.state_high[c], STATE_UNITS[c]
            )));
        }
        Ok(LearnedModel { surrogate })
    }

    pub fn surrogate(&self) -> &Surrogate {
        &self.surrogate
    }
}

impl Dynamics for LearnedModel {
    type Model = ();

    fn state_len(&self) -> usize {
        self.surrogate.state_len()
    }

    fn start(&self, _model: &(), config: &EnvConfig, observed: &State, state: &mut [f64]) {
        // The single env's start, past voltages from its LSVF; checked by `check_start` or drawn
        // inside the box `new` checked.
        self.surrogate
            .start(observed, config.dt, |s| config.applied_voltage(s, 0.0), state)
            .expect("starts are checked before they are made");
    }

    fn check_start(&self, _model: &(), observed: &State) -> Result<(), String> {
        match self.surrogate.domain().check_state(observed) {
            None => Ok(()),
            Some(exit) => Err(format!("the start is outside the model's domain: {exit}")),
        }
    }

    fn advance(&self, _model: &(), _config: &EnvConfig, state: &mut [f64], voltage: f64) {
        // The batch calls `advance_many_checked`; unchecked, a refused step leaves the state.
        let _ = self.surrogate.advance(state, voltage, &mut self.surrogate.scratch());
    }

    fn advance_many_checked(
        &self,
        _models: &[()],
        _configs: &[EnvConfig],
        states: &mut [f64],
        voltages: &[f64],
        refused: &mut [Refusal],
    ) {
        let mut scratch = self.surrogate.scratch();
        let l = self.surrogate.state_len();
        for ((s, &v), r) in states.chunks_exact_mut(l).zip(voltages).zip(refused.iter_mut()) {
            *r = match self.surrogate.advance(s, v, &mut scratch) {
                Ok(()) => Refusal::NONE,
                Err(exit) => refusal(&exit),
            };
        }
    }

    /// The single surrogate env's words for the same exit, to the letter.
    fn explain(&self, r: Refusal) -> String {
        let d = self.surrogate.domain();
        let exit = match r.code {
            1..=4 => {
                let index = (r.code - 1) as usize;
                DomainExit::State { index, value: r.value, low: d.state_low[index], high: d.state_high[index] }
            }
            5..=8 => DomainExit::NonFinite { index: (r.code - NON_FINITE) as usize, value: r.value },
            VOLTAGE => DomainExit::Voltage { value: r.value, low: d.voltage_low, high: d.voltage_high },
            other => return format!("step refused (unknown code {other})"),
        };
        exit.to_string()
    }

    fn params(&self, _model: &()) -> Option<Params> {
        None
    }

    fn with_params(&self, _model: &(), _params: &Params) -> Result<(), ParamError> {
        Err(ParamError::Unknown { name: "(a learned model has no physical parameters)".into() })
    }
}
