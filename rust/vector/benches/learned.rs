//! The surrogate's vector form beside the true plant's, no Python: one `Batch::step` of n
//! sub-envs of `Batch::learned` (the default surrogate of `servo-pendulum train`, read from
//! `rust/narx/benches/default_model.txt`) and of `Batch::plant` (the paper preset), both under
//! the LSVF with 0.5 V excitation, as `benchmarks/bench_surrogate_env.py` drives `make_vec`.
//!
//! Run: `cargo bench -p servo-vector --bench learned`. Throughput is in sub-env steps ("items")
//! per second. `frozen` is the batch around a model that costs nothing: the ceiling of any
//! surrogate's speed-up over the plant here; `sketch_f32` a float32 sketch of the surrogate's
//! step (not a product path: what float32 lanes would gain); `network` the default model's
//! network alone, in the same blocks.
use servo_env::EnvConfig;
use servo_narx::{Lags, MapMinMax, NarxModel, Network};
use servo_plant::{ParamError, Params, State};
use servo_surrogate::Surrogate;
use servo_vector::{consecutive_seeds, Batch, BatchOptions, Dynamics, Refusal, Reset, StepOut};
use std::sync::Arc;

fn main() {
    sketch_accuracy();
    divan::main();
}

/// The default model and its LSVF gain (V/m, V s/m, V/rad, V s/rad).
fn default_model() -> (NarxModel, [f64; 4]) {
    let text = include_str!("../../narx/benches/default_model.txt");
    let field = |key: &str| -> Vec<f64> {
        let line = text.lines().find(|l| l.split_whitespace().next() == Some(key)).expect(key);
        line.split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect()
    };
    let lags = Lags { input: 1, output: vec![1; 4] };
    let r = lags.n_regressors(1);
    let weights = field("weights");
    let model = NarxModel {
        lags,
        n_inputs: 1,
        n_outputs: 4,
        input_map: MapMinMax { xmin: field("input_min"), xmax: field("input_max") },
        output_map: MapMinMax { xmin: field("output_min"), xmax: field("output_max") },
        network: Network { n_in: r, hidden: 10, n_out: 4, linear: true, weights: weights.into() },
        increment: false,
    };
    let gain = field("gain");
    (model, [gain[0], gain[1], gain[2], gain[3]])
}

struct Buffers {
    actions: Vec<Vec<f64>>,
    obs: Vec<f32>,
    reward: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    voltage: Vec<f64>,
    time: Vec<f64>,
    k: usize,
}

impl Buffers {
    fn new(n: usize) -> Self {
        // 16 sets of actions, 0.5 V standard deviation (a sum of uniforms), as the Python bench.
        let mut seed = 1u64;
        let mut uniform = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let actions =
            (0..16).map(|_| (0..n).map(|_| (0..12).map(|_| uniform()).sum::<f64>() * 0.5).collect()).collect();
        Buffers {
            actions,
            obs: vec![0.0; 4 * n],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            voltage: vec![0.0; n],
            time: vec![0.0; n],
            k: 0,
        }
    }

    fn step<D: Dynamics>(&mut self, batch: &mut Batch<D>) {
        let out = StepOut {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            voltage: &mut self.voltage,
            time: &mut self.time,
            final_obs: &mut [],
            final_voltage: &mut [],
            final_time: &mut [],
        };
        self.k = (self.k + 1) & 15;
        batch.step(divan::black_box(&self.actions[self.k]), out).unwrap();
    }
}

fn reset<D: Dynamics>(b: &mut Batch<D>) {
    let n = b.len();
    let mut obs = vec![0.0; 4 * n];
    let seeds = consecutive_seeds(0, n).unwrap();
    b.reset(&Reset { seeds: Some(&seeds), ..Reset::default() }, &mut obs).unwrap();
}

fn config() -> EnvConfig {
    EnvConfig { controller: Some(default_model().1), ..EnvConfig::default() }
}

/// The true plant (paper preset): the reference the surrogate is to beat.
#[divan::bench(args = [64, 1024])]
fn plant(bencher: divan::Bencher, n: usize) {
    let mut buf = Buffers::new(n);
    let mut b = Batch::plant(&vec![Params::PAPER; n], config(), BatchOptions::default()).unwrap();
    reset(&mut b);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}

