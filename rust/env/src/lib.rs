//! # servo-env
//!
//! One episode of the servo pendulum as an RL environment, free of any Python: the amplifier's
//! saturation, the optional LSVF inner loop, termination at the track and angle limits, and the
//! reward modes. The Gymnasium env and the closed-loop data collector are both thin drivers of
//! [`EnvCore`], so they cannot disagree about what a step is.

pub mod start;

use servo_control::{lsvf_voltage, Gain};
use servo_plant::{Plant, State, PRESETS};
pub use servo_rig::{RigConfig, RigError, RigState};
use start::{draw_start, RandomBits, START_DRAWS};
use std::fmt;

/// Reward per step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reward {
    /// +1 for every step, the terminating one included (CartPole's convention).
    Alive,
    /// `1 - cost` in [0, 1], `cost = 0.25 (x/x_limit)^2 + 0.5 (theta/theta_limit)^2 + 0.25 (V/max_voltage)^2`
    /// with each ratio clipped to [-1, 1]: an alive bonus less a bounded state/voltage penalty.
    Quadratic,
}

impl std::str::FromStr for Reward {
    type Err = EnvError;

    fn from_str(name: &str) -> Result<Self, EnvError> {
        match name {
            "alive" => Ok(Reward::Alive),
            "quadratic" => Ok(Reward::Quadratic),
            _ => Err(EnvError::Unknown { field: "reward", got: name.into(), known: &["alive", "quadratic"] }),
        }
    }
}

impl Reward {
    /// The mode by name, `None` for an unknown one (the error, naming the known ones, is
    /// [`str::parse`]'s).
    pub fn parse(name: &str) -> Option<Reward> {
        name.parse().ok()
    }

    pub fn name(self) -> &'static str {
        match self {
            Reward::Alive => "alive",
            Reward::Quadratic => "quadratic",
        }
    }
}

/// Everything about an episode except the plant's physics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvConfig {
    /// Sample (control) period [s]; the voltage is held over it.
    pub dt: f64,
    /// RK4 steps per sample period.
    pub substeps: u32,
    /// Amplifier limit [V]: the applied voltage is clipped to +-this (may be infinite).
    pub max_voltage: f64,
    /// Terminate when `|x|` exceeds this [m] (may be infinite).
    pub x_limit: f64,
    /// Terminate when `|theta|` exceeds this [rad] (may be infinite).
    pub theta_limit: f64,
    /// LSVF inner loop: when set, the action is an excitation voltage added to `-K s`.
    pub controller: Option<Gain>,
    pub reward: Reward,
}

/// The one place the episode defaults are written: the Python envs, the collector and the
/// binding read them from here (`servo_pendulum._native.EnvConfig()`). The voltage and track
/// limits are the default preset's (the paper's rig).
impl Default for EnvConfig {
    fn default() -> Self {
        let rig = &PRESETS[0];
        EnvConfig {
            dt: 0.01,
            substeps: 2,
            max_voltage: rig.max_voltage,
            x_limit: rig.x_limit,
            theta_limit: 0.21,
            controller: None,
            reward: Reward::Alive,
        }
    }
}

/// A rejected configuration, action or state. Every variant names what was wrong
/// ([`EnvError::field`]) and `Display` says the value, the bound and the unit.
#[derive(Debug, Clone, PartialEq)]
pub enum EnvError {
    /// A configuration number outside its range: `field` (in `unit`, empty when it has none)
    /// must be `bound`, got `value`.
    OutOfRange {
        field: &'static str,
        unit: &'static str,
        bound: &'static str,
        value: f64,
    },
    /// A per-state setting (`field` of state `index`, in that state's unit) outside its range.
    StateSetting {
        field: &'static str,
        index: usize,
        bound: &'static str,
        value: f64,
    },
    /// An LSVF gain with a NaN or infinite entry [V/m, V s/m, V/rad, V s/rad].
    NonFiniteGain(Gain),
    NonFiniteAction(f64),
    NonFiniteState(State),
    /// An episode state of the wrong length (restoring a pickled episode).
    StateLength {
        expected: usize,
        got: usize,
    },
    /// A restored episode time [s] that is not finite.
    NonFiniteTime(f64),
    /// `step` before the first `reset`.
    NeedsReset,
    /// The RK4 step `dt / substeps` [s] is too long for the plant's fastest damping rate
    /// (`rate` [1/s], [`Plant::fastest_rate`]): the integration would diverge to NaN.
    Stiff {
        dt: f64,
        substeps: u32,
        rate: f64,
        needed: f64,
    },
    /// An option given by name (`field`) is none of `known`.
    Unknown {
        field: &'static str,
        got: String,
        known: &'static [&'static str],
    },
    /// A rig setting out of range (`servo_rig`), or a rig given where it cannot act.
    Rig(RigError),
}

