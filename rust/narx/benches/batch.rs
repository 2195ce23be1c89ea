//! The batch free run: 1,024 closed-loop (LSVF) rollouts of 1,000 steps of the trained default
//! network (linear+tansig, hidden 10, lags 1; `default_model.txt`), per instruction set and
//! `tanh`, against the scalar loop; and 1,024 `tanh`s, portable and `libm`.
//! Run: `cargo bench -p servo-narx --bench batch`.
use servo_narx::{BatchOptions, ClosedLoop, Lags, MapMinMax, NarxModel, Network, Signal, Simd, Tanh};

fn main() {
    divan::main();
}

const BATCH: usize = 1024;
const STEPS: usize = 1000;

/// The default model of `servo-pendulum train` (`default_model.txt`).
fn model() -> NarxModel {
    let text = include_str!("default_model.txt");
    let field = |key: &str| -> Vec<f64> {
        let line = text.lines().find(|l| l.split_whitespace().next() == Some(key)).expect(key);
        line.split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect()
    };
    let lags = Lags { input: 1, output: vec![1; 4] };
    let r = lags.n_regressors(1);
    NarxModel {
        lags,
        n_inputs: 1,
        n_outputs: 4,
        input_map: MapMinMax { xmin: field("input_min"), xmax: field("input_max") },
        output_map: MapMinMax { xmin: field("output_min"), xmax: field("output_max") },
        network: Network { n_in: r, hidden: 10, n_out: 4, linear: true, weights: field("weights").into() },
        increment: false,
    }
}

/// The free-run benchmark's workload (`benchmarks/bench_batch_free_run.py`): the training data's
/// LSVF gain and 24 V saturation, 5 V excitation, starts near upright.
fn inputs() -> (ClosedLoop, Vec<f64>, Vec<f64>, Vec<f64>) {
    let text = include_str!("default_model.txt");
    let line = text.lines().find(|l| l.starts_with("gain ")).unwrap();
    let gain = line.split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect();
    let control = ClosedLoop { gain, max_input: 24.0 };
    let mut seed = 3u64;
    let mut uniform = move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    // A sum of 12 uniforms: about normal, 5 V standard deviation.
    let w = (0..BATCH * STEPS).map(|_| (0..12).map(|_| uniform()).sum::<f64>() * 5.0).collect();
    let spread = [0.01, 0.03, 0.01, 0.05];
    let y0 = (0..BATCH * 4).map(|i| 2.0 * uniform() * spread[i % 4]).collect();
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

/// The same, compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn portable_avx2(xs: &[f64], out: &mut [f64]) {
    out.iter_mut().zip(xs).for_each(|(o, x)| *o = servo_narx::tanh::tanh(*x));
}

#[divan::bench(args = ["portable baseline", "portable avx2", "portable avx512", "libm"])]
fn tanh_1024(bencher: divan::Bencher, which: &str) {
    let xs: Vec<f64> = (0..1024).map(|i| (i as f64 / 512.0 - 1.0) * 3.0).collect();
    let mut out = vec![0.0; 1024];
    #[cfg(target_arch = "x86_64")]
    let avx512 = which == "portable avx512" && std::is_x86_feature_detected!("avx512f");
    #[cfg(target_arch = "x86_64")]
    let avx2 = which == "portable avx2" && std::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    let (avx512, avx2) = (false, false);
    bencher.counter(divan::counter::ItemsCount::new(1024usize)).bench_local(|| {
        let xs = divan::black_box(&xs);
        match which {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX-512F was detected.
            _ if avx512 => unsafe { portable_avx512(xs, &mut out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX2 was detected.
            _ if avx2 => unsafe { portable_avx2(xs, &mut out) },
            "libm" => out.iter_mut().zip(xs).for_each(|(o, x)| *o = x.tanh()),
            _ => out.iter_mut().zip(xs).for_each(|(o, x)| *o = servo_narx::tanh::tanh(*x)),
        }
        divan::black_box(&out);
    });
}

/// `tanh_in_place` over 64 blocks of 16 lanes (1,024 values on [-3, 3]), the form the batch
/// kernel uses, compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn in_place_avx2(v: &mut [[f64; 16]]) {
    servo_narx::tanh::tanh_in_place(v)
}

#[divan::bench]
fn tanh_in_place_1024(bencher: divan::Bencher) {
    let xs: Vec<[f64; 16]> =
        (0..64).map(|b| std::array::from_fn(|l| ((b * 16 + l) as f64 / 512.0 - 1.0) * 3.0)).collect();
    #[cfg(target_arch = "x86_64")]
    let avx2 = std::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    let avx2 = false;
    bencher.counter(divan::counter::ItemsCount::new(1024usize)).bench_local(|| {
        let mut v = divan::black_box(xs.clone());
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: AVX2 was detected.
            unsafe { in_place_avx2(&mut v) };
            return divan::black_box(v);
        }
        servo_narx::tanh::tanh_in_place(&mut v);
        divan::black_box(v)
    });
}
