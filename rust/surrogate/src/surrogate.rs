//! A NARX model as the plant's stand-in: its delay lines as a flat state, one step at a time.

use crate::domain::{Domain, DomainExit, STATE_NAMES, STATE_UNITS};
use crate::layers::{Forward, Layers};
use servo_env::{EnvError, START_HALF_WIDTH};
use servo_narx::{NarxError, NarxModel, Source};
use servo_plant::State;
use std::fmt;

/// A model that cannot stand in for the pendulum, or a bad start; every variant names its field
/// ([`SurrogateError::field`]).
#[derive(Debug, Clone, PartialEq)]
pub enum SurrogateError {
    /// The model's parts disagree (a corrupt file, say).
    Inconsistent(NarxError),
    /// The model is not one of this plant: 1 input (the voltage) and 4 outputs, input lag >= 1.
    NotThePlant { field: &'static str, why: String },
    /// The domain margin is negative or NaN.
    Margin(f64),
    /// The ensemble's uncertainty limit is negative or NaN.
    UncertaintyLimit(f64),
    /// A recorded history (`field` `y` or `u`) or a restored episode state (`state`) that does
    /// not fit the model.
    History { field: &'static str, why: String },
    /// A start outside the model's domain.
    StartOutside(DomainExit),
    /// The domain does not hold the box random starts are drawn from (`+-half_width` in every
    /// state [m, m/s, rad, rad/s]); `outside` lists the states it misses.
    StartBox { outside: Vec<usize>, domain: Domain, half_width: f64 },
    /// The env's own rules rejected a configuration, action or state.
    Env(EnvError),
}

impl SurrogateError {
    /// The argument, model part or state the error is about.
    pub fn field(&self) -> &'static str {
        match self {
            SurrogateError::Inconsistent(e) => e.field(),
            SurrogateError::NotThePlant { field, .. } | SurrogateError::History { field, .. } => field,
            SurrogateError::Margin(_) => "domain_margin",
            SurrogateError::UncertaintyLimit(_) => "uncertainty_limit",
            SurrogateError::StartOutside(exit) => exit.field(),
            SurrogateError::StartBox { outside, .. } => STATE_NAMES[outside[0]],
            SurrogateError::Env(e) => e.field(),
        }
    }
}

impl From<EnvError> for SurrogateError {
    fn from(e: EnvError) -> Self {
        SurrogateError::Env(e)
    }
}

impl fmt::Display for SurrogateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SurrogateError::Inconsistent(e) => write!(f, "the model is inconsistent: {e}"),
            SurrogateError::NotThePlant { why, .. } | SurrogateError::History { why, .. } => f.write_str(why),
            SurrogateError::Margin(m) => write!(f, "domain margin must be a non-negative fraction, got {m}"),
            SurrogateError::UncertaintyLimit(v) => {
                write!(f, "uncertainty limit must be a non-negative fraction of the training span (or inf), got {v}")
            }
            SurrogateError::StartOutside(exit) => write!(f, "the start is outside the model's domain: {exit}"),
            SurrogateError::StartBox { outside, domain, half_width } => {
                let which: Vec<String> = outside
                    .iter()
                    .map(|&c| {
                        let (lo, hi) = (domain.state_low[c], domain.state_high[c]);
                        format!("{} in [{lo:.4}, {hi:.4}] {}", STATE_NAMES[c], STATE_UNITS[c])
                    })
                    .collect();
                write!(
                    f,
                    "the model's domain ({}, margin {}) does not hold the starting box +-{half_width}: it was \
                     trained on too narrow data; collect wider data or raise domain_margin",
                    which.join(", "),
                    domain.margin
                )
            }
            SurrogateError::Env(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for SurrogateError {}

/// A trained NARX model checked to be a surrogate of the pendulum (one input, the voltage [V];
/// four outputs, the state `[x m, x_dot m/s, theta rad, theta_dot rad/s]`), with its domain.
///
/// # The state of a surrogate episode
///
/// `state_len()` consecutive `f64`s:
/// 1. `[0..4]`: the observed state `y(k)` in physical units (what the LSVF, the termination, the
///    reward and the observation read; the contract of `servo-vector`'s `Dynamics`);
/// 2. `4 * output_depth` values: the **normalised** outputs `y(k), y(k-1), ...` (mapminmax units);
/// 3. `input_depth - 1` values: the normalised past voltages `u(k-1), u(k-2), ...`.
///
/// The delay lines hold the network's own normalised outputs, not the physical state mapped
/// back, so a surrogate episode repeats [`NarxModel::simulate`] bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct Surrogate {
    model: NarxModel,
    domain: Domain,
    /// Rows of past outputs the regressors read (the largest output lag).
    output_depth: usize,
    /// Voltages the regressors read, the held one included (the input lag).
    input_depth: usize,
    sources: Vec<Source>,
    /// The network and its scalings laid out for one step (built from `model`).
    layers: Layers,
    /// The hidden layer's `tanh`: `servo_narx::tanh::tanh` (whose bits the vector env's SIMD
    /// lanes reproduce) instead of `libm`'s.
    portable_tanh: bool,
    /// The instruction set [`Self::predict`]'s network runs in (the CPU's widest).
    simd: servo_simd::Simd,
}

/// The observed state's length.
pub const STATE: usize = 4;

impl Surrogate {
    /// Check `model` and fix its domain: the training range of every state and of the voltage,
    /// widened by `margin` times its span on each side (`f64::INFINITY`: only non-finite values
    /// leave it).
    pub fn new(model: NarxModel, margin: f64) -> Result<Self, SurrogateError> {
        model.validate().map_err(SurrogateError::Inconsistent)?;
        if model.n_inputs != 1 || model.n_outputs != STATE {
            let field = if model.n_inputs != 1 { "n_inputs" } else { "n_outputs" };
            return Err(SurrogateError::NotThePlant {
                field,
                why: format!(
                    "a surrogate of the servo pendulum maps 1 input (the voltage, V) to 4 outputs (x, x_dot, theta, \
                 theta_dot); this model has {} input(s) and {} output(s)",
                    model.n_inputs, model.n_outputs
                ),
            });
        }
        if model.lags.input == 0 {
            return Err(SurrogateError::NotThePlant {
                field: "input_lags",
                why: "the model's input lag is 0: its predictions do not depend on the voltage, so it cannot be driven"
                    .into(),
            });
        }
        if margin.is_nan() || margin < 0.0 {
            return Err(SurrogateError::Margin(margin));
        }
        let domain = Domain::of(&model, margin);
        let output_depth = model.lags.output.iter().copied().max().unwrap_or(0);
        let input_depth = model.lags.input;
        let sources = model.lags.sources(1);
        let layers = Layers::new(&model, &sources, output_depth);
        let simd = servo_simd::Simd::detect();
        Ok(Surrogate { model, domain, output_depth, input_depth, sources, layers, portable_tanh: false, simd })
    }