impl From<RigError> for EnvError {
    fn from(e: RigError) -> Self {
        EnvError::Rig(e)
    }
}

/// `"a", "b" or "c"`: the names an option accepts, for messages.
pub fn one_of(known: &[&str]) -> String {
    let quoted: Vec<String> = known.iter().map(|k| format!("{k:?}")).collect();
    match quoted.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

/// Random starts are uniform in `[-START_HALF_WIDTH, START_HALF_WIDTH]` per state (SI units:
/// m, m/s, rad, rad/s), the single envs' and the batch's alike.
pub const START_HALF_WIDTH: f64 = 0.05;

/// The states' names and units, in state order, for messages.
pub const STATE_NAMES: [&str; 4] = ["x", "x_dot", "theta", "theta_dot"];
pub const STATE_UNITS: [&str; 4] = ["m", "m/s", "rad", "rad/s"];

impl EnvError {
    /// The configuration field, argument or state the error is about.
    pub fn field(&self) -> &'static str {
        match self {
            EnvError::OutOfRange { field, .. } | EnvError::StateSetting { field, .. } => field,
            EnvError::NonFiniteGain(_) => "gain",
            EnvError::NonFiniteAction(_) => "action",
            EnvError::NonFiniteState(_) | EnvError::StateLength { .. } => "state",
            EnvError::NonFiniteTime(_) => "time",
            EnvError::NeedsReset => "reset",
            EnvError::Stiff { .. } => "substeps",
            EnvError::Unknown { field, .. } => field,
            EnvError::Rig(e) => e.field(),
        }
    }
}