/// The default surrogate.
#[divan::bench(args = [64, 1024])]
fn surrogate(bencher: divan::Bencher, n: usize) {
    let mut buf = Buffers::new(n);
    let s = Arc::new(Surrogate::new(default_model().0, 0.1).unwrap());
    let mut b = Batch::learned(s, n, config(), BatchOptions::default()).unwrap();
    reset(&mut b);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}

/// A model that costs nothing: every sub-env's state stays where it started (eight values, as
/// the default surrogate's). What `Batch::step` does around any model (the LSVF, saturation,
/// reward, termination, observations, time limit), so the ceiling of any surrogate's speed here:
/// `plant / frozen` is the most a model that took no time at all could gain over the plant.
struct Frozen;

impl Dynamics for Frozen {
    type Model = ();

    fn state_len(&self) -> usize {
        8
    }

    fn start(&self, _model: &(), _config: &EnvConfig, observed: &State, state: &mut [f64]) {
        state[..4].copy_from_slice(observed);
        state[4..].fill(0.0);
    }

    fn advance(&self, _model: &(), _config: &EnvConfig, _state: &mut [f64], _voltage: f64) {}

    fn params(&self, _model: &()) -> Option<Params> {
        None
    }

    fn with_params(&self, _model: &(), _params: &Params) -> Result<(), ParamError> {
        Err(ParamError::Unknown { name: "(a frozen model has no physical parameters)".into() })
    }
}

/// The batch around a model that costs nothing ([`Frozen`]).
#[divan::bench(args = [64, 1024])]
fn frozen(bencher: divan::Bencher, n: usize) {
    let mut buf = Buffers::new(n);
    let mut b = Batch::new(Frozen, vec![(); n], vec![config(); n], BatchOptions::default()).unwrap();
    reset(&mut b);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}

// ---- A sketch, not a product path: float32 lanes with fused multiply-adds ----
//
// Issue 15 asked whether float32 lanes (eight per AVX2 vector instead of four) would make the
// surrogate's vector env pay. This is the default model's step in float32: the weights rounded
// to f32, fused multiply-adds, a rational `tanh` (below), the regressors gathered from and the
// predictions shifted into the same float64 delay lines as `LearnedModel`'s, the domain checked
// in float64. `sketch_f32` times it beside `surrogate`; `sketch_accuracy` (run before the
// benches) prints how far its states drift from the float64 batch's. Measured in docs/speed.md.

/// `tanh x ~ x P(x^2) / Q(x^2)` on `|x| <= 9` (clamped beyond, where `tanh` rounds to 1 in f32),
/// a weighted least-squares fit: largest absolute error 3.7e-7 in f32 arithmetic.
const P32: [f32; 5] = [1.0, 0.134_208_78, 0.003_542_489_8, 2.136_01e-5, 1.434_922e-8];
const Q32: [f32; 5] = [1.0, 0.467_542_1, 0.026_056_571, 0.000_336_148_6, 8.193_734e-7];

#[inline(always)]
fn tanh32(x: f32) -> f32 {
    let x = x.clamp(-9.0, 9.0);
    let z = x * x;
    let p = P32[4].mul_add(z, P32[3]).mul_add(z, P32[2]).mul_add(z, P32[1]).mul_add(z, P32[0]);
    let q = Q32[4].mul_add(z, Q32[3]).mul_add(z, Q32[2]).mul_add(z, Q32[1]).mul_add(z, Q32[0]);
    (x * p / q).clamp(-1.0, 1.0)
}

/// The default model's step in float32 lanes ([`P32`]'s note).
struct F32Sketch {
    s: Surrogate,
    r: usize,
    hid: usize,
    /// hidden row i: r weights then bias
    wh: Vec<f32>,
    /// output row o: hid weights, bias, r linear
    wo: Vec<f32>,
    gather: Vec<usize>,
    gu: f64,
    ou: f64,
    out: [(f64, f64); 4],
}

