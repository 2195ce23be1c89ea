//! The surrogate's vector form beside the true plant's, no Python: one `Batch::step` of n
//! sub-envs of `Batch::learned` (the default surrogate of `servo-pendulum train`, read from
//! `rust/narx/benches/default_model.txt`) and of `Batch::plant` (the paper preset), both under
//! the LSVF with 0.5 V excitation, as `benchmarks/bench_surrogate_env.py` drives `make_vec`.
//!
//! Run: `cargo bench -p servo-vector --bench learned`. Throughput is in sub-env steps ("items")
//! per second. `frozen` is the batch around a model that costs nothing: the ceiling of any
//! surrogate's speed-up over the plant here.
use servo_env::EnvConfig;
use servo_narx::{Lags, MapMinMax, NarxModel, Network};
use servo_plant::{ParamError, Params, State};
use servo_surrogate::Surrogate;
use servo_vector::{consecutive_seeds, Batch, BatchOptions, Dynamics, Reset, StepOut};
use std::sync::Arc;

fn main() {
    divan::main();
}

/// The default model and its LSVF gain (V/m, V s/m, V/rad, V s/rad).
fn default_model() -> (NarxModel, [f64; 4]) {
    let text = include_str!("../../narx/benches/default_model.txt");
    let field = |key: &str| -> Vec<f64> {
        let line = text.lines().find(|l| l.split_whitespace().next() == Some(key)).expect(key);
        line.split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect()
    };
    let lags = Lags { input: 1, output: vec![1; 4] };
    let r = lags.n_regressors(1);
    let weights = field("weights");
    let model = NarxModel {
        lags,
        n_inputs: 1,
        n_outputs: 4,
        input_map: MapMinMax { xmin: field("input_min"), xmax: field("input_max") },
        output_map: MapMinMax { xmin: field("output_min"), xmax: field("output_max") },
        network: Network { n_in: r, hidden: 10, n_out: 4, linear: true, weights: weights.into() },
        increment: false,
    };
    let gain = field("gain");
    (model, [gain[0], gain[1], gain[2], gain[3]])
}

struct Buffers {
    actions: Vec<Vec<f64>>,
    obs: Vec<f32>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    voltage: Vec<f64>,
    time: Vec<f64>,
    k: usize,
}

impl Buffers {
    fn new(n: usize) -> Self {
        // 16 sets of actions, 0.5 V standard deviation (a sum of uniforms), as the Python bench.
        let mut seed = 1u64;
        let mut uniform = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let actions =
            (0..16).map(|_| (0..n).map(|_| (0..12).map(|_| uniform()).sum::<f64>() * 0.5).collect()).collect();
        Buffers {
            actions,
            obs: vec![0.0; 4 * n],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            voltage: vec![0.0; n],
            time: vec![0.0; n],
            k: 0,
        }
    }

    fn step<D: Dynamics>(&mut self, batch: &mut Batch<D>) {
        let out = StepOut {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            voltage: &mut self.voltage,
            time: &mut self.time,
            final_obs: &mut [],
            final_voltage: &mut [],
            final_time: &mut [],
        };
        self.k = (self.k + 1) & 15;
        batch.step(divan::black_box(&self.actions[self.k]), out).unwrap();
    }
}

fn reset<D: Dynamics>(b: &mut Batch<D>) {
    let n = b.len();
    let mut obs = vec![0.0; 4 * n];
    let seeds = consecutive_seeds(0, n).unwrap();
    b.reset(&Reset { seeds: Some(&seeds), ..Reset::default() }, &mut obs).unwrap();
}

fn config() -> EnvConfig {
    EnvConfig { controller: Some(default_model().1), ..EnvConfig::default() }
}

/// The true plant (paper preset): the reference the surrogate is to beat.
#[divan::bench(args = [64, 1024])]
fn plant(bencher: divan::Bencher, n: usize) {
    let mut buf = Buffers::new(n);
    let mut b = Batch::plant(&vec![Params::PAPER; n], config(), BatchOptions::default()).unwrap();
    reset(&mut b);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}

/// The default surrogate.
#[divan::bench(args = [64, 1024])]
fn surrogate(bencher: divan::Bencher, n: usize) {
    let mut buf = Buffers::new(n);
    let s = Arc::new(Surrogate::new(default_model().0, 0.1).unwrap());
    let mut b = Batch::learned(s, n, config(), BatchOptions::default()).unwrap();
    reset(&mut b);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}

/// A model that costs nothing: every sub-env's state stays where it started (eight values, as
/// the default surrogate's). What `Batch::step` does around any model (the LSVF, saturation,
/// reward, termination, observations, time limit), so the ceiling of any surrogate's speed here:
/// `plant / frozen` is the most a model that took no time at all could gain over the plant.
struct Frozen;

impl Dynamics for Frozen {
    type Model = ();

    fn state_len(&self) -> usize {
        8
    }

    fn start(&self, _model: &(), _config: &EnvConfig, observed: &State, state: &mut [f64]) {
        state[..4].copy_from_slice(observed);
        state[4..].fill(0.0);
    }

    fn advance(&self, _model: &(), _config: &EnvConfig, _state: &mut [f64], _voltage: f64) {}

    fn params(&self, _model: &()) -> Option<Params> {
        None
    }

    fn with_params(&self, _model: &(), _params: &Params) -> Result<(), ParamError> {
        Err(ParamError::Unknown { name: "(a frozen model has no physical parameters)".into() })
    }
}

/// The batch around a model that costs nothing ([`Frozen`]).
#[divan::bench(args = [64, 1024])]
fn frozen(bencher: divan::Bencher, n: usize) {
    let mut buf = Buffers::new(n);
    let mut b = Batch::new(Frozen, vec![(); n], vec![config(); n], BatchOptions::default()).unwrap();
    reset(&mut b);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}