impl fmt::Display for EnvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EnvError::OutOfRange { field, unit: "", bound, value } => write!(f, "{field} must be {bound}, got {value}"),
            EnvError::OutOfRange { field, unit, bound, value } => {
                write!(f, "{field} ({unit}) must be {bound}, got {value}")
            }
            EnvError::StateSetting { field, index, bound, value } => {
                write!(f, "{field} of {} ({}) must be {bound}, got {value}", STATE_NAMES[*index], STATE_UNITS[*index])
            }
            EnvError::NonFiniteGain(k) => write!(f, "LSVF gain must be finite, got {k:?}"),
            EnvError::NonFiniteAction(v) => write!(f, "action must be a finite voltage, got {v}"),
            EnvError::NonFiniteState(s) => write!(f, "state must be finite, got {s:?}"),
            EnvError::StateLength { expected, got } => {
                write!(f, "this model's episode state has {expected} values, got {got}")
            }
            EnvError::NonFiniteTime(t) => write!(f, "the episode time must be finite, got {t} s"),
            EnvError::NeedsReset => write!(f, "Cannot call env.step() before calling env.reset()"),
            EnvError::Stiff { dt, substeps, rate, needed } => write!(
                f,
                "substeps ({substeps}) too few for dt ({dt} s): RK4 steps of {:e} s diverge on this plant, whose fastest \
                 rate (damping and fall) is {rate:.4e} 1/s (steps must satisfy step * rate <= {RK4_LIMIT}); use substeps >= {needed:.0} \
                 or a shorter dt (a zero or tiny rotor inertia Jm makes the cart's drag fast, a short pendulum its fall)",
                dt / *substeps as f64
            ),
            EnvError::Unknown { field, got, known } => write!(f, "{field} must be {}, got {got:?}", one_of(known)),
            EnvError::Rig(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for EnvError {}

/// The most RK4 substeps per sample period an episode accepts (a step then takes about 2 ms).
pub const MAX_SUBSTEPS: u32 = 100_000;

impl EnvConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |field, unit, value| Err(EnvError::OutOfRange { field, unit, bound: "positive", value });
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad("dt", "s", self.dt);
        }
        if self.substeps == 0 {
            return Err(EnvError::OutOfRange { field: "substeps", unit: "", bound: "at least 1", value: 0.0 });
        }
        // Above this a single step takes seconds (RK4 steps of ~20 ns each): a hang, not a setting.
        if self.substeps > MAX_SUBSTEPS {
            return Err(EnvError::OutOfRange {
                field: "substeps",
                unit: "",
                bound: "at most 100000",
                value: self.substeps as f64,
            });
        }
        for (field, unit, v) in [
            ("max_voltage", "V", self.max_voltage),
            ("x_limit", "m", self.x_limit),
            ("theta_limit", "rad", self.theta_limit),
        ] {
            if v.is_nan() || v <= 0.0 {
                return bad(field, unit, v);
            }
        }
        if let Some(k) = self.controller {
            if k.iter().any(|v| !v.is_finite()) {
                return Err(EnvError::NonFiniteGain(k));
            }
        }
        Ok(())
    }

    /// Refuse a plant whose fastest damping mode this configuration's RK4 step cannot follow
    /// ([`Plant::fastest_rate`]; [`EnvError::Stiff`] names `substeps`).
    pub fn check_plant(&self, plant: &Plant) -> Result<(), EnvError> {
        let rate = plant.fastest_rate();
        let h = self.dt / self.substeps as f64;
        if h * rate <= RK4_LIMIT {
            Ok(())
        } else {
            let needed = (self.dt * rate / RK4_LIMIT).ceil();
            Err(EnvError::Stiff { dt: self.dt, substeps: self.substeps, rate, needed })
        }
    }

    /// The voltage the amplifier applies for `action` [V] in `state`: the LSVF output added when
    /// there is one, then the saturation at `+-max_voltage`. The one rule [`EnvCore`] and the
    /// batch of `servo-vector` both use.
    #[inline]
    pub fn applied_voltage(&self, state: &State, action: f64) -> f64 {
        let commanded = match &self.controller {
            Some(k) => action + lsvf_voltage(k, state),
            None => action,
        };
        commanded.clamp(-self.max_voltage, self.max_voltage)
    }

    /// Reward and termination of a step that applied `voltage` [V] and ended in `state`. A
    /// state that is no longer finite (the integration blew up) terminates with reward 0, never
    /// the alive bonus; [`non_finite`] tells it apart for the envs' `info`.
    #[inline]
    pub fn outcome(&self, state: &State, voltage: f64) -> (f64, bool) {
        if non_finite(state) {
            return (0.0, true);
        }
        let [x, _, theta, _] = *state;
        let terminated = !(x.abs() <= self.x_limit && theta.abs() <= self.theta_limit);
        let reward = match self.reward {
            Reward::Alive => 1.0,
            Reward::Quadratic => {
                let r = |v: f64, lim: f64| {
                    let q = if lim.is_finite() { (v / lim).clamp(-1.0, 1.0) } else { 0.0 };
                    q * q
                };
                1.0 - (0.25 * r(x, self.x_limit)
                    + 0.5 * r(theta, self.theta_limit)
                    + 0.25 * r(voltage, self.max_voltage))
            }
        };
        (reward, terminated)
    }
}

/// `h * rate` above which an explicit RK4 step diverges on a real decay rate (the stability
/// region of classic RK4 meets the negative real axis at about -2.785).
pub const RK4_LIMIT: f64 = 2.78;

/// A state with a NaN or infinite entry.
#[inline]
pub fn non_finite(state: &State) -> bool {
    state.iter().any(|v| !v.is_finite())
}

