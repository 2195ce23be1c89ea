//! One episode of the learned-model environment: `servo-env`'s rules around a [`Surrogate`].

use crate::domain::DomainExit;
use crate::ensemble::{Ensemble, EnsembleScratch};
use crate::surrogate::{Scratch, Surrogate, SurrogateError, STATE};
use servo_env::start::{draw_start, RandomBits, START_DRAWS};
use servo_env::{EnvConfig, EnvError};
use servo_plant::State;
use std::sync::Arc;

/// What one step of the surrogate env produced.
#[derive(Debug, Clone, PartialEq)]
pub struct SurrogateTransition {
    /// Observed state after the step (unchanged when the step left the domain).
    pub state: State,
    /// 0 for a step refused for leaving the domain.
    pub reward: f64,
    /// A termination limit was exceeded.
    pub terminated: bool,
    /// Voltage the amplifier applied, after the controller and the saturation [V].
    pub voltage: f64,
    /// Simulated time at the end of the step [s] (unchanged when refused).
    pub time: f64,
    /// The step left the model's domain: the episode ends (truncated) and nothing moved.
    pub out_of_domain: Option<DomainExit>,
    /// The ensemble's disagreement on this step ([`Ensemble::advance`]; 0 for one model, and
    /// for a refused step).
    pub uncertainty: f64,
    /// `uncertainty` is above the env's limit: the episode ends (truncated) after this step,
    /// which did happen.
    pub too_uncertain: bool,
}

/// The learned-model env: the same saturation, LSVF option, termination and rewards as
/// [`servo_env::EnvCore`] (through the same [`EnvConfig`] rules), with the plant replaced by a
/// NARX model in free run. `config.substeps` is unused: the model steps once per sample period,
/// the period it was trained at.
#[derive(Debug, Clone)]
pub struct SurrogateEnvCore {
    model: Model,
    config: EnvConfig,
    /// Uncertainty above which a step truncates the episode (`f64::INFINITY`: never).
    uncertainty_limit: f64,
    state: Vec<f64>,
    /// Simulated time since reset [s].
    time: f64,
    /// No episode started yet: `step` is refused until a reset (Gymnasium's rule).
    needs_reset: bool,
}

/// What the env steps: one model (its own path, as fast as before ensembles existed) or an
/// ensemble's consensus.
#[derive(Debug, Clone)]
enum Model {
    One(Arc<Surrogate>, Scratch),
    Many(Arc<Ensemble>, EnsembleScratch),
}

impl Model {
    fn surrogate(&self) -> &Surrogate {
        match self {
            Model::One(s, _) => s,
            Model::Many(e, _) => &e.members()[0],
        }
    }

    fn state_len(&self) -> usize {
        match self {
            Model::One(s, _) => s.state_len(),
            Model::Many(e, _) => e.state_len(),
        }
    }

    fn start(
        &self,
        observed: &State,
        dt: f64,
        past_voltage: impl Fn(&State) -> f64,
        state: &mut [f64],
    ) -> Result<(), SurrogateError> {
        match self {
            Model::One(s, _) => s.start(observed, dt, past_voltage, state),
            Model::Many(e, _) => e.start(observed, dt, past_voltage, state),
        }
    }

    fn start_from_history(&self, y: &[State], u: &[f64], state: &mut [f64]) -> Result<(), SurrogateError> {
        match self {
            Model::One(s, _) => s.start_from_history(y, u, state),
            Model::Many(e, _) => e.start_from_history(y, u, state),
        }
    }

    /// One step; the uncertainty (0 for one model).
    #[inline]
    fn advance(&mut self, state: &mut [f64], voltage: f64) -> Result<f64, DomainExit> {
        match self {
            Model::One(s, scratch) => s.advance(state, voltage, scratch).map(|()| 0.0),
            Model::Many(e, scratch) => e.advance(state, voltage, scratch),
        }
    }
}

impl SurrogateEnvCore {
    /// Rejects an invalid `config`, and a surrogate whose domain does not hold the box random
    /// starts are drawn from ([`Surrogate::check_start_box`]).
    pub fn new(surrogate: Arc<Surrogate>, config: EnvConfig) -> Result<Self, SurrogateError> {
        config.validate()?;
        surrogate.check_start_box()?;
        let scratch = surrogate.scratch();
        Ok(Self::with_model(Model::One(surrogate, scratch), config, f64::INFINITY))
    }

    fn with_model(model: Model, config: EnvConfig, uncertainty_limit: f64) -> Self {
        let state = vec![0.0; model.state_len()];
        SurrogateEnvCore { model, config, uncertainty_limit, state, time: 0.0, needs_reset: true }
    }

