//! The surrogate env's vector form: a trained NARX model as the [`Dynamics`] of a batch.

use crate::dynamics::Refusal;
use crate::Dynamics;
use servo_env::EnvConfig;
use servo_narx::{BatchModel, BatchPlan, Simd, Source, LANES};
use servo_plant::{ParamError, Params, State};
use servo_simd::{dispatch, Kernel, Lanes};
use servo_surrogate::{DomainExit, Surrogate, SurrogateError, STATE};
use std::sync::Arc;

/// One NARX surrogate shared by every sub-env (the per-sub-env model is `()`): each sub-env's
/// state is the surrogate's episode state (observed state, then its normalised delay lines).
/// Steps run `servo-narx`'s batch kernel, [`LANES`] sub-envs per block in SIMD lanes (AVX-512 or
/// AVX2 when the CPU has them) with the portable `tanh`, each lane doing the scalar step's
/// operations in its order: sub-env `i` repeats, bit for bit, a single
/// [`servo_surrogate::SurrogateEnvCore`] whose surrogate uses the portable `tanh`
/// (a default `ServoPendulumSurrogate-v0`), and one with `libm`'s (`portable_math=False`) to
/// 1e-12 over 300 steps (tested; the two `tanh`s differ by at most 5.6e-16, [`servo_narx::tanh`]). A step that would leave
/// the model's domain is refused ([`Refusal`] code: 1 + state index out of range, 5 + state
/// index not finite, 9 the voltage; with the offending value).
#[derive(Debug, Clone)]
pub struct LearnedModel {
    /// With the portable `tanh`, whatever it was built with (the lanes need it).
    surrogate: Arc<Surrogate>,
    simd: Simd,
    /// Everything a step needs that does not change: built once here, not at every step.
    plan: BatchPlan,
    layout: Layout,
}

/// Where the surrogate's episode state keeps what (see [`Surrogate::state_len`]): the observed
/// state, then `output_depth` rows of the four normalised outputs (newest first), then the
/// `input_depth - 1` past normalised voltages (newest first).
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    /// `f64`s per sub-env.
    len: usize,
    /// Per regressor: its index in a sub-env's state, or [`HELD`] for the voltage being applied.
    gather: Vec<usize>,
    /// The delay lines' extent in the state (`STATE..STATE + 4 output_depth`) and the past
    /// voltages' (`.. + input_depth - 1`).
    lines: std::ops::Range<usize>,
    volts: std::ops::Range<usize>,
}

/// [`Layout::gather`]'s mark for the held voltage.
const HELD: usize = usize::MAX;

impl Layout {
    fn of(s: &Surrogate) -> Self {
        let m = s.model();
        let output_depth = m.lags.output.iter().copied().max().unwrap_or(0);
        let lines = STATE..STATE + STATE * output_depth;
        let volts = lines.end..s.state_len();
        let gather = m
            .lags
            .sources(1)
            .iter()
            .map(|src| match *src {
                Source::Input { delay: 1, .. } => HELD,
                Source::Input { delay, .. } => volts.start + delay - 2,
                Source::Output { delay, channel } => lines.start + (delay - 1) * STATE + channel,
            })
            .collect();
        Layout { len: s.state_len(), gather, lines, volts }
    }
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
        let (plan, layout) = (BatchPlan::new(surrogate.model()), Layout::of(&surrogate));
        Ok(LearnedModel { surrogate, simd: Simd::detect(), plan, layout })
    }

    /// The steps of consecutive sub-envs, a block of [`LANES`] at a time: gather each sub-env's
    /// regressors into the block's lanes, predict them all, check the domain in the lanes, then
    /// shift each sub-env's lines (or, where a lane left the domain, find the single env's words
    /// for it). Every lane loop is a plain loop over `[f64; LANES]`, and the whole is inlined
    /// into `servo_simd::dispatch`'s `target_feature` wrappers ([`AdvanceBlocks`]), so that they
    /// use its vectors. The arithmetic is the single env's (`Surrogate::advance`) in its order.
    #[inline(always)]
    fn advance_blocks(&self, states: &mut [f64], voltages: &[f64], refused: &mut [Refusal]) {
        let s = &*self.surrogate;
        let batch = BatchModel::with_plan(s.model(), &self.plan);
        let Layout { len: l, ref gather, ref lines, ref volts } = self.layout;
        let domain = s.domain();
        let (gu, ou) = self.plan.input_coefficients(0);
        let out: [(f64, f64); STATE] = std::array::from_fn(|c| self.plan.output_coefficients(c));
        let mut block = batch.block::<LANES>();
        for ((states, voltages), refused) in
            states.chunks_mut(LANES * l).zip(voltages.chunks(LANES)).zip(refused.chunks_mut(LANES))
        {
            let lanes = voltages.len();
            // Spare lanes of a last, partial block compute on zeros and are never written back.
            let mut v = [0.0; LANES];
            v[..lanes].copy_from_slice(voltages);
            let mut held = [0.0; LANES];
            for i in 0..LANES {
                held[i] = gu * v[i] + ou;
            }
            for (row, &at) in block.x.iter_mut().zip(gather) {
                if at == HELD {
                    *row = held;
                } else {
                    for (lane, state) in states.chunks_exact(l).enumerate() {
                        row[lane] = state[at];
                    }
                }
            }
            batch.predict::<LANES, true>(&mut block);
            let mut next = [[0.0; LANES]; STATE];
            // In the domain: the voltage, then every prediction finite and within its bounds
            // (NaN fails every comparison).
            let mut inside = [true; LANES];
            for i in 0..LANES {
                inside[i] = domain.voltage_low <= v[i] && v[i] <= domain.voltage_high;
            }
            for c in 0..STATE {
                let ((g, o), y, (lo, hi)) = (out[c], &block.y[c], (domain.state_low[c], domain.state_high[c]));
                for i in 0..LANES {
                    next[c][i] = (y[i] - o) / g;
                    inside[i] &= lo <= next[c][i] && next[c][i] <= hi && next[c][i].abs() < f64::INFINITY;
                }
            }
            for (lane, (state, r)) in states.chunks_exact_mut(l).zip(refused.iter_mut()).enumerate() {
                if !inside[lane] {
                    // The single env's checks in its order, for its words: the voltage, then
                    // the prediction.
                    let prediction: State = std::array::from_fn(|c| next[c][lane]);
                    let exit = domain.check_voltage(v[lane]).or_else(|| domain.check_state(&prediction));
                    *r = refusal(&exit.expect("a lane outside the domain fails one of its checks"));
                    continue;
                }
                *r = Refusal::NONE;
                // `Surrogate::shift`: the newest values in front, the rest one place on.
                if volts.len() > 1 {
                    state.copy_within(volts.start..volts.end - 1, volts.start + 1);
                }
                if let Some(v0) = state.get_mut(volts.start) {
                    *v0 = held[lane];
                }
                if lines.len() > STATE {
                    state.copy_within(lines.start..lines.end - STATE, lines.start + STATE);
                }
                if !lines.is_empty() {
                    for c in 0..STATE {
                        state[lines.start + c] = block.y[c][lane];
                    }
                }
                for c in 0..STATE {
                    state[c] = next[c][lane];
                }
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
