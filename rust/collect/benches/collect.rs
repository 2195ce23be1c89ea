//! One hour of simulated closed-loop data (360,000 samples at 0.01 s), bare Rust.
//! Run: `cargo bench -p servo-collect`.
use servo_collect::{collect, CollectConfig};
use servo_env::EnvConfig;
use servo_plant::{Params, Plant};

fn main() {
    divan::main();
}

#[divan::bench(sample_count = 10)]
fn one_hour() -> usize {
    let config = CollectConfig {
        env: EnvConfig { x_limit: f64::INFINITY, theta_limit: f64::INFINITY, ..EnvConfig::default() },
        duration_s: 3600.0,
        gain: [-103.08, -249.34, -407.29, -74.33],
        ..CollectConfig::default()
    };
    collect(Plant::new(Params::PAPER).unwrap(), &config).unwrap().u.len()
}