/// What one step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// State after the step.
    pub state: State,
    pub reward: f64,
    /// A limit was exceeded (or the state stopped being finite).
    pub terminated: bool,
    /// Voltage actually applied over the period, after the controller and the saturation [V].
    pub voltage: f64,
    /// Simulated time at the end of the step [s].
    pub time: f64,
    /// What the controller sees after the step: the state itself, or with a rig its measured
    /// positions and estimated velocities [m, m/s, rad, rad/s].
    pub observation: State,
}

/// One environment: the plant, its configuration, and the current state and time.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvCore {
    plant: Plant,
    config: EnvConfig,
    state: State,
    /// Simulated time since reset [s].
    time: f64,
    /// No episode started yet: `step` is refused until `reset` (Gymnasium's rule).
    needs_reset: bool,
    /// The rig around the plant, when there is one ([`EnvCore::with_rig`]).
    rig: Option<RigState>,
}

impl EnvCore {
    pub fn new(plant: Plant, config: EnvConfig) -> Result<Self, EnvError> {
        config.validate()?;
        config.check_plant(&plant)?;
        Ok(EnvCore { plant, config, state: [0.0; 4], time: 0.0, needs_reset: true, rig: None })
    }

    /// An episode on a rig (`servo_rig`): the plant gets the rig's dry friction; the LSVF inner
    /// loop, if any, acts on the rig's observation (measured positions, estimated velocities),
    /// the command passes the delay line and the amplifier's deadband, and
    /// [`EnvCore::observation`] is what the rig's controller sees while [`EnvCore::state`] stays
    /// the true state. Reward and termination are judged on the true state (the track's and the
    /// angle's limits are physical); [`Transition::voltage`] is the command sent (after the
    /// saturation), which is what a rig logs.
    pub fn with_rig(plant: Plant, config: EnvConfig, rig: RigConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let plant = plant.with_friction(rig.friction).map_err(RigError::from)?;
        let rig = RigState::new(rig, config.dt)?;
        let mut env = EnvCore::new(plant, config)?;
        env.rig = Some(rig);
        Ok(env)
    }

    /// The rig's episode state, when there is a rig.
    pub fn rig(&self) -> Option<&RigState> {
        self.rig.as_ref()
    }

    /// What the controller sees: the state, or with a rig its observation.
    #[inline]
    pub fn observation(&self) -> State {
        match &self.rig {
            Some(r) => r.observation(),
            None => self.state,
        }
    }

