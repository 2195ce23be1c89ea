//! The surrogate env's vector form: a trained NARX model as the [`Dynamics`] of a batch.

use crate::dynamics::Refusal;
use crate::Dynamics;
use servo_env::EnvConfig;
use servo_narx::{BatchModel, Simd, LANES};
use servo_plant::{ParamError, Params, State};
use servo_simd::{dispatch, Kernel, Lanes};
use servo_surrogate::{DomainExit, Surrogate, SurrogateError};
use std::sync::Arc;

/// One NARX surrogate shared by every sub-env (the per-sub-env model is `()`): each sub-env's
/// state is the surrogate's episode state (observed state, then its normalised delay lines).
/// Steps run `servo-narx`'s batch kernel, [`LANES`] sub-envs per block in SIMD lanes (AVX-512 or
/// AVX2 when the CPU has them) with the portable `tanh`, each lane doing the scalar step's
/// operations in its order: sub-env `i` repeats, bit for bit, a single
/// [`servo_surrogate::SurrogateEnvCore`] whose surrogate uses the portable `tanh`
/// (`ServoPendulumSurrogate-v0` with `portable_trig=True`), and a default one to about 1e-16. A step that would leave the model's domain is
/// refused ([`Refusal`] code: 1 + state index out of range, 5 + state index not finite, 9 the
/// voltage; with the offending value).
#[derive(Debug, Clone)]
pub struct LearnedModel {
    /// With the portable `tanh`, whatever it was built with (the lanes need it).
    surrogate: Arc<Surrogate>,
    simd: Simd,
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
        surrogate.check_start_box()?;
        let surrogate =
            if surrogate.portable_tanh() { surrogate } else { Arc::new((*surrogate).clone().with_portable_tanh(true)) };
        Ok(LearnedModel { surrogate, simd: Simd::detect() })
    }

    /// The steps of consecutive sub-envs, a block of [`LANES`] at a time: gather each sub-env's
    /// regressors into the block's lanes, predict them all, then per sub-env check the domain and
    /// shift its lines (or refuse). Inlined into `servo_simd::dispatch`'s `target_feature`
    /// wrappers ([`AdvanceBlocks`]), so that the block's loops use their vectors.
    #[inline(always)]
    fn advance_blocks(&self, states: &mut [f64], voltages: &[f64], refused: &mut [Refusal]) {
        let s = &*self.surrogate;
        let batch = BatchModel::new(s.model());
        let mut block = batch.block::<LANES>();
        let mut x = vec![0.0; block.x.len()];
        let l = s.state_len();
        let domain = s.domain();
        for ((states, voltages), refused) in
            states.chunks_mut(LANES * l).zip(voltages.chunks(LANES)).zip(refused.chunks_mut(LANES))
        {
            for (lane, (state, &v)) in states.chunks_exact(l).zip(voltages).enumerate() {
                s.regressors(state, v, &mut x);
                for (row, &value) in block.x.iter_mut().zip(&x) {
                    row[lane] = value;
                }
            }
            batch.predict::<LANES, true>(&mut block);
            for (lane, ((state, &v), r)) in states.chunks_exact_mut(l).zip(voltages).zip(refused.iter_mut()).enumerate()
            {
                let normalised: State = std::array::from_fn(|c| block.y[c][lane]);
                let next: State = std::array::from_fn(|c| batch.physical_output(c, normalised[c]));
                // The order of the single env's checks: the voltage, then the prediction.
                *r = match domain.check_voltage(v).or_else(|| domain.check_state(&next)) {
                    Some(exit) => refusal(&exit),
                    None => {
                        s.shift(state, v, &next, &normalised);
                        Refusal::NONE
                    }
                };
            }
        }
    }

    pub fn surrogate(&self) -> &Surrogate {
        &self.surrogate
    }
}

/// [`LearnedModel::advance_blocks`] as a `servo-simd` kernel (its block width is [`LANES`],
/// whatever the instruction set).
struct AdvanceBlocks<'a> {
    model: &'a LearnedModel,
    states: &'a mut [f64],
    voltages: &'a [f64],
    refused: &'a mut [Refusal],
}

impl Kernel for AdvanceBlocks<'_> {
    type Output = ();
    #[inline(always)]
    fn run<L: Lanes>(self) {
        self.model.advance_blocks(self.states, self.voltages, self.refused)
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
        dispatch(self.simd, AdvanceBlocks { model: self, states, voltages, refused });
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
