use crate::mapminmax::MapMinMax;
use crate::network::Network;
use crate::problem::{NarxProblem, SampleSet};
use crate::regressors::Lags;
use crate::Signal;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use servo_lm::{LmError, Observer, Options, TrainError, Training};
use std::fmt;

/// How the regression samples are split into training, validation and test sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Division {
    /// `dividerand`: time steps at random (narxnet's default; validation interleaves training).
    Random,
    /// `divideblock`: contiguous blocks in time, training first, then validation, then test.
    Block,
    /// Everything trains; no validation stop.
    None,
}

/// The unit the training errors are measured in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Normalization {
    /// Target units: the output with the largest range dominates (the toolbox's default).
    None,
    /// mapminmax units: every output counts alike.
    Standard,
}

/// One contiguous record: inputs `u` (T x n_u) and outputs `y` (T x n_y).
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub u: Signal,
    pub y: Signal,
}

/// The network's structure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Structure {
    /// The paper's (narxnet's): one tansig hidden layer, linear outputs.
    Paper,
    /// A linear term over the same regressors in parallel with the tansig layer: the hidden layer
    /// starts from Nguyen-Widrow with zero output weights and the linear part from least squares,
    /// so training starts exactly at the least-squares ARX model and (trainlm accepting only
    /// steps that lower the error) can only improve on it. The first step moves the output
    /// weights, whose Jacobian `a` is not zero; the hidden weights follow from the next.
    LinearTansig,
}

/// Everything [`NarxModel::fit`] needs besides the data.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    pub lags: Lags,
    pub hidden: usize,
    pub seed: u64,
    pub division: Division,
    /// Fractions for training, validation, test (validation and test counts are rounded).
    pub ratios: [f64; 3],
    pub normalization: Normalization,
    pub structure: Structure,
    /// Predict the increment `y(k) - y(k-1)` (added to the last output); needs every output fed back.
    pub increment: bool,
    pub train: Options,
    pub threads: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            lags: Lags { input: 2, output: vec![2] },
            hidden: 10,
            seed: 0,
            division: Division::Random,
            ratios: [0.70, 0.15, 0.15],
            normalization: Normalization::None,
            structure: Structure::Paper,
            increment: false,
            train: Options::default(),
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

