//! One trainlm epoch's normal equations for the paper's largest network: hidden = 100, lags 2/2,
//! 1 input, 4 outputs, 4,200 training samples. Run: `cargo bench -p servo-narx`.
use nalgebra::{DMatrix, DVector};
use servo_lm::LeastSquaresProblem;
use servo_narx::{Lags, NarxProblem, Network, SampleSet};

fn main() {
    divan::main();
}

fn problem(hidden: usize, threads: usize) -> (NarxProblem, DVector<f64>) {
    let lags = Lags { input: 2, output: vec![2; 4] };
    let r = lags.n_regressors(1);
    let net = Network::nguyen_widrow(r, hidden, 4, 1);
    let q = 4200;
    let x: Vec<f64> = (0..q * r).map(|i| ((i * 7919) % 2000) as f64 / 1000.0 - 1.0).collect();
    let t: Vec<f64> = (0..q * 4).map(|i| ((i * 104729) % 2000) as f64 / 1000.0 - 1.0).collect();
    let w = net.weights.clone();
    let mut p = NarxProblem::new(net, SampleSet { x, t }, None, None, vec![1.0; 4]);
    p.threads = threads;
    (p, w)
}

#[divan::bench(args = [1, 2], sample_count = 10)]
fn normal_equations_h100(bencher: divan::Bencher, threads: usize) {
    let (mut p, w) = problem(100, threads);
    let n = p.n_params();
    let mut jj = DMatrix::zeros(n, n);
    let mut je = DVector::zeros(n);
    bencher.bench_local(|| p.normal_equations(&w, &mut jj, &mut je).unwrap());
}

#[divan::bench(sample_count = 10)]
fn cholesky_step_h100(bencher: divan::Bencher) {
    let (mut p, w) = problem(100, 2);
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

#[divan::bench(args = [1, 2], sample_count = 50)]
fn normal_equations_h10(bencher: divan::Bencher, threads: usize) {
    let (mut p, w) = problem(10, threads);
    let n = p.n_params();
    let mut jj = DMatrix::zeros(n, n);
    let mut je = DVector::zeros(n);
    bencher.bench_local(|| p.normal_equations(&w, &mut jj, &mut je).unwrap());
}

#[divan::bench(sample_count = 50)]
fn sse_h10(bencher: divan::Bencher) {
    let (mut p, w) = problem(10, 1);
    bencher.bench_local(|| p.sse(&w).unwrap());
}
