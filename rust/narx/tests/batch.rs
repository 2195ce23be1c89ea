//! The batch free run against the scalar one, rollout by rollout.

use nalgebra::DVector;
use servo_narx::{BatchOptions, ClosedLoop, Lags, MapMinMax, NarxModel, Network, Rollouts, Signal, Simd, Tanh, LANES};

/// A deterministic value in [-1, 1) from a seed and an index.
fn noise(seed: u64, i: usize) -> f64 {
    let mut s = seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for _ in 0..3 {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    }
    ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

/// A model built from parts, tame enough that a free run of a hundred steps stays finite:
/// Nguyen-Widrow hidden weights, output and linear weights scaled down.
fn model(lags: Lags, n_inputs: usize, hidden: usize, linear: bool, increment: bool, seed: u64) -> NarxModel {
    let n_outputs = lags.output.len();
    let r = lags.n_regressors(n_inputs);
    let mut net = Network::nguyen_widrow(r, hidden, n_outputs, seed);
    if linear {
        net = net.with_linear_term();
    }
    let (off, width) = (net.output_offset(), net.row_width());
    for o in 0..n_outputs {
        for j in 0..width {
            let k = off + o * width + j;
            net.weights[k] = if j < hidden {
                0.4 * net.weights[k] / hidden as f64
            } else if j == hidden {
                0.1 * noise(seed, k)
            } else {
                // Linear weights: small, so that the fed-back part contracts.
                0.5 * noise(seed + 1, k) / r as f64
            };
        }
    }
    if increment {
        for v in net.weights.as_mut_slice()[off..].iter_mut() {
            *v *= 0.05;
        }
    }
    let span = |n: usize, s: u64| -> MapMinMax {
        let xmin: Vec<f64> = (0..n).map(|c| -1.0 - noise(s, c).abs() * 3.0).collect();
        let mut xmax: Vec<f64> = (0..n).map(|c| 1.0 + noise(s + 7, c).abs() * 2.0).collect();
        if n > 1 {
            xmax[n - 1] = xmin[n - 1]; // a constant channel: mapminmax passes it unchanged
        }
        MapMinMax { xmin, xmax }
    };
    let m = NarxModel {
        input_map: span(n_inputs, seed + 3),
        output_map: span(n_outputs, seed + 5),
        network: Network { weights: DVector::from_vec(net.weights.as_slice().to_vec()), ..net },
        n_inputs,
        n_outputs,
        lags,
        increment,
    };
    m.validate().expect("a valid model");
    m
}

/// The structures and lag configurations the batch must handle.
fn models() -> Vec<(&'static str, NarxModel)> {
    vec![
        ("paper, lags 2 / [2, 1]", model(Lags { input: 2, output: vec![2, 1] }, 1, 5, false, false, 1)),
        ("linear+tansig, lags 1 / [1; 4]", model(Lags { input: 1, output: vec![1; 4] }, 1, 10, true, false, 2)),
        (
            "increment linear+tansig, 2 inputs, lags 2 / [1, 2, 3]",
            model(Lags { input: 2, output: vec![1, 2, 3] }, 2, 4, true, true, 3),
        ),
        ("increment paper, lags 1 / [1, 1]", model(Lags { input: 1, output: vec![1, 1] }, 1, 3, false, true, 4)),
        ("ARX (hidden 0), lags 1 / [2, 0]", model(Lags { input: 1, output: vec![2, 0] }, 1, 0, true, false, 5)),
        ("paper, input lag 0, lags 0 / [1, 1]", model(Lags { input: 0, output: vec![1, 1] }, 1, 3, false, false, 6)),
        ("paper, lags 3 / [0, 1]", model(Lags { input: 3, output: vec![0, 1] }, 1, 2, false, false, 7)),
    ]
}

/// `batch` rollouts of `rows` samples of `cols` channels, scaled by `scale`.
fn signals(batch: usize, rows: usize, cols: usize, scale: f64, seed: u64) -> Rollouts {
    let data = (0..batch * rows * cols).map(|i| scale * noise(seed, i)).collect();
    Rollouts { data, batch, steps: rows, cols }
}

fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Largest `|a - b| / (1 + |b|)`.
fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f64::max)
}

const SIMDS: [Simd; 3] = [Simd::Baseline, Simd::Avx2, Simd::Avx512];

