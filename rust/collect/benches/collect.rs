//! One hour of simulated closed-loop data (360,000 samples at 0.01 s), bare Rust.
//! Run: `cargo bench -p servo-collect`.
use servo_collect::{collect, CollectConfig, Sensor};
use servo_plant::{Params, Plant};

fn main() {
    divan::main();
}

#[divan::bench(sample_count = 10)]
fn one_hour() -> usize {
    let config = CollectConfig {
        duration_s: 3600.0,
        dt: 0.01,
        substeps: 2,
        noise_std: 5.0,
        noise_hold_steps: 1,
        gain: [-103.08, -249.34, -407.29, -74.33],
        max_voltage: 24.0,
        x_limit: f64::INFINITY,
        theta_limit: f64::INFINITY,
        episodes: 1,
        initial_state: [0.0; 4],
        sensor: Sensor::NONE,
        seed: 0,
    };
    collect(Plant::new(Params::PAPER).unwrap(), &config).unwrap().u.len()
}
