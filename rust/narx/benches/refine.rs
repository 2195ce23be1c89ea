//! One refinement epoch's pieces: the windowed free-run normal equations and SSE, linear+tansig
//! network with lags 1 (r = 5), 4 outputs, 10,000 samples in 50-step open-loop windows.
//! Run: `cargo bench -p servo-narx --bench refine`.
use nalgebra::{DMatrix, DVector};
use servo_lm::LeastSquaresProblem;
use servo_narx::{FreeRunProblem, Lags, MapMinMax, NarxModel, Network, RefineEpisode, Signal};

fn main() {
    divan::main();
}

fn problem(hidden: usize) -> (FreeRunProblem, DVector<f64>) {
    let lags = Lags { input: 1, output: vec![1; 4] };
    let mut net = Network::nguyen_widrow(lags.n_regressors(1), hidden, 4, 1).with_linear_term();
    for v in net.weights.iter_mut() {
        *v *= 0.3;
    }
    let model = NarxModel {
        lags,
        n_inputs: 1,
        n_outputs: 4,
        input_map: MapMinMax { xmin: vec![-1.0], xmax: vec![1.0] },
        output_map: MapMinMax { xmin: vec![-1.0; 4], xmax: vec![1.0; 4] },
        network: net,
        increment: false,
    };
    let t = 10_000;
    let u: Vec<f64> = (0..t).map(|k| ((k * 7919) % 2000) as f64 / 1000.0 - 1.0).collect();
    let y: Vec<f64> = (0..4 * t).map(|i| ((i * 104729) % 2000) as f64 / 2000.0 - 0.5).collect();
    let episodes = [RefineEpisode { u: Signal::new(u, 1), y: Signal::new(y, 4), control: None }];
    let mut p = FreeRunProblem::new(&model, &episodes, 50, 0);
    p.threads = 2;
    let w = model.network.weights.clone();
    (p, w)
}

#[divan::bench(args = [10, 30], sample_count = 10)]
fn normal_equations(bencher: divan::Bencher, hidden: usize) {
    let (mut p, w) = problem(hidden);
    let n = p.n_params();
    let (mut jj, mut je) = (DMatrix::zeros(n, n), DVector::zeros(n));
    bencher.bench_local(|| p.normal_equations(&w, &mut jj, &mut je).unwrap());
}

#[divan::bench(args = [10, 30], sample_count = 20)]
fn sse(bencher: divan::Bencher, hidden: usize) {
    let (mut p, w) = problem(hidden);
    bencher.bench_local(|| p.sse(&w).unwrap());
}