    /// `true` until the first [`EnvCore::reset`]: a `step` then is [`EnvError::NeedsReset`].
    pub fn needs_reset(&self) -> bool {
        self.needs_reset
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    /// Start an episode at `state` (time 0); a rig's measurement noise is seeded 0
    /// ([`EnvCore::reset_seeded`]).
    pub fn reset(&mut self, state: State) -> Result<(), EnvError> {
        self.reset_seeded(state, 0)
    }

    /// Start an episode at `state` (time 0), a rig's measurement noise seeded `noise_seed` (no
    /// effect without a rig).
    pub fn reset_seeded(&mut self, state: State, noise_seed: u64) -> Result<(), EnvError> {
        if state.iter().any(|v| !v.is_finite()) {
            return Err(EnvError::NonFiniteState(state));
        }
        self.state = state;
        self.time = 0.0;
        self.needs_reset = false;
        if let Some(rig) = &mut self.rig {
            rig.reset(&state, noise_seed);
        }
        Ok(())
    }

    /// Restore a rig's episode state ([`RigState::snapshot`]) after [`EnvCore::restore`]; a
    /// snapshot given without a rig is refused.
    pub fn restore_rig(&mut self, values: &[f64]) -> Result<(), EnvError> {
        match &mut self.rig {
            Some(r) => Ok(r.restore(values)?),
            None if values.is_empty() => Ok(()),
            None => Err(EnvError::StateLength { expected: 0, got: values.len() }),
        }
    }

    /// Start an episode at a random state drawn from `rng` ([`draw_start`]); returns it.
    /// On a rig the episode's noise seed is the generator's next draw (after the start's).
    pub fn reset_random(&mut self, rng: &mut impl RandomBits) -> Result<State, EnvError> {
        let state = draw_start(rng);
        let noise_seed = if self.rig.is_some() { rng.next_u64() } else { 0 };
        self.reset_seeded(state, noise_seed)?;
        Ok(state)
    }

    /// 64-bit outputs [`EnvCore::reset_random`] draws: the start's four, and a rig's noise seed.
    pub fn start_draws(&self) -> usize {
        START_DRAWS + usize::from(self.rig.is_some())
    }

    /// Restore a state, time and reset flag exactly (for unpickling mid-episode).
    pub fn restore(&mut self, state: State, time: f64, needs_reset: bool) -> Result<(), EnvError> {
        if !time.is_finite() {
            return Err(EnvError::NonFiniteTime(time));
        }
        self.reset(state)?;
        self.time = time;
        self.needs_reset = needs_reset;
        Ok(())
    }

    /// The voltage the controller would send for `action` [V] now (its LSVF, if any, on
    /// [`EnvCore::observation`]), after the saturation; without a rig, the voltage applied.
    #[inline]
    pub fn applied_voltage(&self, action: f64) -> f64 {
        self.config.applied_voltage(&self.observation(), action)
    }

    /// Advance one sample period. A step before the first reset, or with a non-finite action, is
    /// rejected and leaves the state unchanged.
    #[inline]
    pub fn step(&mut self, action: f64) -> Result<Transition, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset);
        }
        if !action.is_finite() {
            return Err(EnvError::NonFiniteAction(action));
        }
        let voltage = self.applied_voltage(action);
        let c = &self.config;
        let observation = match &mut self.rig {
            None => {
                self.state = self.plant.step(&self.state, voltage, c.dt, c.substeps);
                self.state
            }
            Some(rig) => {
                self.state = rig.actuate(voltage).step(&self.plant, &self.state, c.dt, c.substeps);
                rig.measure(&self.state)
            }
        };
        self.time += c.dt;
        let (reward, terminated) = c.outcome(&self.state, voltage);
        Ok(Transition { state: self.state, reward, terminated, voltage, time: self.time, observation })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use servo_plant::Params;

    fn core(config: EnvConfig) -> EnvCore {
        EnvCore::new(Plant::new(Params::PAPER).unwrap(), config).unwrap()
    }

    #[test]
    fn saturation_clips_the_applied_voltage() {
        let mut env = core(EnvConfig::default());
        env.reset([0.0; 4]).unwrap();
        assert_eq!(env.step(100.0).unwrap().voltage, 24.0);
        assert_eq!(env.step(-100.0).unwrap().voltage, -24.0);
        assert_eq!(env.step(3.5).unwrap().voltage, 3.5);
    }

    #[test]
    fn nan_action_leaves_state_and_time_unchanged() {
        let mut env = core(EnvConfig::default());
        env.reset([0.01, 0.0, 0.02, 0.0]).unwrap();
        env.step(1.0).unwrap();
        let (s, t) = (env.state(), env.time());
        assert!(matches!(env.step(f64::NAN), Err(EnvError::NonFiniteAction(_))));
        assert!(env.step(f64::INFINITY).is_err());
        assert_eq!((env.state(), env.time()), (s, t));
    }

    #[test]
    fn terminates_past_the_angle_limit_and_lsvf_holds_it_up() {
        let mut open = core(EnvConfig::default());
        open.reset([0.0, 0.0, 0.05, 0.0]).unwrap();
        let steps = (0..1000).position(|_| open.step(0.0).unwrap().terminated);
        assert!(matches!(steps, Some(n) if n < 100), "uncontrolled pendulum should fall within 1 s: {steps:?}");

        let k = [-103.08, -249.34, -407.29, -74.33];
        let mut closed = core(EnvConfig { controller: Some(k), ..EnvConfig::default() });
        closed.reset([0.0, 0.0, 0.03, 0.0]).unwrap();
        for _ in 0..1000 {
            assert!(!closed.step(0.0).unwrap().terminated);
        }
        assert!(closed.state()[2].abs() < 1e-3);
    }

    #[test]
    fn a_step_too_long_for_the_plant_is_refused_and_names_substeps() {
        let mut p = Params::PAPER;
        p.set("Jm", 0.0).unwrap();
        let plant = Plant::new(p).unwrap();
        let e = EnvCore::new(plant, EnvConfig::default()).unwrap_err();
        assert!(matches!(e, EnvError::Stiff { needed, .. } if needed == 10.0), "{e}");
        assert_eq!(e.field(), "substeps");
        let mut env = EnvCore::new(plant, EnvConfig { substeps: 10, ..EnvConfig::default() }).unwrap();
        env.reset([0.0; 4]).unwrap();
        for _ in 0..50 {
            assert!(!non_finite(&env.step(24.0).unwrap().state));
        }
        let slow = EnvConfig { dt: 10.0, ..EnvConfig::default() };
        assert!(matches!(EnvCore::new(Plant::new(Params::PAPER).unwrap(), slow), Err(EnvError::Stiff { .. })));
    }

    #[test]
    fn a_non_finite_state_terminates_with_no_reward() {
        for reward in [Reward::Alive, Reward::Quadratic] {
            let c = EnvConfig { reward, ..EnvConfig::default() };
            assert_eq!(c.outcome(&[0.0, f64::NAN, 0.0, 0.0], 0.0), (0.0, true));
            assert_eq!(c.outcome(&[f64::INFINITY, 0.0, 0.0, 0.0], 0.0), (0.0, true));
        }
        let mut env = core(EnvConfig::default());
        env.reset([0.0, 0.0, 0.0, 1e300]).unwrap();
        let t = env.step(0.0).unwrap();
        assert!(non_finite(&t.state) && t.terminated && t.reward == 0.0);
    }

    #[test]
    fn quadratic_reward_is_bounded() {
        let mut env = core(EnvConfig { reward: Reward::Quadratic, ..EnvConfig::default() });
        env.reset([0.0; 4]).unwrap();
        let r0 = env.step(0.0).unwrap().reward;
        assert!((r0 - 1.0).abs() < 1e-12);
        env.reset([0.4, 0.0, 0.2, 0.0]).unwrap();
        let r = env.step(24.0).unwrap().reward;
        assert!((0.0..1.0).contains(&r), "{r}");
    }

    #[test]
    fn step_before_reset_is_refused() {
        let mut env = core(EnvConfig::default());
        assert!(env.needs_reset());
        assert_eq!(env.step(0.0), Err(EnvError::NeedsReset));
        env.reset([0.0; 4]).unwrap();
        assert!(!env.needs_reset() && env.step(0.0).is_ok());
    }

    #[test]
    fn errors_name_their_field() {
        let plant = Plant::new(Params::PAPER).unwrap();
        let e = EnvCore::new(plant, EnvConfig { theta_limit: -1.0, ..EnvConfig::default() }).unwrap_err();
        assert_eq!(e.field(), "theta_limit");
        assert_eq!(e.to_string(), "theta_limit (rad) must be positive, got -1");
        let e = "alive!".parse::<Reward>().unwrap_err();
        assert_eq!(
            (e.field(), e.to_string().as_str()),
            ("reward", r#"reward must be "alive" or "quadratic", got "alive!""#)
        );
    }

    #[test]
    fn invalid_configs_are_rejected() {
        let plant = Plant::new(Params::PAPER).unwrap();
        for bad in [
            EnvConfig { dt: 0.0, ..EnvConfig::default() },
            EnvConfig { substeps: 0, ..EnvConfig::default() },
            EnvConfig { max_voltage: -1.0, ..EnvConfig::default() },
            EnvConfig { theta_limit: f64::NAN, ..EnvConfig::default() },
            EnvConfig { controller: Some([f64::NAN, 0.0, 0.0, 0.0]), ..EnvConfig::default() },
        ] {
            assert!(EnvCore::new(plant, bad).is_err(), "{bad:?}");
        }
    }
}
