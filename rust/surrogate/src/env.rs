//! One episode of the learned-model environment: `servo-env`'s rules around a [`Surrogate`].

use crate::domain::DomainExit;
use crate::surrogate::{Scratch, Surrogate, SurrogateError, STATE};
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
}

/// The learned-model env: the same saturation, LSVF option, termination and rewards as
/// [`servo_env::EnvCore`] (through the same [`EnvConfig`] rules), with the plant replaced by a
/// NARX model in free run. `config.substeps` is unused: the model steps once per sample period,
/// the period it was trained at.
#[derive(Debug, Clone)]
pub struct SurrogateEnvCore {
    surrogate: Arc<Surrogate>,
    config: EnvConfig,
    state: Vec<f64>,
    /// Simulated time since reset [s].
    time: f64,
    scratch: Scratch,
}

fn invalid(e: SurrogateError) -> EnvError {
    EnvError::InvalidConfig(e.0)
}

impl SurrogateEnvCore {
    pub fn new(surrogate: Arc<Surrogate>, config: EnvConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let state = vec![0.0; surrogate.state_len()];
        let scratch = surrogate.scratch();
        Ok(SurrogateEnvCore { surrogate, config, state, time: 0.0, scratch })
    }

    pub fn surrogate(&self) -> &Surrogate {
        &self.surrogate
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
    pub fn reset(&mut self, observed: State) -> Result<(), EnvError> {
        if observed.iter().any(|v| !v.is_finite()) {
            return Err(EnvError::NonFiniteState(observed));
        }
        let mut fresh = vec![0.0; self.state.len()];
        let config = self.config;
        self.surrogate.start(&observed, config.dt, |s| config.applied_voltage(s, 0.0), &mut fresh).map_err(invalid)?;
        self.state = fresh;
        self.time = 0.0;
        Ok(())
    }

    /// Start an episode from recorded data (see [`Surrogate::start_from_history`]).
    pub fn reset_from_history(&mut self, y: &[State], u: &[f64]) -> Result<(), EnvError> {
        let mut fresh = vec![0.0; self.state.len()];
        self.surrogate.start_from_history(y, u, &mut fresh).map_err(invalid)?;
        self.state = fresh;
        self.time = 0.0;
        Ok(())
    }

    /// Restore a whole episode state and time exactly (for unpickling mid-episode).
    pub fn restore(&mut self, state: &[f64], time: f64) -> Result<(), EnvError> {
        if state.len() != self.state.len() {
            return Err(EnvError::InvalidConfig(format!(
                "this model's episode state has {} values, got {}",
                self.state.len(),
                state.len()
            )));
        }
        if state.iter().any(|v| !v.is_finite()) || !time.is_finite() {
            return Err(EnvError::InvalidConfig("the episode state and time must be finite".into()));
        }
        self.state.copy_from_slice(state);
        self.time = time;
        Ok(())
    }

    /// Advance one sample period. A non-finite action is rejected and leaves everything
    /// unchanged; a step whose voltage or prediction leaves the domain is refused (state and time
    /// unchanged, reward 0) and reported in `out_of_domain`.
    #[inline]
    pub fn step(&mut self, action: f64) -> Result<SurrogateTransition, EnvError> {
        if !action.is_finite() {
            return Err(EnvError::NonFiniteAction(action));
        }
        let observed = self.state();
        let c = self.config;
        let voltage = c.applied_voltage(&observed, action);
        match self.surrogate.advance(&mut self.state, voltage, &mut self.scratch) {
            Ok(()) => {
                self.time += c.dt;
                let state = self.state();
                let (reward, terminated) = c.outcome(&state, voltage);
                Ok(SurrogateTransition { state, reward, terminated, voltage, time: self.time, out_of_domain: None })
            }
            Err(exit) => Ok(SurrogateTransition {
                state: observed,
                reward: 0.0,
                terminated: false,
                voltage,
                time: self.time,
                out_of_domain: Some(exit),
            }),
        }
    }
}
