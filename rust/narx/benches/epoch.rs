//! One trainlm epoch's normal equations for the paper's largest network: hidden = 100, lags 2/2,
//! 1 input, 4 outputs, 4,200 training samples. Run: `cargo bench -p servo-narx`.
use nalgebra::{DMatrix, DVector};
use servo_lm::LeastSquaresProblem;
use servo_narx::{Lags, NarxModel, NarxProblem, Network};

fn main() {
    divan::main();
}

fn problem(threads: usize) -> (NarxProblem, DVector<f64>) {
    let lags = Lags { input: 2, output: vec![2; 4] };
    let r = lags.n_regressors(1);
    let net = Network::nguyen_widrow(r, 100, 4, 1);
    let q = 4200;
    let x: Vec<f64> = (0..q * r).map(|i| ((i * 7919) % 2000) as f64 / 1000.0 - 1.0).collect();
    let t: Vec<f64> = (0..q * 4).map(|i| ((i * 104729) % 2000) as f64 / 1000.0 - 1.0).collect();
    let w = net.weights.clone();
    let _ = NarxModel::max_lag;
    let p = NarxProblem {
        shape: net,
        train: servo_narx_samples(x, t),
        validation: None,
        test: None,
        error_scale: vec![1.0; 4],
        block_samples: 256,
        threads,
    };
    (p, w)
}

fn servo_narx_samples(x: Vec<f64>, t: Vec<f64>) -> servo_narx::SampleSet {
    servo_narx::SampleSet { x, t }
}

#[divan::bench(args = [1, 2], sample_count = 10)]
fn normal_equations_h100(bencher: divan::Bencher, threads: usize) {
    let (mut p, w) = problem(threads);
    let n = p.n_params();
    let mut jj = DMatrix::zeros(n, n);
    let mut je = DVector::zeros(n);
    bencher.bench_local(|| p.normal_equations(&w, &mut jj, &mut je).unwrap());
}

#[divan::bench(sample_count = 10)]
fn cholesky_step_h100(bencher: divan::Bencher) {
    let (mut p, w) = problem(2);
    let n = p.n_params();
    let mut jj = DMatrix::zeros(n, n);
    let mut je = DVector::zeros(n);
    p.normal_equations(&w, &mut jj, &mut je).unwrap();
    bencher.bench_local(|| {
        let mut m = &jj / 16800.0 + DMatrix::identity(n, n) * 1e-3;
        servo_lm::cholesky_in_place(&mut m);
        servo_lm::cholesky_solve(&m, &je)
    });
}