    /// The env on an ensemble's consensus ([`Ensemble`]), truncating an episode at the first step
    /// whose uncertainty exceeds `uncertainty_limit` (a fraction of the training span;
    /// `f64::INFINITY`: never; NaN or negative is rejected). A one-member ensemble is stepped as
    /// that member alone ([`Self::new`]'s path).
    pub fn with_ensemble(
        ensemble: Arc<Ensemble>,
        config: EnvConfig,
        uncertainty_limit: f64,
    ) -> Result<Self, SurrogateError> {
        config.validate()?;
        if uncertainty_limit.is_nan() || uncertainty_limit < 0.0 {
            return Err(SurrogateError::UncertaintyLimit(uncertainty_limit));
        }
        ensemble.check_start_box()?;
        let model = match ensemble.members() {
            // One member: its own path, bit for bit the single model and as fast.
            [only] => Model::One(Arc::new(only.clone()), only.scratch()),
            _ => Model::Many(ensemble.clone(), ensemble.scratch()),
        };
        Ok(Self::with_model(model, config, uncertainty_limit))
    }

    /// `true` until the first reset: a `step` then is [`EnvError::NeedsReset`].
    pub fn needs_reset(&self) -> bool {
        self.needs_reset
    }

    /// The model (the first member of an ensemble).
    pub fn surrogate(&self) -> &Surrogate {
        self.model.surrogate()
    }

    /// Models stepped together: 1, or an ensemble's members.
    pub fn n_members(&self) -> usize {
        match &self.model {
            Model::One(..) => 1,
            Model::Many(e, _) => e.members().len(),
        }
    }

    pub fn uncertainty_limit(&self) -> f64 {
        self.uncertainty_limit
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The observed state `[x m, x_dot m/s, theta rad, theta_dot rad/s]`.
    pub fn state(&self) -> State {
        self.state[..STATE].try_into().expect("four observed values")
    }

    /// The whole episode state, delay lines included (layout in [`Surrogate`]'s docs).
    pub fn delay_lines(&self) -> &[f64] {
        &self.state
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    /// Start an episode at `observed` (time 0), the delay lines filled as [`Surrogate::start`]
    /// says, the past voltages the env's LSVF would have applied (0 without one). Rejected (the
    /// episode unchanged) when not finite or outside the model's domain.
    pub fn reset(&mut self, observed: State) -> Result<(), SurrogateError> {
        if observed.iter().any(|v| !v.is_finite()) {
            return Err(EnvError::NonFiniteState(observed).into());
        }
        let config = self.config;
        // `start` checks before it writes: a rejected start leaves the episode as it was.
        self.model.start(&observed, config.dt, |s| config.applied_voltage(s, 0.0), &mut self.state)?;
        self.time = 0.0;
        self.needs_reset = false;
        Ok(())
    }

    /// Start an episode at a random state drawn from `rng` ([`draw_start`], the true env's
    /// starts); returns it. Inside the domain by [`Surrogate::check_start_box`].
    pub fn reset_random(&mut self, rng: &mut impl RandomBits) -> Result<State, SurrogateError> {
        let state = draw_start(rng);
        self.reset(state)?;
        Ok(state)
    }

    /// 64-bit outputs [`Self::reset_random`] draws (one per state).
    pub fn start_draws(&self) -> usize {
        START_DRAWS
    }

    /// Start an episode from recorded data (see [`Surrogate::start_from_history`]).
    pub fn reset_from_history(&mut self, y: &[State], u: &[f64]) -> Result<(), SurrogateError> {
        self.model.start_from_history(y, u, &mut self.state)?;
        self.time = 0.0;
        self.needs_reset = false;
        Ok(())
    }

    /// Restore a whole episode state, time and reset flag exactly (for unpickling mid-episode).
    pub fn restore(&mut self, state: &[f64], time: f64, needs_reset: bool) -> Result<(), SurrogateError> {
        if state.len() != self.state.len() {
            return Err(EnvError::StateLength { expected: self.state.len(), got: state.len() }.into());
        }
        if state.iter().any(|v| !v.is_finite()) {
            return Err(SurrogateError::History { field: "state", why: "the episode state must be finite".into() });
        }
        if !time.is_finite() {
            return Err(EnvError::NonFiniteTime(time).into());
        }
        self.state.copy_from_slice(state);
        self.time = time;
        self.needs_reset = needs_reset;
        Ok(())
    }

    /// Advance one sample period. A step before the first reset, or with a non-finite action, is
    /// rejected and leaves everything unchanged; a step whose voltage or prediction leaves the domain is refused (state and time
    /// unchanged, reward 0) and reported in `out_of_domain`.
    #[inline]
    pub fn step(&mut self, action: f64) -> Result<SurrogateTransition, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset);
        }
        if !action.is_finite() {
            return Err(EnvError::NonFiniteAction(action));
        }
        let observed = self.state();
        let c = self.config;
        let voltage = c.applied_voltage(&observed, action);
        match self.model.advance(&mut self.state, voltage) {
            Ok(uncertainty) => {
                self.time += c.dt;
                let state = self.state();
                let (reward, terminated) = c.outcome(&state, voltage);
                Ok(SurrogateTransition {
                    state,
                    reward,
                    terminated,
                    voltage,
                    time: self.time,
                    out_of_domain: None,
                    uncertainty,
                    too_uncertain: uncertainty > self.uncertainty_limit,
                })
            }
            Err(exit) => Ok(SurrogateTransition {
                state: observed,
                reward: 0.0,
                terminated: false,
                voltage,
                time: self.time,
                out_of_domain: Some(exit),
                uncertainty: 0.0,
                too_uncertain: false,
            }),
        }
    }
}
