//! Bare cost of one plant step (one sample period of RK4 with zero-order hold).
//! Run: `cargo bench -p servo-plant`.
use servo_plant::{Params, Plant};

fn main() {
    divan::main();
}

#[divan::bench(args = [1, 2, 4])]
fn step(bencher: divan::Bencher, substeps: u32) {
    let plant = Plant::new(Params::PAPER).unwrap();
    let mut s = [0.0, 0.0, 0.01, 0.0];
    bencher.bench_local(|| {
        s = plant.step(divan::black_box(&s), divan::black_box(0.5), 0.01, substeps);
        s
    });
}
