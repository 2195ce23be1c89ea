use nalgebra::{DMatrix, DVector};
use servo_lm::{LeastSquaresProblem, Options, StopReason};
use servo_narx::{
    ClosedLoop, Division, Episode, FitOptions, Lags, NarxModel, NarxProblem, Network, Normalization, SampleSet, Signal,
};

/// A small damped second-order system with a tanh nonlinearity, 1 input, 2 outputs.
fn toy_episode(t: usize, seed: u64) -> Episode {
    let mut u = Vec::with_capacity(t);
    let mut y = Vec::with_capacity(2 * t);
    let (mut a, mut b) = (0.0f64, 0.0f64);
    let mut s = seed;
    for _ in 0..t {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let v = ((s >> 33) as f64 / (1u64 << 31) as f64) * 2.0 - 1.0;
        y.push(a);
        y.push(b);
        u.push(v);
        let na = 0.8 * a + 0.3 * b.tanh() + 0.5 * v;
        let nb = -0.2 * a + 0.7 * b + 0.1 * v;
        a = na;
        b = nb;
    }
    Episode { u: Signal::new(u, 1), y: Signal::new(y, 2) }
}

fn problem(hidden: usize, scale: Vec<f64>) -> (NarxProblem, DVector<f64>) {
    let lags = Lags { input: 2, output: vec![2, 1] };
    let r = lags.n_regressors(1);
    let net = Network::nguyen_widrow(r, hidden, 2, 3);
    let q = 300;
    let x: Vec<f64> = (0..q * r).map(|i| (((i * 7919) % 2000) as f64 / 1000.0 - 1.0) * 0.8).collect();
    let t: Vec<f64> = (0..q * 2).map(|i| ((i * 104729) % 2000) as f64 / 1000.0 - 1.0).collect();
    let w = net.weights.clone();
    (
        {
            let mut p = NarxProblem::new(net, SampleSet { x, t }, None, None, scale);
            p.block_samples = 64;
            p.threads = 2;
            p
        },
        w,
    )
}

#[test]
fn analytic_jacobian_matches_finite_differences() {
    let (mut p, w) = problem(5, vec![1.7, 0.4]);
    let (mut e, mut j) = (DVector::zeros(0), DMatrix::zeros(0, 0));
    p.block(&w, 1, &mut e, &mut j).unwrap();
    let h = 1e-6;
    for col in 0..w.len() {
        let (mut wp, mut wm) = (w.clone(), w.clone());
        wp[col] += h;
        wm[col] -= h;
        let (mut ep, mut em, mut scratch) = (DVector::zeros(0), DVector::zeros(0), DMatrix::zeros(0, 0));
        p.block(&wp, 1, &mut ep, &mut scratch).unwrap();
        p.block(&wm, 1, &mut em, &mut scratch).unwrap();
        let fd = (ep - em) / (2.0 * h);
        let err = (&fd - j.column(col)).amax();
        assert!(err < 1e-7 * fd.amax().max(1.0), "column {col}: {err}");
    }
}

#[test]
fn structured_normal_equations_equal_the_dense_ones() {
    for threads in [1, 2] {
        let (mut p, w) = problem(7, vec![2.5, 0.3]);
        p.threads = threads;
        let n = p.n_params();
        let (mut jj, mut je) = (DMatrix::zeros(n, n), DVector::zeros(n));
        let sse = p.normal_equations(&w, &mut jj, &mut je).unwrap();
        // The trait's default: accumulate dense blocks.
        let (mut jj2, mut je2) = (DMatrix::zeros(n, n), DVector::zeros(n));
        let mut sse2 = 0.0;
        let (mut e, mut j) = (DVector::zeros(0), DMatrix::zeros(0, n));
        for b in 0..p.n_blocks() {
            p.block(&w, b, &mut e, &mut j).unwrap();
            jj2 += j.transpose() * &j;
            je2 += j.transpose() * &e;
            sse2 += e.norm_squared();
        }
        assert!((&jj - &jj2).amax() < 1e-9 * jj2.amax(), "threads {threads}: J'J differs by {}", (&jj - &jj2).amax());
        assert!((&je - &je2).amax() < 1e-9 * je2.amax().max(1.0));
        assert!((sse - sse2).abs() < 1e-9 * sse2);
        assert!((sse - p.sse(&w).unwrap()).abs() < 1e-9 * sse);
        // After sse(w) the forward pass is cached; a stale cache (other weights) must not be used.
        let (mut jj3, mut je3) = (DMatrix::zeros(n, n), DVector::zeros(n));
        p.normal_equations(&w, &mut jj3, &mut je3).unwrap();
        assert_eq!((&jj3, &je3), (&jj, &je), "cached forward pass gives the same normal equations");
        let mut w2 = w.clone();
        w2[0] += 0.1;
        p.sse(&w2).unwrap();
        p.normal_equations(&w, &mut jj3, &mut je3).unwrap();
        assert_eq!((&jj3, &je3), (&jj, &je), "a stale cache is ignored");
    }
}

