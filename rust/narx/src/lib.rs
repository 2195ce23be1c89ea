//! # servo-narx
//!
//! NARX networks as MATLAB's `narxnet` builds them: tapped delay lines of the inputs and of the
//! fed-back outputs, one tansig hidden layer, one linear output per output signal, `mapminmax`
//! pre-processing, Nguyen-Widrow initialisation, random-in-time or contiguous data division, and
//! series-parallel (open-loop) training by [`servo_lm`]'s trainlm.
//!
//! Prediction: one-step (series-parallel), free run (parallel, the model's own outputs fed back),
//! k-step-ahead (restarted from measured data at every start), and closed-loop free run with a
//! linear state-feedback controller acting on the model's own predictions; and many free runs at
//! once ([`batch`]: rollouts in vector lanes, with the portable [`tanh`](mod@tanh)).
//!
//! Signals are `T x n` row-major slices (`Signal`), one row per sample.

#![allow(clippy::needless_range_loop)] // index loops read like the equations they implement

pub mod batch;
mod mapminmax;
mod model;
mod network;
mod problem;
mod refine;
mod regressors;
mod simulate;
pub mod tanh;

pub use batch::{BatchModel, BatchOptions, BatchPlan, Block, Rollouts, Simd, LANES};
pub use mapminmax::MapMinMax;
pub use model::{Division, Episode, FitOptions, Fitted, NarxError, NarxModel, Normalization, Structure};
pub use network::Network;
pub use problem::{NarxProblem, SampleSet};
pub use refine::{FreeRunProblem, Holdout, RefineEpisode, RefineOptions, Refined, Window};
pub use regressors::{Lags, Source};
pub use simulate::ClosedLoop;
pub use tanh::Tanh;

/// A sampled multichannel signal: `rows` samples of `cols` channels, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Signal {
    pub data: Vec<f64>,
    pub cols: usize,
}

impl Signal {
    pub fn new(data: Vec<f64>, cols: usize) -> Self {
        assert!(cols > 0 && data.len().is_multiple_of(cols), "signal data must be rows x cols");
        Signal { data, cols }
    }

    pub fn zeros(rows: usize, cols: usize) -> Self {
        Signal { data: vec![0.0; rows * cols], cols }
    }

    pub fn rows(&self) -> usize {
        self.data.len() / self.cols
    }

    #[inline]
    pub fn row(&self, k: usize) -> &[f64] {
        &self.data[k * self.cols..(k + 1) * self.cols]
    }

    #[inline]
    pub fn row_mut(&mut self, k: usize) -> &mut [f64] {
        &mut self.data[k * self.cols..(k + 1) * self.cols]
    }
}
