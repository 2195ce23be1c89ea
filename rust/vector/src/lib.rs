//! # servo-vector
//!
//! Many servo-pendulum environments stepped in one call, free of any Python: the kernel behind
//! the `ServoPendulum-v0` vector env and the stable-baselines3 adapter.
//!
//! - [`Batch`]: `n` sub-envs over one flat `f64` state array, each with its own physical
//!   parameters and [`servo_env::EnvConfig`], a step counter with truncation, autoreset
//!   ([`Autoreset`]: next step, same step, or none), and its own seeded generators; one
//!   [`Batch::step`] fills caller-provided buffers and splits large batches across threads.
//! - [`Randomization`]: per-parameter ranges or relative spreads, redrawn at every reset.
//! - [`Dynamics`]: what moves the state; [`TruePlant`] is `servo-plant`'s model,
//!   [`LearnedModel`] a trained NARX surrogate of `servo-surrogate` (steps it may refuse for
//!   leaving the model's domain truncate the episode).
//! - [`numpy_rng`]: NumPy's `PCG64(SeedSequence(seed))` and the start draw, `servo-env`'s (the
//!   single envs draw with it too), so starting states repeat the single env's bit for bit.
//!
//! ```
//! use servo_env::EnvConfig;
//! use servo_plant::Params;
//! use servo_vector::{consecutive_seeds, Batch, BatchOptions, Reset, StepOut};
//!
//! let n = 3;
//! let mut batch = Batch::plant(&[Params::PAPER; 3], EnvConfig::default(), BatchOptions::default()).unwrap();
//! let mut obs = vec![0.0f32; 4 * n];
//! let seeds = consecutive_seeds(42, n).unwrap();
//! batch.reset(&Reset { seeds: Some(&seeds), ..Reset::default() }, &mut obs).unwrap();
//! let (mut reward, mut voltage, mut time) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
//! let (mut terminated, mut truncated) = (vec![false; n], vec![false; n]);
//! let out = StepOut {
//!     obs: &mut obs, reward: &mut reward, terminated: &mut terminated, truncated: &mut truncated,
//!     voltage: &mut voltage, time: &mut time,
//!     final_obs: &mut [], final_voltage: &mut [], final_time: &mut [],
//! };
//! batch.step(&[1.0, 0.0, -1.0], out).unwrap();
//! assert_eq!(reward, [1.0; 3]);
//! ```

mod any;
mod batch;
mod dynamics;
mod error;
mod learned;
mod randomize;

pub use any::{params_from_row, params_row, AnyBatch, ParamRngWords, SnapshotArrays};
pub use batch::{
    consecutive_seeds, Autoreset, Batch, BatchOptions, ChaChaPosition, Phase, Reset, Snapshot, StepOut,
    PARALLEL_MIN_ENVS, START_HALF_WIDTH,
};
pub use dynamics::{Dynamics, Refusal, TruePlant};
pub use error::VecError;
pub use learned::LearnedModel;
pub use randomize::{Randomization, Spread};
/// The start-state generator (NumPy's PCG64), shared with the single envs in `servo-env`.
pub use servo_env::start as numpy_rng;