impl F32Sketch {
    fn new(model: NarxModel) -> Self {
        let plan = servo_narx::BatchPlan::new(&model);
        let s = Surrogate::new(model, 0.1).unwrap().with_portable_tanh(true);
        let m = s.model();
        let net = &m.network;
        let (r, hid) = (net.n_in, net.hidden);
        let w = net.weights.as_slice();
        let wh = w[..hid * (r + 1)].iter().map(|&v| v as f32).collect();
        let wo = w[net.output_offset()..].iter().map(|&v| v as f32).collect();
        let depth = m.lags.output.iter().copied().max().unwrap();
        let volts = 4 + 4 * depth;
        let gather = m
            .lags
            .sources(1)
            .iter()
            .map(|src| match *src {
                servo_narx::Source::Input { delay: 1, .. } => usize::MAX,
                servo_narx::Source::Input { delay, .. } => volts + delay - 2,
                servo_narx::Source::Output { delay, channel } => 4 + (delay - 1) * 4 + channel,
            })
            .collect();
        let (gu, ou) = plan.input_coefficients(0);
        let out = std::array::from_fn(|c| plan.output_coefficients(c));
        F32Sketch { s, r, hid, wh, wo, gather, gu, ou, out }
    }

    #[inline(always)]
    fn blocks(&self, states: &mut [f64], voltages: &[f64], refused: &mut [Refusal]) {
        const W: usize = 16;
        let l = self.s.state_len();
        let (r, hid) = (self.r, self.hid);
        let d = self.s.domain();
        let width = hid + 1 + r;
        let mut x = vec![[0f32; W]; r];
        let mut h = vec![[0f32; W]; hid];
        for ((states, voltages), refused) in states.chunks_mut(W * l).zip(voltages.chunks(W)).zip(refused.chunks_mut(W))
        {
            let mut v = [0.0f64; W];
            v[..voltages.len()].copy_from_slice(voltages);
            let mut held = [0f64; W];
            for i in 0..W {
                held[i] = self.gu * v[i] + self.ou;
            }
            for (row, &at) in x.iter_mut().zip(&self.gather) {
                if at == usize::MAX {
                    for i in 0..W {
                        row[i] = held[i] as f32;
                    }
                } else {
                    for (lane, st) in states.chunks_exact(l).enumerate() {
                        row[lane] = st[at] as f32;
                    }
                }
            }
            for (i, a) in h.iter_mut().enumerate() {
                let row = &self.wh[i * (r + 1)..(i + 1) * (r + 1)];
                let mut n = [row[r]; W];
                for (wv, xm) in row[..r].iter().zip(&x) {
                    for k in 0..W {
                        n[k] = wv.mul_add(xm[k], n[k]);
                    }
                }
                *a = n.map(tanh32);
            }
            let mut y = [[0f32; W]; 4];
            for (o, yo) in y.iter_mut().enumerate() {
                let row = &self.wo[o * width..(o + 1) * width];
                let mut acc = [row[hid]; W];
                for (wv, a) in row[..hid].iter().zip(&h) {
                    for k in 0..W {
                        acc[k] = wv.mul_add(a[k], acc[k]);
                    }
                }
                for (wv, xm) in row[hid + 1..].iter().zip(&x) {
                    for k in 0..W {
                        acc[k] = wv.mul_add(xm[k], acc[k]);
                    }
                }
                *yo = acc;
            }
            let mut next = [[0f64; W]; 4];
            let mut inside = [true; W];
            for i in 0..W {
                inside[i] = d.voltage_low <= v[i] && v[i] <= d.voltage_high;
            }
            for c in 0..4 {
                let (g, o) = self.out[c];
                for i in 0..W {
                    next[c][i] = (y[c][i] as f64 - o) / g;
                    inside[i] &= d.state_low[c] <= next[c][i] && next[c][i] <= d.state_high[c];
                }
            }
            for (lane, (st, rf)) in states.chunks_exact_mut(l).zip(refused.iter_mut()).enumerate() {
                if !inside[lane] {
                    *rf = Refusal { code: 1, value: 0.0 };
                    continue;
                }
                *rf = Refusal::NONE;
                for c in 0..4 {
                    st[4 + c] = y[c][lane] as f64;
                    st[c] = next[c][lane];
                }
            }
        }
    }
}

#[target_feature(enable = "avx2,fma")]
unsafe fn sketch_avx2_fma(s: &F32Sketch, states: &mut [f64], voltages: &[f64], refused: &mut [Refusal]) {
    s.blocks(states, voltages, refused)
}