#[test]
fn training_fits_a_nonlinear_system_and_predictions_agree() {
    let data = [toy_episode(600, 1), toy_episode(400, 2)];
    let options = FitOptions {
        lags: Lags { input: 2, output: vec![2, 2] },
        hidden: 6,
        seed: 4,
        division: Division::Block,
        train: Options { epochs: 200, ..Options::default() },
        ..FitOptions::default()
    };
    let fitted = NarxModel::fit(&data, &options, &mut ()).unwrap();
    let t = &fitted.training;
    assert!(t.best_perf < 1e-4 * t.history[0].perf, "perf {} -> {}", t.history[0].perf, t.best_perf);
    assert_eq!(fitted.counts.iter().sum::<usize>(), 598 + 398);
    assert!(matches!(
        t.stop_reason,
        StopReason::Validation | StopReason::MinGrad | StopReason::MaxEpochs | StopReason::MaxMu
    ));

    let m = &fitted.model;
    let test = toy_episode(300, 9);
    let one = m.predict(&test.u, &test.y);
    assert_eq!(one.rows(), 298);
    let k1 = m.k_step(&test.u, &test.y, 1);
    assert_eq!(one, k1, "k = 1 is the one-step prediction");
    let k5 = m.k_step(&test.u, &test.y, 5);
    assert_eq!(k5.rows(), 294);
    let free = m.simulate(&test.u, &test.y);
    assert_eq!(free.rows(), 298);
    // Free run agrees with the last k-step column for the first window: both start from measured data at L.
    assert_eq!(free.row(4), k5.row(0));
    let rms = |a: &Signal, offset: usize| {
        let mut s = 0.0;
        for k in 0..a.rows() {
            s += (a.row(k)[0] - test.y.row(k + offset)[0]).powi(2);
        }
        (s / a.rows() as f64).sqrt()
    };
    assert!(rms(&one, 2) < 0.02, "one-step rms {}", rms(&one, 2));
    assert!(rms(&free, 2) < 0.2, "free-run rms {}", rms(&free, 2));
}

#[test]
fn closed_loop_with_teacher_forcing_equals_one_step_prediction() {
    let data = [toy_episode(500, 3)];
    let options = FitOptions {
        lags: Lags { input: 2, output: vec![2, 2] },
        hidden: 4,
        train: Options { epochs: 20, ..Options::default() },
        ..FitOptions::default()
    };
    let m = NarxModel::fit(&data, &options, &mut ()).unwrap().model;
    // Make the measured voltages the output of a loop: u = sat(-K y + w), so w = u + K y.
    let gain = vec![0.3, -0.2];
    let ep = &data[0];
    let t = ep.y.rows();
    let mut w = Signal::zeros(t, 1);
    for k in 0..t {
        w.row_mut(k)[0] = ep.u.row(k)[0] + gain[0] * ep.y.row(k)[0] + gain[1] * ep.y.row(k)[1];
    }
    let cl = ClosedLoop { gain, max_input: f64::INFINITY };
    let (y_forced, u_forced) = m.simulate_closed_loop(&cl, &w, &ep.y, &ep.u, Some(&ep.y));
    let one = m.predict(&ep.u, &ep.y);
    for k in 0..one.rows() {
        for c in 0..2 {
            assert!((y_forced.row(k)[c] - one.row(k)[c]).abs() < 1e-12);
        }
        assert!((u_forced.row(k)[0] - ep.u.row(k + 2)[0]).abs() < 1e-12);
    }
    // Without forcing the loop runs on the model's own states and differs.
    let (y_free, _) = m.simulate_closed_loop(&cl, &w, &ep.y, &ep.u, None);
    assert_ne!(y_free, y_forced);
}

#[test]
fn bad_inputs_are_named() {
    let ep = toy_episode(50, 1);
    let fit = |eps: &[Episode], o: FitOptions| NarxModel::fit(eps, &o, &mut ()).unwrap_err().0;
    let lags2 = Lags { input: 2, output: vec![2, 2] };
    assert!(fit(
        std::slice::from_ref(&ep),
        FitOptions { lags: Lags { input: 60, output: vec![1, 1] }, ..FitOptions::default() }
    )
    .contains("not shorter than the data"));
    assert!(fit(std::slice::from_ref(&ep), FitOptions { lags: lags2.clone(), hidden: 0, ..FitOptions::default() })
        .contains("hidden"));
    assert!(fit(
        std::slice::from_ref(&ep),
        FitOptions { lags: Lags { input: 2, output: vec![2] }, ..FitOptions::default() }
    )
    .contains("output_lags"));
    let mut nan = ep.clone();
    nan.y.data[7] = f64::NAN;
    assert!(fit(&[nan], FitOptions { lags: lags2.clone(), ..FitOptions::default() }).contains("NaN"));
    let short = Episode { u: Signal::new(vec![0.0; 10], 1), y: ep.y.clone() };
    assert!(fit(&[short], FitOptions { lags: lags2, ..FitOptions::default() }).contains("samples"));
    let _ = Normalization::Standard;
}
