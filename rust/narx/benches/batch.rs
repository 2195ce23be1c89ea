//! The batch free run: 1,024 closed-loop (LSVF) rollouts of 1,000 steps of a linear+tansig
//! network shaped like the trained default (hidden 10, lags 1, r = 5, 1 input, 4 outputs), per
//! instruction set and `tanh`, against the scalar loop; and 1,024 `tanh`s, portable and `libm`.
//! Run: `cargo bench -p servo-narx --bench batch`.
use servo_narx::{BatchOptions, ClosedLoop, Lags, MapMinMax, NarxModel, Network, Signal, Simd, Tanh};

fn main() {
    divan::main();
}

const BATCH: usize = 1024;
const STEPS: usize = 1000;

fn model() -> NarxModel {
    let lags = Lags { input: 1, output: vec![1; 4] };
    let mut net = Network::nguyen_widrow(lags.n_regressors(1), 10, 4, 1).with_linear_term();
    for v in net.weights.iter_mut() {
        *v *= 0.3;
    }
    NarxModel {
        lags,
        n_inputs: 1,
        n_outputs: 4,
        input_map: MapMinMax { xmin: vec![-5.0], xmax: vec![5.0] },
        output_map: MapMinMax { xmin: vec![-0.5, -1.0, -0.3, -2.0], xmax: vec![0.5, 1.0, 0.3, 2.0] },
        network: net,
        increment: false,
    }
}

fn inputs() -> (ClosedLoop, Vec<f64>, Vec<f64>, Vec<f64>) {
    let control = ClosedLoop { gain: vec![-2.0, -3.0, 30.0, 4.0], max_input: 5.0 };
    let w = (0..BATCH * STEPS).map(|i| ((i * 7919) % 2000) as f64 / 1000.0 - 1.0).collect();
    let y0 = (0..BATCH * 4).map(|i| ((i * 104729) % 2000) as f64 / 20_000.0 - 0.05).collect();
    (control, w, y0, vec![0.0; BATCH])
}

#[divan::bench(args = ["portable avx512", "portable avx2", "portable baseline", "libm avx512"], sample_count = 10)]
fn closed_loop_batch(bencher: divan::Bencher, kernel: &str) {
    let m = model();
    let (control, w, y0, u0) = inputs();
    let (tanh, simd) = kernel.split_once(' ').unwrap();
    let options = BatchOptions {
        tanh: if tanh == "libm" { Tanh::Libm } else { Tanh::Portable },
        simd: match simd {
            "avx512" => Simd::Avx512,
            "avx2" => Simd::Avx2,
            _ => Simd::Baseline,
        },
    };
    bencher
        .counter(divan::counter::ItemsCount::new(BATCH * (STEPS - 1)))
        .bench_local(|| m.simulate_closed_loop_many_with(&options, &control, &w, &y0, &u0, BATCH).unwrap());
}

#[divan::bench(sample_count = 5)]
fn closed_loop_scalar_loop(bencher: divan::Bencher) {
    let m = model();
    let (control, w, y0, u0) = inputs();
    let w: Vec<Signal> = w.chunks(STEPS).map(|c| Signal::new(c.to_vec(), 1)).collect();
    let y0: Vec<Signal> = y0.chunks(4).map(|c| Signal::new(c.to_vec(), 4)).collect();
    let u0 = Signal::new(u0[..1].to_vec(), 1);
    bencher.counter(divan::counter::ItemsCount::new(BATCH * (STEPS - 1))).bench_local(|| {
        for (wb, yb) in w.iter().zip(&y0) {
            divan::black_box(m.simulate_closed_loop(&control, wb, yb, &u0, None));
        }
    });
}

/// `out = tanh(xs)` with the portable tanh, the loop compiled for AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn portable_avx512(xs: &[f64], out: &mut [f64]) {
    out.iter_mut().zip(xs).for_each(|(o, x)| *o = servo_narx::tanh::tanh(*x));
}

#[divan::bench(args = ["portable baseline", "portable avx512", "libm"])]
fn tanh_1024(bencher: divan::Bencher, which: &str) {
    let xs: Vec<f64> = (0..1024).map(|i| (i as f64 / 512.0 - 1.0) * 3.0).collect();
    let mut out = vec![0.0; 1024];
    #[cfg(target_arch = "x86_64")]
    let avx512 = which == "portable avx512" && std::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    let avx512 = false;
    bencher.counter(divan::counter::ItemsCount::new(1024usize)).bench_local(|| {
        let xs = divan::black_box(&xs);
        match which {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX-512F was detected.
            _ if avx512 => unsafe { portable_avx512(xs, &mut out) },
            "libm" => out.iter_mut().zip(xs).for_each(|(o, x)| *o = x.tanh()),
            _ => out.iter_mut().zip(xs).for_each(|(o, x)| *o = servo_narx::tanh::tanh(*x)),
        }
        divan::black_box(&out);
    });
}
