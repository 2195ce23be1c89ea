//! What moves a sub-env's state forward: the true plant here; a learned model later.

use servo_env::EnvConfig;
use servo_plant::{ParamError, Params, Plant, State};

/// The dynamics a [`Batch`](crate::Batch) steps. The batch owns everything around it (the
/// amplifier's saturation, the LSVF inner loop, termination, reward, step counting, truncation,
/// autoreset, seeding, threads); a `Dynamics` only says how one sub-env's state moves over one
/// sample period under a held voltage.
///
/// Each sub-env's state is `state_len()` consecutive `f64`s of one flat array, and its **first
/// four are always the observed `[x, x_dot, theta, theta_dot]`**: the LSVF, the termination test,
/// the reward and the observation read only those.
///
/// # Plugging in a learned model (the surrogate env)
///
/// A NARX surrogate of `servo-narx` fits as follows, with no change to the batch:
/// - `Model` is what differs between sub-envs: for one shared network, a cheap handle
///   (`Arc<NarxModel>`, or `()` with the network kept in the `Dynamics` value itself, which is
///   shared by reference across the worker threads, hence the `Sync` bound).
/// - `state_len()` is `4 + 4 * (output_lag - 1) + input_lag`: the current output first, then
///   the older outputs and the past voltages of its tapped delay lines.
/// - `start` fills the delay lines from an observed start (the start repeated, zero voltages),
///   which is how the surrogate env will begin an episode from the same starting box.
/// - `advance` evaluates the network on the delay lines and the held voltage, writes the
///   prediction into the first four entries and shifts the lines; `advance_many` (the one the
///   batch calls) can evaluate a block of sub-envs as one matrix product instead.
/// - `params` returns `None` and `with_params` an error: a learned model has no physical
///   parameters, so the batch refuses per-sub-env parameters and randomisation for it (by
///   [`VecError::Unsupported`](crate::VecError::Unsupported)), and everything else (LSVF,
///   saturation, reward, autoreset, seeding of the starts) is shared with the true plant.
pub trait Dynamics: Sync {
    /// Per-sub-env model (for the plant: a [`Plant`], its parameters and derived coefficients).
    type Model: Clone + Send + Sync;

    /// `f64`s per sub-env in the flat state array (at least 4).
    fn state_len(&self) -> usize;

    /// Write the state an episode starts in from an observed `[x, x_dot, theta, theta_dot]`.
    fn start(&self, model: &Self::Model, observed: &State, state: &mut [f64]);

    /// Advance `state` one sample period (`config.dt`) with `voltage` [V] held (zero-order hold).
    fn advance(&self, model: &Self::Model, config: &EnvConfig, state: &mut [f64], voltage: f64);

    /// [`Dynamics::advance`] for consecutive sub-envs at once (`models`, `configs`, `voltages`
    /// have one entry each, `states` `state_len()` each). The batch calls only this; override it
    /// to evaluate several sub-envs per instruction, keeping each sub-env's result exactly what
    /// `advance` gives (the batch's trajectories must stay the single env's, bit for bit).
    fn advance_many(&self, models: &[Self::Model], configs: &[EnvConfig], states: &mut [f64], voltages: &[f64]) {
        let l = self.state_len();
        for (((m, c), s), &v) in models.iter().zip(configs).zip(states.chunks_exact_mut(l)).zip(voltages) {
            self.advance(m, c, s, v);
        }
    }

    /// The physical parameters behind `model`, if it has any.
    fn params(&self, model: &Self::Model) -> Option<Params>;

    /// `model` rebuilt with other physical parameters (per-sub-env parameters, randomisation).
    fn with_params(&self, model: &Self::Model, params: &Params) -> Result<Self::Model, ParamError>;
}

/// The true plant: `servo-plant`'s nonlinear equations, RK4 with `config.substeps` steps per period.
/// Stepping a sub-env is exactly what [`servo_env::EnvCore::step`] does (same calls, same order)
/// for a plant with the portable sine and cosine ([`Plant::with_portable_trig`]), which the SIMD
/// lanes need; a batch always steps its plants that way, whatever they were built with.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TruePlant;

impl Dynamics for TruePlant {
    type Model = Plant;

    #[inline]
    fn state_len(&self) -> usize {
        4
    }

    #[inline]
    fn start(&self, _model: &Plant, observed: &State, state: &mut [f64]) {
        state.copy_from_slice(observed);
    }

    #[inline]
    fn advance(&self, plant: &Plant, config: &EnvConfig, state: &mut [f64], voltage: f64) {
        let s: &mut State = state.try_into().expect("the plant's state is four numbers");
        *s = plant.with_portable_trig(true).step(s, voltage, config.dt, config.substeps);
    }

    /// Four or eight sub-envs per instruction ([`servo_plant::step_many`], AVX / AVX-512 when the
    /// CPU has them), bit for bit `advance` on each.
    #[inline]
    fn advance_many(&self, plants: &[Plant], configs: &[EnvConfig], states: &mut [f64], voltages: &[f64]) {
        let Some(first) = configs.first() else { return };
        let (dt, substeps) = (first.dt, first.substeps);
        let (states4, rest) = states.as_chunks_mut::<4>();
        if rest.is_empty() && configs.iter().all(|c| c.dt == dt && c.substeps == substeps) {
            servo_plant::step_many(plants, states4, voltages, dt, substeps);
        } else {
            for (((p, c), s), &v) in plants.iter().zip(configs).zip(states.chunks_exact_mut(4)).zip(voltages) {
                self.advance(p, c, s, v);
            }
        }
    }

    fn params(&self, plant: &Plant) -> Option<Params> {
        Some(*plant.params())
    }

    fn with_params(&self, _plant: &Plant, params: &Params) -> Result<Plant, ParamError> {
        Plant::new(*params)
    }
}
