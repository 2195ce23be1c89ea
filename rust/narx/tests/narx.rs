use nalgebra::{DMatrix, DVector};
use servo_lm::{LeastSquaresProblem, Options, StopReason};
use servo_narx::{
    ClosedLoop, Division, Episode, FitOptions, Lags, NarxModel, NarxProblem, Network, Normalization, RefineEpisode,
    RefineOptions, SampleSet, Signal, Structure,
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

fn problem_with(hidden: usize, scale: Vec<f64>, linear: bool) -> (NarxProblem, DVector<f64>) {
    let lags = Lags { input: 2, output: vec![2, 1] };
    let r = lags.n_regressors(1);
    let mut net = Network::nguyen_widrow(r, hidden, 2, 3);
    if linear {
        net = net.with_linear_term();
        let (off, width) = (net.output_offset(), net.row_width());
        for c in 0..2 {
            for m in hidden + 1..width {
                net.weights[off + c * width + m] = 0.3 - 0.1 * m as f64 + 0.2 * c as f64;
            }
        }
    }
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
    for (hidden, linear) in [(5, false), (5, true), (0, true)] {
        jacobian_check(hidden, linear);
    }
}

fn jacobian_check(hidden: usize, linear: bool) {
    let (mut p, w) = problem_with(hidden, vec![1.7, 0.4], linear);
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
    for (threads, hidden, linear) in [(1, 7, false), (2, 7, false), (2, 7, true), (1, 0, true)] {
        let (mut p, w) = problem_with(hidden, vec![2.5, 0.3], linear);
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
    let fit = |eps: &[Episode], o: FitOptions| NarxModel::fit(eps, &o, &mut ()).unwrap_err().to_string();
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

#[test]
fn linear_term_alone_is_least_squares_arx() {
    let data = [toy_episode(400, 5)];
    let lags = Lags { input: 1, output: vec![1, 1] };
    let options = FitOptions {
        lags: lags.clone(),
        hidden: 0,
        structure: Structure::LinearTansig,
        division: Division::None,
        train: Options { epochs: 0, ..Options::default() },
        ..FitOptions::default()
    };
    let m = NarxModel::fit(&data, &options, &mut ()).unwrap().model;
    // Least squares in physical units by the normal equations: y(k) = A [u(k-1), y(k-1)] + b.
    let ep = &data[0];
    let n = ep.y.rows();
    let mut x = DMatrix::zeros(n - 1, 4);
    let mut t = DMatrix::zeros(n - 1, 2);
    for k in 1..n {
        x[(k - 1, 0)] = ep.u.row(k - 1)[0];
        x[(k - 1, 1)] = ep.y.row(k - 1)[0];
        x[(k - 1, 2)] = ep.y.row(k - 1)[1];
        x[(k - 1, 3)] = 1.0;
        t[(k - 1, 0)] = ep.y.row(k)[0];
        t[(k - 1, 1)] = ep.y.row(k)[1];
    }
    let coef = (x.transpose() * &x).cholesky().unwrap().solve(&(x.transpose() * &t));
    let arx = &x * coef;
    let pred = m.predict(&ep.u, &ep.y);
    for k in 0..n - 1 {
        for c in 0..2 {
            assert!((pred.row(k)[c] - arx[(k, c)]).abs() < 1e-10, "sample {k} output {c}");
        }
    }
    // Training a linear problem from its optimum cannot improve it: LM stops on min_grad at once.
    let trained = NarxModel::fit(&data, &FitOptions { train: Options::default(), ..options }, &mut ()).unwrap();
    assert!(trained.training.history.len() <= 2, "{} epochs", trained.training.history.len());
}

#[test]
fn linear_tansig_starts_at_arx_and_improves_on_it() {
    let data = [toy_episode(600, 1)];
    let base = FitOptions {
        lags: Lags { input: 2, output: vec![2, 2] },
        hidden: 6,
        structure: Structure::LinearTansig,
        division: Division::None,
        ..FitOptions::default()
    };
    let start = NarxModel::fit(
        &data,
        &FitOptions { train: Options { epochs: 0, ..Options::default() }, ..base.clone() },
        &mut (),
    )
    .unwrap();
    let arx = NarxModel::fit(
        &data,
        &FitOptions { hidden: 0, train: Options { epochs: 0, ..Options::default() }, ..base.clone() },
        &mut (),
    )
    .unwrap();
    let trained =
        NarxModel::fit(&data, &FitOptions { train: Options { epochs: 50, ..Options::default() }, ..base }, &mut ())
            .unwrap();
    let (p0, parx, p1) = (start.training.best_perf, arx.training.best_perf, trained.training.best_perf);
    assert!((p0 - parx).abs() < 1e-12 * parx, "start {p0} vs ARX {parx}: the tansig part starts silent");
    assert!(p1 < 0.1 * parx, "trained {p1} vs ARX {parx}: the toy system's tanh is learnt");
}

#[test]
fn increment_models_predict_the_same_system() {
    let data = [toy_episode(600, 1)];
    let options = FitOptions {
        lags: Lags { input: 1, output: vec![1, 1] },
        hidden: 5,
        structure: Structure::LinearTansig,
        increment: true,
        division: Division::None,
        train: Options { epochs: 60, ..Options::default() },
        ..FitOptions::default()
    };
    let m = NarxModel::fit(&data, &options, &mut ()).unwrap().model;
    assert!(m.increment);
    let test = toy_episode(200, 4);
    let one = m.predict(&test.u, &test.y);
    let free = m.simulate(&test.u, &test.y);
    let err = |a: &Signal| (0..a.rows()).map(|k| (a.row(k)[0] - test.y.row(k + 1)[0]).abs()).fold(0.0, f64::max);
    // Without y(k-1) added back consistently the errors would be of the order of the signal (1).
    assert!(err(&one) < 0.03 && err(&free) < 0.05, "one-step {} free run {}", err(&one), err(&free));
    let bad = FitOptions { lags: Lags { input: 1, output: vec![1, 0] }, ..options };
    assert!(NarxModel::fit(&data, &bad, &mut ()).unwrap_err().to_string().contains("increment"));
}

#[test]
fn refinement_lowers_the_free_run_error() {
    let data = [toy_episode(800, 1)];
    let options = FitOptions {
        lags: Lags { input: 2, output: vec![2, 2] },
        hidden: 4,
        seed: 2,
        structure: Structure::Paper,
        train: Options { epochs: 8, ..Options::default() },
        ..FitOptions::default()
    };
    let m = NarxModel::fit(&data, &options, &mut ()).unwrap().model;
    let episodes = [RefineEpisode { u: data[0].u.clone(), y: data[0].y.clone(), control: None }];
    let ropts =
        RefineOptions { horizon: 20, train: Options { epochs: 30, ..Options::default() }, ..RefineOptions::default() };
    let refined = m.refine(&episodes, &ropts, &mut ()).unwrap();
    let t = &refined.training;
    assert!(refined.windows[0] > 20 && refined.windows[1] > 3, "{:?}", refined.windows);
    assert!(t.best_perf < 0.5 * t.history[0].perf, "windowed free-run MSE {} -> {}", t.history[0].perf, t.best_perf);
    let test = toy_episode(400, 7);
    let free_err = |model: &NarxModel| {
        let s = model.k_step(&test.u, &test.y, 20);
        (0..s.rows()).map(|k| (s.row(k)[0] - test.y.row(k + 21)[0]).powi(2)).sum::<f64>()
    };
    assert!(free_err(&refined.model) < free_err(&m), "20-step error on new data falls");
    let too_long = RefineOptions { horizon: 900, ..ropts };
    assert!(m.refine(&episodes, &too_long, &mut ()).unwrap_err().to_string().contains("long enough"));
}

#[test]
fn regressor_jacobian_matches_finite_differences() {
    let data = [toy_episode(400, 1)];
    for (structure, increment) in [(Structure::Paper, false), (Structure::LinearTansig, true)] {
        let options = FitOptions {
            lags: Lags { input: 1, output: vec![1, 1] },
            hidden: 4,
            structure,
            increment,
            train: Options { epochs: 10, ..Options::default() },
            ..FitOptions::default()
        };
        let m = NarxModel::fit(&data, &options, &mut ()).unwrap().model;
        let one_step = |x: &[f64]| {
            let u = Signal::new(vec![x[0], 0.0], 1);
            let y = Signal::new(vec![x[1], x[2], 0.0, 0.0], 2);
            m.predict(&u, &y).data
        };
        let x0 = [0.3, -0.2, 0.1];
        let jac = m.regressor_jacobian(&x0);
        for col in 0..3 {
            let h = 1e-6;
            let (mut xp, mut xm) = (x0, x0);
            xp[col] += h;
            xm[col] -= h;
            let (fp, fm) = (one_step(&xp), one_step(&xm));
            for c in 0..2 {
                let fd = (fp[c] - fm[c]) / (2.0 * h);
                assert!((fd - jac[c * 3 + col]).abs() < 1e-6 * fd.abs().max(1.0), "{structure:?} d y{c} / d x{col}");
            }
        }
    }
}

#[test]
fn errors_name_their_field_and_option_names_parse() {
    let ep = toy_episode(50, 1);
    let lags = Lags { input: 2, output: vec![2, 2] };
    let e =
        NarxModel::fit(std::slice::from_ref(&ep), &FitOptions { lags, hidden: 0, ..FitOptions::default() }, &mut ())
            .unwrap_err();
    assert!(matches!(e, servo_narx::NarxError::Option { field: "hidden", .. }), "{e:?}");
    let e = NarxModel::fit(&[], &FitOptions::default(), &mut ()).unwrap_err();
    assert_eq!(e.field(), "episodes");
    assert_eq!("block".parse::<servo_narx::Division>(), Ok(servo_narx::Division::Block));
    assert_eq!("linear+tansig".parse::<servo_narx::Structure>(), Ok(servo_narx::Structure::LinearTansig));
    let e = "blocks".parse::<servo_narx::Division>().unwrap_err();
    assert_eq!(e.to_string(), r#"division must be "random", "block" or "none", got "blocks""#);
    assert_eq!(e.field(), "division");
}

#[test]
fn normal_equations_over_pieces_do_not_depend_on_the_thread_count() {
    // 3,000 samples: six pieces of 500, taken by however many workers there are.
    let (r, hidden, q) = (6, 9, 3000);
    let net = Network::nguyen_widrow(r, hidden, 2, 5);
    let x: Vec<f64> = (0..q * r).map(|i| (((i * 7919) % 2000) as f64 / 1000.0 - 1.0) * 0.8).collect();
    let t: Vec<f64> = (0..q * 2).map(|i| ((i * 104729) % 2000) as f64 / 1000.0 - 1.0).collect();
    let w = net.weights.clone();
    let mut p = NarxProblem::new(net, SampleSet { x, t }, None, None, vec![2.5, 0.3]);
    let n = p.n_params();
    let mut solve = |threads: usize| {
        p.threads = threads;
        let (mut jj, mut je) = (DMatrix::zeros(n, n), DVector::zeros(n));
        let sse = p.normal_equations(&w, &mut jj, &mut je).unwrap();
        (jj, je, sse, p.sse(&w).unwrap())
    };
    let one = solve(1);
    for threads in [2, 3, 8] {
        assert_eq!(solve(threads), one, "{threads} threads");
    }
    // And the pieces add up to the dense J'J.
    let (mut jj2, mut je2) = (DMatrix::zeros(n, n), DVector::zeros(n));
    let (mut e, mut j) = (DVector::zeros(0), DMatrix::zeros(0, n));
    for b in 0..p.n_blocks() {
        p.block(&w, b, &mut e, &mut j).unwrap();
        jj2 += j.transpose() * &j;
        je2 += j.transpose() * &e;
    }
    assert!((&one.0 - &jj2).amax() < 1e-9 * jj2.amax());
    assert!((&one.1 - &je2).amax() < 1e-9 * je2.amax().max(1.0));
}