#[test]
fn open_loop_is_the_scalar_free_run_of_every_rollout() {
    let t = 80;
    for (name, m) in models() {
        let l = m.max_lag();
        for batch in [1, 7, LANES + 1, 64] {
            let u = signals(batch, t, m.n_inputs, 2.0, 11);
            let y0 = signals(batch, l + 2, m.n_outputs, 1.0, 12);
            let libm = m
                .simulate_many_with(&BatchOptions { tanh: Tanh::Libm, simd: Simd::detect() }, &u.data, &y0.data, batch)
                .unwrap();
            for simd in SIMDS {
                let out = m.simulate_many_with(&BatchOptions { tanh: Tanh::Portable, simd }, &u.data, &y0.data, batch);
                let out = out.unwrap();
                assert_eq!((out.batch, out.steps, out.cols), (batch, t - l, m.n_outputs), "{name}");
                let mut worst = 0.0f64;
                for b in 0..batch {
                    let (ub, yb) = (u.signal(b), y0.signal(b));
                    let scalar = m.simulate_with(Tanh::Portable, &ub, &yb);
                    assert!(same_bits(out.rollout(b), &scalar.data), "{name}, batch {batch}, {simd:?}, rollout {b}");
                    let default = m.simulate(&ub, &yb);
                    assert!(same_bits(libm.rollout(b), &default.data), "{name}: libm batch, rollout {b}");
                    assert!(default.data.iter().all(|v| v.is_finite()), "{name}: the test model diverged");
                    worst = worst.max(rel_diff(out.rollout(b), &default.data));
                }
                assert!(worst < 1e-12, "{name}: portable batch vs libm scalar {worst:e}");
            }
        }
    }
}

#[test]
fn closed_loop_is_the_scalar_closed_loop_of_every_rollout() {
    let t = 80;
    for (name, m) in models() {
        let (l, nu, ny) = (m.max_lag(), m.n_inputs, m.n_outputs);
        let gain: Vec<f64> = (0..nu * ny).map(|i| 0.8 * noise(21, i)).collect();
        // 0.6 saturates often: the excitation alone reaches 1.5.
        for max_input in [f64::INFINITY, 0.6] {
            let control = ClosedLoop { gain: gain.clone(), max_input };
            let mut saturated = 0;
            for batch in [1, 7, 64] {
                let w = signals(batch, t, nu, 1.5, 13);
                let y0 = signals(batch, l + 1, ny, 1.0, 14);
                let u0 = signals(batch, l + 3, nu, 1.0, 15);
                let libm = BatchOptions { tanh: Tanh::Libm, simd: Simd::detect() };
                let (y_libm, u_libm) =
                    m.simulate_closed_loop_many_with(&libm, &control, &w.data, &y0.data, &u0.data, batch).unwrap();
                for simd in SIMDS {
                    let options = BatchOptions { tanh: Tanh::Portable, simd };
                    let (y, u) = m
                        .simulate_closed_loop_many_with(&options, &control, &w.data, &y0.data, &u0.data, batch)
                        .unwrap();
                    assert_eq!((y.batch, y.steps, y.cols, u.steps, u.cols), (batch, t - l, ny, t - l, nu), "{name}");
                    let mut worst = 0.0f64;
                    for b in 0..batch {
                        let (wb, yb, ub) = (w.signal(b), y0.signal(b), u0.signal(b));
                        let (ys, us) = m.simulate_closed_loop_with(Tanh::Portable, &control, &wb, &yb, &ub, None);
                        let what = format!("{name}, max_input {max_input}, batch {batch}, {simd:?}, rollout {b}");
                        assert!(same_bits(y.rollout(b), &ys.data), "{what}: y");
                        assert!(same_bits(u.rollout(b), &us.data), "{what}: u");
                        let (yd, ud) = m.simulate_closed_loop(&control, &wb, &yb, &ub, None);
                        assert!(same_bits(y_libm.rollout(b), &yd.data) && same_bits(u_libm.rollout(b), &ud.data));
                        assert!(yd.data.iter().all(|v| v.is_finite()), "{what}: the test model diverged");
                        worst = worst.max(rel_diff(y.rollout(b), &yd.data)).max(rel_diff(u.rollout(b), &ud.data));
                        saturated += us.data.iter().filter(|v| v.abs() == max_input).count();
                    }
                    assert!(worst < 1e-12, "{name}: portable batch vs libm scalar {worst:e}");
                }
            }
            if max_input.is_finite() {
                assert!(saturated > 100, "{name}: the saturation was hardly reached ({saturated})");
            }
        }
    }
}