impl Dynamics for F32Sketch {
    type Model = ();
    fn state_len(&self) -> usize {
        self.s.state_len()
    }
    fn start(&self, _model: &(), config: &EnvConfig, observed: &State, state: &mut [f64]) {
        self.s.start(observed, config.dt, |st| config.applied_voltage(st, 0.0), state).unwrap();
    }
    fn advance(&self, _model: &(), _config: &EnvConfig, _state: &mut [f64], _voltage: f64) {
        unreachable!()
    }
    fn advance_many_checked(
        &self,
        _m: &[()],
        _c: &[EnvConfig],
        states: &mut [f64],
        voltages: &[f64],
        refused: &mut [Refusal],
    ) {
        assert!(std::is_x86_feature_detected!("fma") && std::is_x86_feature_detected!("avx2"));
        unsafe { sketch_avx2_fma(self, states, voltages, refused) }
    }
    fn params(&self, _model: &()) -> Option<Params> {
        None
    }
    fn with_params(&self, _model: &(), _params: &Params) -> Result<(), ParamError> {
        Err(ParamError::Unknown { name: "sketch".into() })
    }
}

/// The float32 sketch ([`F32Sketch`]).
#[divan::bench(args = [64, 1024])]
fn sketch_f32(bencher: divan::Bencher, n: usize) {
    let mut buf = Buffers::new(n);
    let mut b =
        Batch::new(F32Sketch::new(default_model().0), vec![(); n], vec![config(); n], BatchOptions::default()).unwrap();
    reset(&mut b);
    bencher.counter(divan::counter::ItemsCount::new(n)).bench_local(|| buf.step(&mut b));
}

/// The float32 sketch against the float64 batch under the same actions from the same starts:
/// the largest difference over 999 steps of 1,024 sub-envs, per state, over the domain's span.
fn sketch_accuracy() {
    let n = 1024;
    let mut a = Buffers::new(n);
    let mut bb = Buffers::new(n);
    let mut f32b =
        Batch::new(F32Sketch::new(default_model().0), vec![(); n], vec![config(); n], BatchOptions::default()).unwrap();
    let s = Arc::new(Surrogate::new(default_model().0, 0.1).unwrap());
    let mut f64b = Batch::learned(s.clone(), n, config(), BatchOptions::default()).unwrap();
    reset(&mut f32b);
    reset(&mut f64b);
    let d = s.domain();
    let mut worst = [0f64; 4];
    for _ in 0..999 {
        a.step(&mut f32b);
        bb.step(&mut f64b);
        for i in 0..n {
            let (p, q) = (f32b.state(i), f64b.state(i));
            for c in 0..4 {
                worst[c] = worst[c].max((p[c] - q[c]).abs() / (d.state_high[c] - d.state_low[c]));
            }
        }
    }
    eprintln!("sketch f32 vs f64 over 999 steps x {n} sub-envs, largest |diff| / domain span per state: {worst:?}");
}

/// The default surrogate's network alone (`BatchModel::predict`, portable `tanh`, in the blocks
/// of `LearnedModel`), 64 blocks of 16 = 1,024 sub-envs from fixed regressors: what the
/// `surrogate` row spends on the network, the rest being the gather, domain check and shift
/// around it and the batch (`frozen`).
#[divan::bench]
fn network(bencher: divan::Bencher) {
    use servo_narx::{BatchModel, Block, LANES};
    struct Predict<'a>(&'a BatchModel<'a>, &'a mut [Block<LANES>]);
    impl servo_simd::Kernel for Predict<'_> {
        type Output = ();
        #[inline(always)]
        fn run<L: servo_simd::Lanes>(self) {
            for block in self.1.iter_mut() {
                self.0.predict::<LANES, true>(block);
            }
        }
    }
    let model = default_model().0;
    let batch = BatchModel::new(&model);
    // Regressors spread over [-0.8, 0.8], inside the normalised training range.
    let mut blocks: Vec<Block<LANES>> = (0..1024 / LANES)
        .map(|b| {
            let mut block = batch.block::<LANES>();
            for (j, row) in block.x.iter_mut().enumerate() {
                for (lane, v) in row.iter_mut().enumerate() {
                    *v = 0.8 * (((b * LANES + lane) * 7 + j) as f64 * 0.37).sin();
                }
            }
            block
        })
        .collect();
    let simd = servo_simd::Simd::detect();
    bencher
        .counter(divan::counter::ItemsCount::new(1024usize))
        .bench_local(|| servo_simd::dispatch(simd, Predict(&batch, &mut blocks)));
}