    /// This surrogate with the portable `tanh` (`true`) or `libm`'s (`false`, the default, with
    /// which an episode is [`NarxModel::simulate`] bit for bit). The vector env always uses the
    /// portable one; the two `tanh`s differ by at most 5.6e-16 per value.
    pub fn with_portable_tanh(mut self, portable: bool) -> Self {
        self.portable_tanh = portable;
        self
    }

    pub fn portable_tanh(&self) -> bool {
        self.portable_tanh
    }

    /// Rejects a domain that does not hold the box random starts are drawn from
    /// ([`START_HALF_WIDTH`] in every state): the default starts of a surrogate env would fail.
    pub fn check_start_box(&self) -> Result<(), SurrogateError> {
        let (d, h) = (&self.domain, START_HALF_WIDTH);
        let outside: Vec<usize> = (0..STATE).filter(|&c| !(d.state_low[c] <= -h && h <= d.state_high[c])).collect();
        if outside.is_empty() {
            return Ok(());
        }
        Err(SurrogateError::StartBox { outside, domain: d.clone(), half_width: h })
    }

    pub fn model(&self) -> &NarxModel {
        &self.model
    }

    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// Past samples an episode needs to start from recorded data: the largest lag (at least 1,
    /// the current state).
    pub fn history_len(&self) -> usize {
        self.output_depth.max(self.input_depth).max(1)
    }

