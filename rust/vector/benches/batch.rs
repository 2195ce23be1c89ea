//! The bare batch kernel, no Python: one `Batch::step` of n sub-envs (paper preset, zero voltage,
//! 2 RK4 substeps, next-step autoreset, so falls and resets are in the time), and the
//! single-thread vs two-thread crossover behind `PARALLEL_MIN_ENVS`.
//!
//! Run: `cargo bench -p servo-vector` (or `-- step`, `-- crossover`). Throughput is reported in
//! sub-env steps ("items") per second.
use servo_env::EnvConfig;
use servo_plant::Params;
use servo_vector::{consecutive_seeds, Batch, BatchOptions, Reset, StepOut};

fn main() {
    divan::main();
}

struct Buffers {
    actions: Vec<f64>,
    obs: Vec<f32>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    voltage: Vec<f64>,
    time: Vec<f64>,
}

impl Buffers {
    fn new(n: usize) -> Self {
        Buffers {
            actions: vec![0.0; n],
            obs: vec![0.0; 4 * n],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            voltage: vec![0.0; n],
            time: vec![0.0; n],
        }
    }

    fn step(&mut self, batch: &mut Batch) {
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
        batch.step(divan::black_box(&self.actions), out).unwrap();
    }
}

fn batch(n: usize, threads: usize) -> Batch {
    let opts = BatchOptions { threads, ..BatchOptions::default() };
    let mut b = Batch::plant(&vec![Params::PAPER; n], EnvConfig::default(), opts).unwrap();
    let mut obs = vec![0.0; 4 * n];
    let seeds = consecutive_seeds(0, n).unwrap();
    b.reset(&Reset { seeds: Some(&seeds), ..Reset::default() }, &mut obs).unwrap();
    b
}

/// One step of n sub-envs with the default threading (all cores from `PARALLEL_MIN_ENVS` up).
#[divan::bench(args = [1, 64, 1024, 16384])]
fn step(bencher: divan::Bencher, n: usize) {
    let mut b = batch(n, 0);
    let mut buf = Buffers::new(n);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}

/// One step on exactly `THREADS` threads, whatever the size (the crossover measurement).
#[divan::bench(consts = [1, 2], args = [1024, 4096, 8192, 16384, 32768, 65536])]
fn crossover<const THREADS: usize>(bencher: divan::Bencher, n: usize) {
    let mut b = batch(n, THREADS);
    b.set_parallel_min(1);
    let mut buf = Buffers::new(n);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}
