//! Bare cost of one plant step (one sample period of RK4 with zero-order hold).
//! Run: `cargo bench -p servo-plant`. `step_many_1024` says what the SIMD lanes buy (an instruction
//! set the CPU lacks falls back to the next narrower one).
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

/// 1024 plants (paper preset, 2 substeps) through `step_many` on each instruction set: the
/// per-plant cost is the time divided by 1024.
#[divan::bench(args = ["baseline", "avx2", "avx512"])]
fn step_many_1024(bencher: divan::Bencher, simd: &str) {
    use servo_plant::{step_many_with, Simd};
    let simd = match simd {
        "baseline" => Simd::Baseline,
        "avx2" => Simd::Avx2,
        _ => Simd::Avx512,
    };
    let plants = vec![Plant::new(Params::PAPER).unwrap(); 1024];
    let mut states: Vec<[f64; 4]> = (0..1024).map(|i| [0.0, 0.0, 0.01 + 1e-5 * i as f64, 0.0]).collect();
    let voltages = vec![0.5; 1024];
    bencher.counter(divan::counter::ItemsCount::new(1024usize)).bench_local(|| {
        step_many_with(simd, &plants, divan::black_box(&mut states), &voltages, 0.01, 2);
    });
}