    /// `f64`s per episode state (see the type's docs).
    pub fn state_len(&self) -> usize {
        STATE + STATE * self.output_depth + self.input_depth - 1
    }

    fn norm_y(&self, c: usize, v: f64) -> f64 {
        self.model.output_map.apply(c, v)
    }

    /// `observed` [m, m/s, rad, rad/s] in the network's normalised units (the delay lines').
    pub fn normalise_state(&self, observed: &State) -> State {
        std::array::from_fn(|c| self.norm_y(c, observed[c]))
    }

    fn norm_u(&self, v: f64) -> f64 {
        self.layers.normalise_voltage(v)
    }

    /// Fill `state` from recorded data: `y` the last `history_len()` states (oldest first, the
    /// current one last) and `u` the `history_len() - 1` voltages [V] applied between them
    /// (`u[i]` drove `y[i]` to `y[i + 1]`).
    pub fn start_from_history(&self, y: &[State], u: &[f64], state: &mut [f64]) -> Result<(), SurrogateError> {
        check_history(self.history_len(), y, u)?;
        self.fill(|i| y[i], |i| u[i], state)
    }

    /// [`Self::start_from_history`] with the history given by `y_at(i)`, `i < history_len()`, and
    /// `u_at(i)`, `i < history_len() - 1`: everything is checked before `state` is written, so a
    /// rejected start leaves it as it was.
    fn fill(
        &self,
        y_at: impl Fn(usize) -> State,
        u_at: impl Fn(usize) -> f64,
        state: &mut [f64],
    ) -> Result<(), SurrogateError> {
        let n = self.history_len();
        let y_finite = (0..n).all(|i| y_at(i).iter().all(|v| v.is_finite()));
        if !y_finite || !(0..n - 1).all(|i| u_at(i).is_finite()) {
            let field = if y_finite { "u" } else { "y" };
            return Err(SurrogateError::History { field, why: "the history contains NaN or infinite values".into() });
        }
        let current = y_at(n - 1);
        if let Some(exit) = self.domain.check_state(&current) {
            return Err(SurrogateError::StartOutside(exit));
        }
        assert_eq!(state.len(), self.state_len(), "state buffer of state_len() values");
        state[..STATE].copy_from_slice(&current);
        let (lines, volts) = state[STATE..].split_at_mut(STATE * self.output_depth);
        for (d, row) in lines.chunks_exact_mut(STATE).enumerate() {
            let past = y_at(n - 1 - d);
            for c in 0..STATE {
                row[c] = self.norm_y(c, past[c]);
            }
        }
        for (d, v) in volts.iter_mut().enumerate() {
            *v = self.norm_u(u_at(n - 2 - d));
        }
        Ok(())
    }

    /// Fill `state` from one observed state: the past states extrapolated back at the current
    /// velocities (`x(k-j) = x(k) - j dt x_dot(k)`, the same for `theta`; velocities held), so
    /// positions and velocities stay consistent in the lines, and the past voltages given by
    /// `past_voltage` at each extrapolated state (the env passes its LSVF voltage, or 0).
    /// A model with lags 1 reads none of it. A rejected start leaves `state` as it was.
    pub fn start(
        &self,
        observed: &State,
        dt: f64,
        past_voltage: impl Fn(&State) -> f64,
        state: &mut [f64],
    ) -> Result<(), SurrogateError> {
        let n = self.history_len();
        // History row i (oldest first) is j = n - 1 - i periods back; computed where it is read,
        // so a start allocates nothing.
        let y_at = |i: usize| -> State {
            let t = (n - 1 - i) as f64 * dt;
            [observed[0] - t * observed[1], observed[1], observed[2] - t * observed[3], observed[3]]
        };
        self.fill(y_at, |i| past_voltage(&y_at(i)), state)
    }