/// Bad data or options, or a model whose parts disagree; every variant names the field.
#[derive(Debug, Clone, PartialEq)]
pub enum NarxError {
    /// Data handed in (`field`: the episodes, a gain, an excitation) that cannot be used; `why`
    /// says the shape or value and what was expected.
    Data { field: &'static str, why: String },
    /// An option (`field`) outside its range or inconsistent with the data.
    Option { field: &'static str, why: String },
    /// A model assembled from parts (a loaded file) whose `field` disagrees with the rest.
    Inconsistent { field: &'static str, why: String },
    /// An option given by name (`field`) is none of `known`.
    Unknown { field: &'static str, got: String, known: &'static [&'static str] },
    /// trainlm could not start (its options, or non-finite errors at the initial weights).
    Training(LmError),
}

impl NarxError {
    /// Unusable data `field`, `why` saying the shape or value and what was expected.
    pub fn data(field: &'static str, why: impl Into<String>) -> Self {
        NarxError::Data { field, why: why.into() }
    }

    /// An option `field` out of range, `why` saying the value and the bound.
    pub fn option(field: &'static str, why: impl Into<String>) -> Self {
        NarxError::Option { field, why: why.into() }
    }

    /// The argument, option or model part the error is about.
    pub fn field(&self) -> &'static str {
        match self {
            NarxError::Data { field, .. }
            | NarxError::Option { field, .. }
            | NarxError::Inconsistent { field, .. }
            | NarxError::Unknown { field, .. } => field,
            NarxError::Training(e) => e.field(),
        }
    }
}

impl fmt::Display for NarxError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NarxError::Data { why, .. } | NarxError::Option { why, .. } | NarxError::Inconsistent { why, .. } => {
                f.write_str(why)
            }
            NarxError::Unknown { field, got, known } => {
                let quoted: Vec<String> = known.iter().map(|k| format!("{k:?}")).collect();
                let (last, rest) = quoted.split_last().expect("an option has names");
                let list = if rest.is_empty() { last.clone() } else { format!("{} or {last}", rest.join(", ")) };
                write!(f, "{field} must be {list}, got {got:?}")
            }
            NarxError::Training(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for NarxError {}

impl From<TrainError<std::convert::Infallible>> for NarxError {
    fn from(e: TrainError<std::convert::Infallible>) -> Self {
        match e {
            TrainError::Invalid(e) => NarxError::Training(e),
            TrainError::Problem(never) => match never {},
        }
    }
}

/// The option enums by the names the Python API and the model files use.
macro_rules! named {
    ($ty:ty, $field:literal, $($name:literal => $value:expr),+) => {
        impl std::str::FromStr for $ty {
            type Err = NarxError;

            fn from_str(name: &str) -> Result<Self, NarxError> {
                match name {
                    $($name => Ok($value),)+
                    _ => Err(NarxError::Unknown { field: $field, got: name.into(), known: &[$($name),+] }),
                }
            }
        }
    };
}

named!(Division, "division", "random" => Division::Random, "block" => Division::Block, "none" => Division::None);
named!(Normalization, "normalization", "none" => Normalization::None, "standard" => Normalization::Standard);
named!(Structure, "structure", "paper" => Structure::Paper, "linear+tansig" => Structure::LinearTansig);
named!(crate::refine::Holdout, "holdout", "windows" => crate::refine::Holdout::Windows, "tail" => crate::refine::Holdout::Tail);
named!(crate::tanh::Tanh, "tanh", "portable" => crate::tanh::Tanh::Portable, "libm" => crate::tanh::Tanh::Libm);

fn err<T>(field: &'static str, why: impl Into<String>) -> Result<T, NarxError> {
    Err(NarxError::data(field, why))
}

fn bad_option<T>(field: &'static str, why: impl Into<String>) -> Result<T, NarxError> {
    Err(NarxError::option(field, why))
}

fn inconsistent<T>(field: &'static str, why: impl Into<String>) -> Result<T, NarxError> {
    Err(NarxError::Inconsistent { field, why: why.into() })
}

/// A NARX model: lags, mapminmax settings, and the network.
#[derive(Debug, Clone, PartialEq)]
pub struct NarxModel {
    pub lags: Lags,
    pub n_inputs: usize,
    pub n_outputs: usize,
    pub input_map: MapMinMax,
    pub output_map: MapMinMax,
    pub network: Network,
    /// The network predicts `y(k) - y(k-1)` (normalised); the model adds `y(k-1)`.
    pub increment: bool,
}

/// A trained model with its training record.
#[derive(Debug, Clone)]
pub struct Fitted {
    pub model: NarxModel,
    pub training: Training,
    /// Samples in the training, validation and test sets.
    pub counts: [usize; 3],
    /// Test-set indices into the pooled regression samples (episodes in order, `k >= L` each).
    pub test_indices: Vec<usize>,
    pub validation_indices: Vec<usize>,
}

impl NarxModel {
    /// The largest lag.
    pub fn max_lag(&self) -> usize {
        self.lags.max_lag()
    }

    pub fn n_params(&self) -> usize {
        self.network.n_params()
    }

    /// Check a model assembled from parts (a loaded file, say): every count, length and range,
    /// without arithmetic that could overflow, so no later use can index out of bounds.
    pub fn validate(&self) -> Result<(), NarxError> {
        if self.n_inputs == 0 || self.n_outputs == 0 {
            let field = if self.n_inputs == 0 { "n_inputs" } else { "output_lags" };
            return inconsistent(field, "a model needs at least one input and one output");
        }
        if self.lags.output.len() != self.n_outputs {
            return inconsistent(
                "output_lags",
                format!("{} output lags for {} outputs", self.lags.output.len(), self.n_outputs),
            );
        }
        let Some(r) = self.lags.checked_n_regressors(self.n_inputs) else {
            return inconsistent("output_lags", "the lags' regressor count overflows");
        };
        if self.network.n_in != r || self.network.n_out != self.n_outputs {
            return inconsistent(
                "network",
                format!(
                    "network shape {}-{}-{} does not match {} regressors and {} outputs",
                    self.network.n_in, self.network.hidden, self.network.n_out, r, self.n_outputs
                ),
            );
        }
        let n = &self.network;
        let Some(n_params) = Network::checked_n_params_for(n.n_in, n.hidden, n.n_out, n.linear) else {
            return inconsistent(
                "hidden",
                format!("a network of {} hidden neurons overflows the parameter count", n.hidden),
            );
        };
        if self.network.weights.len() != n_params {
            return inconsistent(
                "weights",
                format!("{} weights for a network of {} parameters", self.network.weights.len(), n_params),
            );
        }
        for (field, map, n) in
            [("input_max", &self.input_map, self.n_inputs), ("output_max", &self.output_map, self.n_outputs)]
        {
            if map.xmin.len() != n || map.xmax.len() != n {
                return inconsistent("mapminmax", "mapminmax settings do not match the numbers of inputs and outputs");
            }
            // A constant channel (min == max) passes unchanged, as mapminmax does; swapped or
            // non-finite settings would map silently wrong.
            if map.xmin.iter().zip(&map.xmax).any(|(lo, hi)| !(lo <= hi && (hi - lo).is_finite())) {
                return inconsistent(field, "mapminmax settings must be finite with min <= max");
            }
        }
        if self.network.weights.iter().any(|w| !w.is_finite()) {
            return inconsistent("weights", "the network weights are not all finite");
        }
        if self.network.hidden == 0 && !self.network.linear {
            return inconsistent("hidden", "a network without a linear term needs at least one hidden neuron");
        }
        if self.increment && self.lags.output.contains(&0) {
            return inconsistent("increment", "an increment model needs every output fed back (all output lags >= 1)");
        }
        Ok(())
    }

    /// Per-output error scale for a normalisation: target units or mapminmax units.
    pub fn error_scale(&self, normalization: Normalization) -> Vec<f64> {
        (0..self.n_outputs)
            .map(|o| match normalization {
                Normalization::None => 1.0 / self.output_map.coefficients(o).0,
                Normalization::Standard => 1.0,
            })
            .collect()
    }

    /// Normalised regression samples of every episode (`k >= L`), pooled in order.
    pub fn samples(&self, episodes: &[Episode]) -> SampleSet {
        let r = self.lags.n_regressors(self.n_inputs);
        let l = self.max_lag();
        let mut set = SampleSet::default();
        let mut x = vec![0.0; r];
        for ep in episodes {
            let un = normalise(&ep.u, &self.input_map);
            let yn = normalise(&ep.y, &self.output_map);
            for k in l..ep.y.rows() {
                self.lags.fill(k, |i| un.row(i), |i| yn.row(i), &mut x);
                set.x.extend_from_slice(&x);
                if self.increment {
                    set.t.extend(yn.row(k).iter().zip(yn.row(k - 1)).map(|(now, last)| now - last));
                } else {
                    set.t.extend_from_slice(yn.row(k));
                }
            }
        }
        set
    }

    /// Fit a network to `episodes` by series-parallel training with trainlm.
    pub fn fit(episodes: &[Episode], options: &FitOptions, observer: &mut dyn Observer) -> Result<Fitted, NarxError> {
        let first = episodes.first().ok_or_else(|| NarxError::data("episodes", "no data to fit"))?;
        let (n_in, n_out) = (first.u.cols, first.y.cols);
        for (i, ep) in episodes.iter().enumerate() {
            if ep.u.cols != n_in || ep.y.cols != n_out {
                return err(
                    "episodes",
                    format!(
                        "episode {i} has {} inputs and {} outputs, episode 0 has {n_in} and {n_out}",
                        ep.u.cols, ep.y.cols
                    ),
                );
            }
            if ep.u.rows() != ep.y.rows() {
                return err(
                    "episodes",
                    format!("episode {i}: u has {} samples but y has {}", ep.u.rows(), ep.y.rows()),
                );
            }
            if ep.u.data.iter().chain(&ep.y.data).any(|v| !v.is_finite()) {
                return err("episodes", format!("episode {i} contains NaN or infinite values"));
            }
        }
        if options.lags.output.len() != n_out {
            return bad_option(
                "output_lags",
                format!("output_lags has {} entries for {n_out} outputs", options.lags.output.len()),
            );
        }
        if options.hidden < 1 && options.structure == Structure::Paper {
            return bad_option("hidden", format!("hidden must be at least 1, got {}", options.hidden));
        }
        if options.increment && options.lags.output.contains(&0) {
            return bad_option(
                "increment",
                "increment prediction needs every output fed back: all output lags must be >= 1",
            );
        }
        let r = options.lags.n_regressors(n_in);
        if r == 0 {
            return bad_option("input_lags", "the lags give no regressors: input_lags and output_lags are all zero");
        }
        let l = options.lags.max_lag();
        let q: usize = episodes.iter().map(|e| e.y.rows().saturating_sub(l)).sum();
        if q == 0 {
            let longest = episodes.iter().map(|e| e.y.rows()).max().unwrap_or(0);
            return err(
                "episodes",
                format!("the largest lag ({l}) is not shorter than the data (longest episode {longest} samples)"),
            );
        }
        let ratios = options.ratios;
        if ratios.iter().any(|r| !(r.is_finite() && *r >= 0.0)) || (ratios.iter().sum::<f64>() - 1.0).abs() > 1e-9 {
            return bad_option("ratios", format!("division ratios must be non-negative and sum to 1, got {ratios:?}"));
        }

        let input_map = MapMinMax::fit(n_in, episodes.iter().map(|e| e.u.data.as_slice()));
        let output_map = MapMinMax::fit(n_out, episodes.iter().map(|e| e.y.data.as_slice()));
        let mut network = Network::nguyen_widrow(r, options.hidden, n_out, options.seed);
        if options.structure == Structure::LinearTansig {
            network = network.with_linear_term();
            let off = network.output_offset();
            let width = network.row_width();
            for o in 0..n_out {
                for i in 0..network.hidden {
                    network.weights[off + o * width + i] = 0.0;
                }
            }
        }
        let mut model = NarxModel {
            lags: options.lags.clone(),
            n_inputs: n_in,
            n_outputs: n_out,
            input_map,
            output_map,
            network,
            increment: options.increment,
        };
        let all = model.samples(episodes);

        // Division: rounded validation and test counts, the rest trains.
        let (n_val, n_test) = match options.division {
            Division::None => (0, 0),
            _ => ((ratios[1] * q as f64).round() as usize, (ratios[2] * q as f64).round() as usize),
        };
        let n_train = q.saturating_sub(n_val + n_test);
        if n_train == 0 {
            return bad_option("ratios", format!("no training samples left after division ({q} samples)"));
        }
        let mut order: Vec<usize> = (0..q).collect();
        if options.division == Division::Random {
            let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0x5EED_D1F1_DE00_0000);
            order.shuffle(&mut rng);
        }
        let (mut tr, mut va, mut te) =
            (order[..n_train].to_vec(), order[n_train..n_train + n_val].to_vec(), order[n_train + n_val..].to_vec());
        tr.sort_unstable();
        va.sort_unstable();
        te.sort_unstable();
        let pick = |idx: &[usize]| {
            let mut s = SampleSet::default();
            for &k in idx {
                s.x.extend_from_slice(&all.x[k * r..(k + 1) * r]);
                s.t.extend_from_slice(&all.t[k * n_out..(k + 1) * n_out]);
            }
            s
        };
        let train_set = pick(&tr);
        if model.network.linear {
            least_squares_linear_part(&mut model.network, &train_set);
        }
        let mut problem = NarxProblem::new(
            Network { weights: Default::default(), ..model.network.clone() },
            train_set,
            (!va.is_empty()).then(|| pick(&va)),
            (!te.is_empty()).then(|| pick(&te)),
            model.error_scale(options.normalization),
        );
        problem.threads = options.threads;
        let training = servo_lm::train(&mut problem, model.network.weights.clone(), &options.train, observer)?;
        model.network.weights = training.x.clone();
        Ok(Fitted { model, training, counts: [n_train, n_val, n_test], test_indices: te, validation_indices: va })
    }
}

/// Set the biases and linear weights of the output rows to the least-squares fit of what the
/// hidden layer leaves of the targets, `t - W2 a = b2 + L x`, over `set` (minimum-norm by SVD, so
/// redundant regressors do not blow the weights up). With no hidden neurons this is ARX.
fn least_squares_linear_part(net: &mut Network, set: &SampleSet) {
    let (r, s, o) = (net.n_in, net.hidden, net.n_out);
    let q = set.len(r);
    let (off, width) = (net.output_offset(), net.row_width());
    let mut design = nalgebra::DMatrix::<f64>::zeros(q, r + 1);
    let mut rhs = nalgebra::DMatrix::<f64>::zeros(q, o);
    let (mut a, mut y) = (vec![0.0; s], vec![0.0; o]);
    let without_linear = {
        let mut w = net.weights.clone();
        for j in 0..o {
            for m in s..width {
                w[off + j * width + m] = 0.0;
            }
        }
        w
    };
    for k in 0..q {
        let x = &set.x[k * r..(k + 1) * r];
        net.forward_into(&without_linear, x, &mut a, &mut y);
        for c in 0..r {
            design[(k, c)] = x[c];
        }
        design[(k, r)] = 1.0;
        for j in 0..o {
            rhs[(k, j)] = set.t[k * o + j] - y[j];
        }
    }
    let svd = design.svd(true, true);
    let cutoff = svd.singular_values.max() * f64::EPSILON * q.max(r + 1) as f64;
    let coef = svd.solve(&rhs, cutoff).expect("U and V were computed");
    for j in 0..o {
        net.weights[off + j * width + s] = coef[(r, j)];
        for c in 0..r {
            net.weights[off + j * width + s + 1 + c] = coef[(c, j)];
        }
    }
}

/// A signal mapped channel by channel.
pub(crate) fn normalise(s: &Signal, map: &MapMinMax) -> Signal {
    let mut out = s.clone();
    for row in out.data.chunks_exact_mut(s.cols) {
        for (c, v) in row.iter_mut().enumerate() {
            *v = map.apply(c, *v);
        }
    }
    out
}