#[test]
fn empty_batches_and_short_runs_give_empty_output() {
    let m = &models()[0].1; // L = 2, 1 input, 2 outputs
    let control = ClosedLoop { gain: vec![0.1, 0.2], max_input: 1.0 };
    let out = m.simulate_many(&[], &[], 0).unwrap();
    assert_eq!((out.batch, out.steps, out.data.len()), (0, 0, 0));
    let (y, u) = m.simulate_closed_loop_many(&control, &[], &[], &[], 0).unwrap();
    assert!(y.data.is_empty() && u.data.is_empty());
    // T = L and T < L: nothing to predict, but the shape says so.
    for t in [0, 1, 2] {
        let out = m.simulate_many(&vec![0.0; 3 * t], &[0.0; 3 * 2 * 2], 3).unwrap();
        assert_eq!((out.batch, out.steps, out.cols, out.data.len()), (3, 0, 2, 0));
        let (y, u) = m.simulate_closed_loop_many(&control, &vec![0.0; 3 * t], &[0.0; 12], &[0.0; 6], 3).unwrap();
        assert_eq!((y.batch, y.steps, u.steps, y.data.len() + u.data.len()), (3, 0, 0, 0));
    }
    // T = L + 1: one prediction each.
    let out = m.simulate_many(&[0.1; 6], &[0.2; 12], 2).unwrap();
    assert_eq!((out.steps, out.data.len()), (1, 4));
}

#[test]
fn mismatched_lengths_are_errors_naming_the_argument() {
    let m = &models()[0].1; // L = 2, 1 input, 2 outputs
    let control = ClosedLoop { gain: vec![0.1, 0.2], max_input: 1.0 };
    let msg = |r: Result<Rollouts, servo_narx::NarxError>| r.unwrap_err().to_string();
    assert!(msg(m.simulate_many(&[0.0; 10], &[0.0; 12], 3)).starts_with("u:"), "10 values are not 3 rollouts");
    assert!(msg(m.simulate_many(&[0.0; 30], &[0.0; 10], 3)).starts_with("y_init:"));
    assert!(msg(m.simulate_many(&[0.0; 30], &[0.0; 6], 3)).contains("at least 2 samples"), "1 row each");
    assert!(msg(m.simulate_many(&[0.0; 3], &[], 0)).contains("batch of 0"));
    let closed = |gain: Vec<f64>, max_input: f64, w: &[f64], y0: &[f64], u0: &[f64]| {
        let c = ClosedLoop { gain, max_input };
        m.simulate_closed_loop_many(&c, w, y0, u0, 3).map(|r| r.0).unwrap_err().to_string()
    };
    assert!(closed(vec![0.1], 1.0, &[0.0; 30], &[0.0; 12], &[0.0; 6]).contains("gain has 1 entries"));
    assert!(closed(vec![0.1, 0.2], f64::NAN, &[0.0; 30], &[0.0; 12], &[0.0; 6]).contains("max_input"));
    assert!(closed(vec![0.1, 0.2], -1.0, &[0.0; 30], &[0.0; 12], &[0.0; 6]).contains("max_input"));
    assert!(closed(vec![0.1, 0.2], 1.0, &[0.0; 31], &[0.0; 12], &[0.0; 6]).starts_with("w:"));
    assert!(closed(vec![0.1, 0.2], 1.0, &[0.0; 30], &[0.0; 12], &[0.0; 3]).starts_with("u_init"));
    assert!(m.simulate_closed_loop_many(&control, &[0.0; 30], &[0.0; 12], &[0.0; 6], 3).is_ok());
}

#[test]
fn the_block_step_is_the_scalar_step() {
    // One block driven by hand (start, predict, advance) against the scalar free run, through a
    // plan built beforehand and lent (as the vector env does), which is the same layout.
    let (_, m) = models().swap_remove(2);
    let plan = servo_narx::BatchPlan::new(&m);
    let kernel = servo_narx::BatchModel::with_plan(&m, &plan);
    let (l, nu, ny, t) = (m.max_lag(), m.n_inputs, m.n_outputs, 30);
    let u = signals(3, t, nu, 1.0, 31);
    let y0 = signals(3, l, ny, 1.0, 32);
    let mut block = kernel.block::<4>();
    for b in 0..3 {
        kernel.start(&mut block, b, u.rollout(b), y0.rollout(b));
    }
    let scalar: Vec<Signal> = (0..3).map(|b| m.simulate_with(Tanh::Portable, &u.signal(b), &y0.signal(b))).collect();
    for k in l..t {
        kernel.predict::<4, true>(&mut block);
        for (b, s) in scalar.iter().enumerate() {
            for c in 0..ny {
                let y = kernel.physical_output(c, block.y[c][b]);
                assert_eq!(y.to_bits(), s.row(k - l)[c].to_bits(), "step {k}, rollout {b}, output {c}");
            }
            for i in 0..nu {
                block.u[i][b] = kernel.normalise_input(i, u.rollout(b)[k * nu + i]);
            }
        }
        kernel.advance(&mut block);
    }
}