    /// The network's regressors (normalised, in regressor order) for the step from `state` with
    /// `voltage` [V] held, into `x` (one value per regressor).
    #[inline]
    pub fn regressors(&self, state: &[f64], voltage: f64, x: &mut [f64]) {
        debug_assert_eq!(state.len(), self.state_len());
        self.layers.regressors(state, voltage, x);
    }

    /// Predict the next observed state from `state` with `voltage` [V] held over the period, into
    /// `next` (normalised outputs into `next_normalised`). `scratch` needs [`Self::scratch`].
    #[inline]
    pub fn predict(
        &self,
        state: &[f64],
        voltage: f64,
        scratch: &mut Scratch,
        next: &mut State,
        next_normalised: &mut State,
    ) {
        self.regressors(state, voltage, &mut scratch.x);
        let forward = Forward { layers: &self.layers, x: &scratch.x, a: &mut scratch.a, portable: self.portable_tanh };
        *next_normalised = servo_simd::dispatch(self.simd, forward);
        if self.model.increment {
            let lines = &state[STATE..STATE + STATE * self.output_depth];
            for (o, last) in next_normalised.iter_mut().zip(&lines[..STATE]) {
                *o += last;
            }
        }
        for c in 0..STATE {
            next[c] = self.layers.physical(c, next_normalised[c]);
        }
    }

    /// Move `state` on to the prediction `next` (`next_normalised` its normalised values) made
    /// with `voltage` [V] held.
    #[inline]
    pub fn shift(&self, state: &mut [f64], voltage: f64, next: &State, next_normalised: &State) {
        state[..STATE].copy_from_slice(next);
        let (lines, volts) = state[STATE..].split_at_mut(STATE * self.output_depth);
        if !lines.is_empty() {
            lines.copy_within(..lines.len() - STATE, STATE);
            lines[..STATE].copy_from_slice(next_normalised);
        }
        if !volts.is_empty() {
            volts.copy_within(..volts.len() - 1, 1);
            volts[0] = self.norm_u(voltage);
        }
    }

    /// One step: predict, check the prediction (and the voltage) against the domain, and move
    /// `state` on only if both are inside. On an exit `state` is unchanged.
    #[inline]
    pub fn advance(&self, state: &mut [f64], voltage: f64, scratch: &mut Scratch) -> Result<(), DomainExit> {
        if let Some(exit) = self.domain.check_voltage(voltage) {
            return Err(exit);
        }
        let (mut next, mut normalised) = ([0.0; STATE], [0.0; STATE]);
        self.predict(state, voltage, scratch, &mut next, &mut normalised);
        if let Some(exit) = self.domain.check_state(&next) {
            return Err(exit);
        }
        self.shift(state, voltage, &next, &normalised);
        Ok(())
    }

    /// Buffers for [`Self::predict`].
    pub fn scratch(&self) -> Scratch {
        Scratch { x: vec![0.0; self.sources.len()], a: vec![0.0; self.layers.activations_len()] }
    }
}

/// A recorded start must hold the last `n` states and the `n - 1` voltages between them.
pub(crate) fn check_history(n: usize, y: &[State], u: &[f64]) -> Result<(), SurrogateError> {
    if y.len() == n && u.len() == n - 1 {
        return Ok(());
    }
    let field = if y.len() != n { "y" } else { "u" };
    Err(SurrogateError::History {
        field,
        why: format!(
            "this model needs the last {n} state(s) and the {} voltage(s) between them, got {} and {}",
            n - 1,
            y.len(),
            u.len()
        ),
    })
}

/// Regressor and hidden-activation buffers of one prediction.
#[derive(Debug, Clone, PartialEq)]
pub struct Scratch {
    x: Vec<f64>,
    a: Vec<f64>,
}
