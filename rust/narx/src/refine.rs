//! Multi-step refinement: Levenberg-Marquardt on the free-run error over windows of `H` steps.
//!
//! Series-parallel training fits one-step predictions, which says little about what the model
//! does when it is fed its own outputs. Here every error is a free-run error: each window starts
//! from measured history and runs `H` steps on the model's own predictions, open loop (measured
//! inputs) or closed loop (`u = sat(-K y_hat + w)`, the controller acting on the predictions),
//! and trainlm minimises the squared errors of all `H` predictions. The Jacobian comes from
//! forward sensitivities: `dy_hat(k)/dw` is the direct derivative of the network plus its
//! derivative through every fed-back regressor, each of which carries the sensitivity of the
//! prediction (or controller output) it came from.

use crate::model::{normalise, NarxError, NarxModel, Normalization};
use crate::regressors::Source;
use crate::simulate::ClosedLoop;
use crate::Signal;
use nalgebra::{DMatrix, DVector};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use servo_lm::{LeastSquaresProblem, Observer, Options, Training};
use std::convert::Infallible;

/// One record to refine on: measured `u` (T x n_u) and `y` (T x n_y); with `control`, windows in
/// it run closed loop, `u(k) = sat(-K y_hat(k) + w(k))`, with the excitation `w` (T x n_u).
#[derive(Debug, Clone, PartialEq)]
pub struct RefineEpisode {
    pub u: Signal,
    pub y: Signal,
    pub control: Option<(ClosedLoop, Signal)>,
}

/// Where the validation errors of [`NarxModel::refine`] come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Holdout {
    /// A seeded random `validation_fraction` of the windows; when that rounds to no window (one
    /// window of a whole record, say), the tail instead, so validation is never silently off.
    Windows,
    /// The last `validation_fraction` of every episode, one validation window each, free run
    /// from the measured history before it; training windows tile the rest.
    Tail,
}

/// Options of [`NarxModel::refine`].
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    /// Free-run steps per window `H`.
    pub horizon: usize,
    /// One window per episode over all of it (after its tail when the tail is held out), each
    /// as long as its episode allows: `horizon` and `stride` are ignored.
    pub whole_episodes: bool,
    /// Samples between window starts (`0`: `horizon`, non-overlapping windows).
    pub stride: usize,
    /// Fraction held out for trainlm's validation stop (of the windows, or of each episode's
    /// samples with [`Holdout::Tail`]).
    pub validation_fraction: f64,
    pub holdout: Holdout,
    /// MATLAB's `performParam.regularization` ratio `r` in `[0, 1)`: trainlm minimises
    /// `(1 - r) mse + r msw`, `msw` the mean squared weight (weight decay; validation stays
    /// the plain MSE).
    pub regularization: f64,
    /// Seed of the window division.
    pub seed: u64,
    pub normalization: Normalization,
    pub train: Options,
    pub threads: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            horizon: 50,
            whole_episodes: false,
            stride: 0,
            validation_fraction: 0.15,
            holdout: Holdout::Windows,
            regularization: 0.0,
            seed: 0,
            normalization: Normalization::Standard,
            train: Options { epochs: 100, ..Options::default() },
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

/// A refined model with its training record.
#[derive(Debug, Clone)]
pub struct Refined {
    pub model: NarxModel,
    pub training: Training,
    /// Windows in the training and validation sets.
    pub windows: [usize; 2],
    /// The hold-out used: `Some(Windows)`, `Some(Tail)` (asked for, or the fallback), `None` (off).
    pub holdout: Option<Holdout>,
}

/// A window: free run over rows `start..start + len` of episode `episode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub episode: usize,
    pub start: usize,
    pub len: usize,
}

#[derive(Debug, Clone)]
struct Prepared {
    un: Signal,
    yn: Signal,
    control: Option<(ClosedLoop, Signal)>,
}

/// The windowed free-run error as a least-squares problem for trainlm.
#[derive(Debug, Clone)]
pub struct FreeRunProblem {
    model: NarxModel,
    episodes: Vec<Prepared>,
    pub train: Vec<Window>,
    pub validation: Vec<Window>,
    /// The longest window (scratch size).
    span: usize,
    /// Weight decay `lambda`: the training objective is `SSE + lambda ||w||^2`.
    pub decay: f64,
    /// Per-output error scale (target units or normalised units, as in series-parallel training).
    pub error_scale: Vec<f64>,
    sources: Vec<Source>,
    /// Windows per block of Jacobian rows.
    pub windows_per_block: usize,
    pub threads: usize,
}

/// Scratch for one window.
struct Scratch {
    x: Vec<f64>,
    a: Vec<f64>,
    d: Vec<f64>,
    y: Vec<f64>,
    /// Predictions (normalised), (L + H) x O; the first L rows are measured history.
    yh: Vec<f64>,
    /// Inputs (normalised), (L + H) x n_u.
    uh: Vec<f64>,
    /// Sensitivities of `yh`, (L + H) x O x P.
    sy: Vec<f64>,
    /// Sensitivities of `uh`, (L + H) x n_u x P (closed loop only).
    su: Vec<f64>,
    /// `dy/dx` of the current step, O x r.
    g: Vec<f64>,
}

impl FreeRunProblem {
    /// Windows of `horizon` steps every `stride` samples of every episode long enough for one.
    pub fn new(model: &NarxModel, episodes: &[RefineEpisode], horizon: usize, stride: usize) -> Self {
        let ends: Vec<usize> = episodes.iter().map(|ep| ep.y.rows()).collect();
        let windows = tile(&ends, model.max_lag(), Some((horizon, stride)));
        Self::with_windows(model, episodes, windows, Vec::new())
    }

    /// The problem over given training and validation windows.
    pub fn with_windows(
        model: &NarxModel,
        episodes: &[RefineEpisode],
        train: Vec<Window>,
        validation: Vec<Window>,
    ) -> Self {
        let span = train.iter().chain(&validation).map(|w| w.len).max().unwrap_or(0);
        let prepared: Vec<Prepared> = episodes
            .iter()
            .map(|ep| Prepared {
                un: normalise(&ep.u, &model.input_map),
                yn: normalise(&ep.y, &model.output_map),
                control: ep.control.clone(),
            })
            .collect();
        let sources = model.lags.sources(model.n_inputs);
        FreeRunProblem {
            model: model.clone(),
            episodes: prepared,
            train,
            validation,
            span,
            decay: 0.0,
            error_scale: vec![1.0; model.n_outputs],
            sources,
            windows_per_block: 8,
            threads: 1,
        }
    }

    fn scratch(&self, jacobian: bool) -> Scratch {
        let net = &self.model.network;
        let (r, s, o, nu) = (net.n_in, net.hidden, net.n_out, self.model.n_inputs);
        let span = self.model.max_lag() + self.span;
        let p = if jacobian { net.n_params() } else { 0 };
        Scratch {
            x: vec![0.0; r],
            a: vec![0.0; s],
            d: vec![0.0; s],
            y: vec![0.0; o],
            yh: vec![0.0; span * o],
            uh: vec![0.0; span * nu],
            sy: vec![0.0; span * o * p],
            su: vec![0.0; span * nu * p],
            g: vec![0.0; o * r],
        }
    }

    /// Free-run errors of one window into `e` (len x O); with `jac` (len O rows of P, row-major),
    /// their Jacobian.
    fn run_window(&self, w: &[f64], win: Window, sc: &mut Scratch, e: &mut [f64], mut jac: Option<&mut [f64]>) {
        let m = &self.model;
        let net = &m.network;
        let (r, s, o, nu) = (net.n_in, net.hidden, net.n_out, m.n_inputs);
        let (l, h) = (m.max_lag(), win.len);
        let p = net.n_params();
        let (off, width) = (net.output_offset(), net.row_width());
        let ep = &self.episodes[win.episode];
        let k0 = win.start - l;
        for i in 0..l {
            sc.yh[i * o..(i + 1) * o].copy_from_slice(ep.yn.row(k0 + i));
            sc.uh[i * nu..(i + 1) * nu].copy_from_slice(ep.un.row(k0 + i));
        }
        let with_jac = jac.is_some();
        if with_jac {
            sc.sy[..l * o * p].fill(0.0);
            sc.su[..l * nu * p].fill(0.0);
        }
        for i in l..l + h {
            let k = k0 + i;
            for (xm, src) in sc.x.iter_mut().zip(&self.sources) {
                *xm = match *src {
                    Source::Input { delay, channel } => sc.uh[(i - delay) * nu + channel],
                    Source::Output { delay, channel } => sc.yh[(i - delay) * o + channel],
                };
            }
            net.forward_into_slice(w, &sc.x, &mut sc.a, &mut sc.y);
            if m.increment {
                for c in 0..o {
                    sc.y[c] += sc.yh[(i - 1) * o + c];
                }
            }
            sc.yh[i * o..(i + 1) * o].copy_from_slice(&sc.y);
            for c in 0..o {
                e[(i - l) * o + c] = self.error_scale[c] * (ep.yn.row(k)[c] - sc.y[c]);
            }
            if with_jac {
                for (di, ai) in sc.d.iter_mut().zip(&sc.a) {
                    *di = 1.0 - ai * ai;
                }
                // g = dy/dx = W2 diag(d) W1 + L.
                for c in 0..o {
                    let base = off + c * width;
                    for mm in 0..r {
                        let mut v = if net.linear { w[base + s + 1 + mm] } else { 0.0 };
                        for hn in 0..s {
                            v += w[base + hn] * sc.d[hn] * w[hn * (r + 1) + mm];
                        }
                        sc.g[c * r + mm] = v;
                    }
                }
                let (sy_hist, sy_now) = sc.sy.split_at_mut(i * o * p);
                let sy_now = &mut sy_now[..o * p];
                for c in 0..o {
                    let row = &mut sy_now[c * p..(c + 1) * p];
                    row.fill(0.0);
                    // Direct: the hidden weights and this output's row.
                    let base = off + c * width;
                    for hn in 0..s {
                        let v = w[base + hn] * sc.d[hn];
                        for al in 0..r {
                            row[hn * (r + 1) + al] = v * sc.x[al];
                        }
                        row[hn * (r + 1) + r] = v;
                        row[base + hn] = sc.a[hn];
                    }
                    row[base + s] = 1.0;
                    if net.linear {
                        row[base + s + 1..base + width].copy_from_slice(&sc.x);
                    }
                    // Through the fed-back regressors (measured history has no sensitivity).
                    for (mm, src) in self.sources.iter().enumerate() {
                        let gm = sc.g[c * r + mm];
                        let hist = match *src {
                            Source::Input { delay, channel } if i - delay >= l && ep.control.is_some() => {
                                &sc.su[((i - delay) * nu + channel) * p..((i - delay) * nu + channel + 1) * p]
                            }
                            Source::Output { delay, channel } if i - delay >= l => {
                                &sy_hist[((i - delay) * o + channel) * p..((i - delay) * o + channel + 1) * p]
                            }
                            _ => continue,
                        };
                        for (rv, hv) in row.iter_mut().zip(hist) {
                            *rv += gm * hv;
                        }
                    }
                    if m.increment && i > l {
                        let last = &sy_hist[((i - 1) * o + c) * p..((i - 1) * o + c + 1) * p];
                        for (rv, hv) in row.iter_mut().zip(last) {
                            *rv += hv;
                        }
                    }
                }
                if let Some(j) = jac.as_mut() {
                    for c in 0..o {
                        let rr = (i - l) * o + c;
                        let scale = -self.error_scale[c];
                        for (jv, v) in j[rr * p..(rr + 1) * p].iter_mut().zip(&sy_now[c * p..(c + 1) * p]) {
                            *jv = scale * v;
                        }
                    }
                }
            }
            // The next input: measured (open loop) or the controller on the predictions.
            match &ep.control {
                None => sc.uh[i * nu..(i + 1) * nu].copy_from_slice(ep.un.row(k)),
                Some((control, wx)) => {
                    for ii in 0..nu {
                        let mut v = wx.row(k)[ii];
                        for c in 0..o {
                            v -= control.gain[ii * o + c] * m.output_map.reverse(c, sc.y[c]);
                        }
                        let saturated = v.abs() > control.max_input;
                        let v = v.clamp(-control.max_input, control.max_input);
                        sc.uh[i * nu + ii] = m.input_map.apply(ii, v);
                        if with_jac {
                            let gu = m.input_map.coefficients(ii).0;
                            let dst = (i * nu + ii) * p;
                            sc.su[dst..dst + p].fill(0.0);
                            if !saturated {
                                for c in 0..o {
                                    let f = -gu * control.gain[ii * o + c] / m.output_map.coefficients(c).0;
                                    let src = (i * o + c) * p;
                                    for q in 0..p {
                                        sc.su[dst + q] += f * sc.sy[src + q];
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// SSE over `windows`, split across threads.
    fn windows_sse(&self, w: &DVector<f64>, windows: &[Window]) -> f64 {
        let o = self.model.n_outputs;
        let work = |part: &[Window]| {
            let mut sc = self.scratch(false);
            let mut e = vec![0.0; self.span * o];
            let mut sse = 0.0;
            for &win in part {
                let e = &mut e[..win.len * o];
                self.run_window(w.as_slice(), win, &mut sc, e, None);
                sse += e.iter().map(|v| v * v).sum::<f64>();
            }
            sse
        };
        self.split(windows, work).into_iter().sum()
    }

    /// Run `work` on `threads` contiguous parts of `windows`.
    fn split<T: Send>(&self, windows: &[Window], work: impl Fn(&[Window]) -> T + Sync) -> Vec<T> {
        let threads = self.threads.max(1).min(windows.len().div_ceil(4).max(1));
        if threads == 1 {
            return vec![work(windows)];
        }
        let chunk = windows.len().div_ceil(threads);
        std::thread::scope(|sc| {
            let handles: Vec<_> = windows.chunks(chunk).map(|part| sc.spawn(|| work(part))).collect();
            handles.into_iter().map(|h| h.join().expect("worker panicked")).collect()
        })
    }

    /// Errors and Jacobian rows (row-major, `sum(len) O` rows of P) of `windows`.
    fn fill_rows(&self, w: &DVector<f64>, windows: &[Window], sc: &mut Scratch, e: &mut Vec<f64>, j: &mut Vec<f64>) {
        let o = self.model.n_outputs;
        let p = self.model.network.n_params();
        let total = rows(windows) * o;
        e.resize(total, 0.0);
        j.resize(total * p, 0.0);
        let mut at = 0;
        for &win in windows {
            let n = win.len * o;
            let e_part = &mut e[at..at + n];
            let j_part = &mut j[at * p..(at + n) * p];
            self.run_window(w.as_slice(), win, sc, e_part, Some(j_part));
            at += n;
        }
    }

    fn mse(&self, w: &DVector<f64>, windows: &[Window]) -> Option<f64> {
        (!windows.is_empty()).then(|| self.windows_sse(w, windows) / (rows(windows) * self.model.n_outputs) as f64)
    }

    /// Rows of the weight-decay block: `sqrt(lambda) w` and `sqrt(lambda) I`.
    fn decay_block(&self, w: &DVector<f64>, e: &mut DVector<f64>, j: &mut DMatrix<f64>) {
        let s = self.decay.sqrt();
        *e = w * s;
        *j = DMatrix::identity(w.len(), w.len()) * s;
    }
}

/// Free-run steps over `windows`.
fn rows(windows: &[Window]) -> usize {
    windows.iter().map(|w| w.len).sum()
}

/// Windows over rows `l..ends[e]` of every episode `e`: of `(horizon, stride)` (`stride` 0:
/// `horizon`) wherever one fits, or with `None` one window over all of it.
fn tile(ends: &[usize], l: usize, steps: Option<(usize, usize)>) -> Vec<Window> {
    let mut windows = Vec::new();
    for (episode, &end) in ends.iter().enumerate() {
        match steps {
            None if end > l => windows.push(Window { episode, start: l, len: end - l }),
            None => {}
            Some((horizon, stride)) => {
                let stride = if stride == 0 { horizon } else { stride };
                let mut start = l;
                while start + horizon <= end {
                    windows.push(Window { episode, start, len: horizon });
                    start += stride;
                }
            }
        }
    }
    windows
}

impl LeastSquaresProblem for FreeRunProblem {
    type Error = Infallible;

    fn n_params(&self) -> usize {
        self.model.network.n_params()
    }

    fn n_errors(&self) -> usize {
        rows(&self.train) * self.model.n_outputs
    }

    fn n_blocks(&self) -> usize {
        self.train.len().div_ceil(self.windows_per_block.max(1)) + usize::from(self.decay > 0.0)
    }

    fn block(
        &mut self,
        w: &DVector<f64>,
        b: usize,
        e: &mut DVector<f64>,
        j: &mut DMatrix<f64>,
    ) -> Result<(), Infallible> {
        let n = self.windows_per_block.max(1);
        if b * n >= self.train.len() {
            self.decay_block(w, e, j);
            return Ok(());
        }
        let part = &self.train[b * n..((b + 1) * n).min(self.train.len())];
        let (mut ev, mut jv) = (Vec::new(), Vec::new());
        self.fill_rows(w, part, &mut self.scratch(true), &mut ev, &mut jv);
        let p = self.model.network.n_params();
        *e = DVector::from_vec(ev);
        *j = DMatrix::from_row_slice(e.len(), p, &jv);
        Ok(())
    }

    fn sse(&mut self, w: &DVector<f64>) -> Result<f64, Infallible> {
        Ok(self.windows_sse(w, &self.train) + self.decay * w.norm_squared())
    }

    fn normal_equations(
        &mut self,
        w: &DVector<f64>,
        jj: &mut DMatrix<f64>,
        je: &mut DVector<f64>,
    ) -> Result<f64, Infallible> {
        let p = self.model.network.n_params();
        let n = self.windows_per_block.max(1);
        let this = &*self;
        let parts = this.split(&this.train, |part: &[Window]| {
            let mut jj = DMatrix::zeros(p, p);
            let mut je = DVector::<f64>::zeros(p);
            let (mut e, mut j) = (Vec::new(), Vec::new());
            let mut sc = this.scratch(true);
            let mut sse = 0.0;
            for block in part.chunks(n) {
                this.fill_rows(w, block, &mut sc, &mut e, &mut j);
                servo_lm::add_gram_lower_rows(&mut jj, &j, p);
                for (row, ev) in j.chunks_exact(p).zip(&e) {
                    for (g, jv) in je.iter_mut().zip(row) {
                        *g += jv * ev;
                    }
                }
                sse += e.iter().map(|v| v * v).sum::<f64>();
            }
            (jj, je, sse)
        });
        jj.fill(0.0);
        je.fill(0.0);
        let mut sse = 0.0;
        for (pj, pe, ps) in parts {
            *jj += pj;
            *je += pe;
            sse += ps;
        }
        servo_lm::mirror_lower(jj);
        if self.decay > 0.0 {
            for q in 0..p {
                jj[(q, q)] += self.decay;
            }
            je.axpy(self.decay, w, 1.0);
            sse += self.decay * w.norm_squared();
        }
        Ok(sse)
    }

    fn validation_mse(&mut self, w: &DVector<f64>) -> Result<Option<f64>, Infallible> {
        Ok(self.mse(w, &self.validation))
    }
}

impl NarxModel {
    /// Refine this model by trainlm on the free-run error over windows of `options.horizon`
    /// steps (see the module docs). Windows are divided at random (seeded) into training and
    /// validation; trainlm's validation stop applies. Returns the refined model (the best
    /// weights by validation) and the training record.
    pub fn refine(
        &self,
        episodes: &[RefineEpisode],
        options: &RefineOptions,
        observer: &mut dyn Observer,
    ) -> Result<Refined, NarxError> {
        self.validate()?;
        if options.horizon == 0 {
            return Err(NarxError::option("horizon", "the refinement horizon must be at least 1 step"));
        }
        let f = options.validation_fraction;
        if !(f.is_finite() && (0.0..1.0).contains(&f)) {
            return Err(NarxError::option(
                "validation_fraction",
                format!("validation_fraction must be in [0, 1), got {f}"),
            ));
        }
        for (i, ep) in episodes.iter().enumerate() {
            if ep.u.cols != self.n_inputs || ep.y.cols != self.n_outputs {
                return Err(NarxError::data(
                    "episodes",
                    format!(
                        "episode {i} has {} inputs and {} outputs, the model {} and {}",
                        ep.u.cols, ep.y.cols, self.n_inputs, self.n_outputs
                    ),
                ));
            }
            if ep.u.rows() != ep.y.rows() {
                return Err(NarxError::data(
                    "episodes",
                    format!("episode {i}: u has {} samples but y has {}", ep.u.rows(), ep.y.rows()),
                ));
            }
            if ep.u.data.iter().chain(&ep.y.data).any(|v| !v.is_finite()) {
                return Err(NarxError::data("episodes", format!("episode {i} contains NaN or infinite values")));
            }
            if let Some((control, w)) = &ep.control {
                if control.gain.len() != self.n_inputs * self.n_outputs || control.gain.iter().any(|g| !g.is_finite()) {
                    return Err(NarxError::data(
                        "gain",
                        format!(
                            "episode {i}: the gain must be {} finite numbers (n_inputs x n_outputs)",
                            self.n_inputs * self.n_outputs
                        ),
                    ));
                }
                if w.cols != self.n_inputs || w.rows() != ep.u.rows() || w.data.iter().any(|v| !v.is_finite()) {
                    return Err(NarxError::data(
                        "w",
                        format!(
                            "episode {i}: the excitation w must be finite and shaped like u ({} x {})",
                            ep.u.rows(),
                            self.n_inputs
                        ),
                    ));
                }
                if control.max_input.is_nan() || control.max_input <= 0.0 {
                    return Err(NarxError::data("max_input", format!("episode {i}: max_input must be positive")));
                }
            }
        }
        let r = options.regularization;
        if !(r.is_finite() && (0.0..1.0).contains(&r)) {
            return Err(NarxError::option("regularization", format!("regularization must be in [0, 1), got {r}")));
        }
        let l = self.max_lag();
        let steps = (!options.whole_episodes).then_some((options.horizon, options.stride));
        let ends: Vec<usize> = episodes.iter().map(|ep| ep.y.rows()).collect();
        let mut train = tile(&ends, l, steps);
        if train.is_empty() {
            return Err(NarxError::option(
                "horizon",
                format!(
                    "no episode is long enough for one window of {} steps after the largest lag ({})",
                    if options.whole_episodes { 1 } else { options.horizon },
                    l
                ),
            ));
        }
        let mut validation = Vec::new();
        let mut holdout = None;
        if f > 0.0 {
            let n_val = (f * train.len() as f64).round() as usize;
            if options.holdout == Holdout::Windows && n_val > 0 {
                let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0x5EED_0FF4_EE20_0000);
                train.shuffle(&mut rng);
                validation = train.split_off(train.len() - n_val);
                holdout = Some(Holdout::Windows);
            } else {
                // The last fraction of every episode with room for a training sample before it.
                let mut cut = ends.clone();
                for (e, end) in cut.iter_mut().enumerate() {
                    let free = ends[e].saturating_sub(l);
                    if free >= 2 {
                        let n_tail = ((f * free as f64).ceil() as usize).clamp(1, free - 1);
                        *end -= n_tail;
                        validation.push(Window { episode: e, start: *end, len: n_tail });
                    }
                }
                train = tile(&cut, l, steps);
                holdout = Some(Holdout::Tail);
            }
            if train.is_empty() {
                return Err(NarxError::option(
                    "validation_fraction",
                    format!(
                        "no training window of {} steps is left after holding out the last {f} of every episode \
                         for validation: use whole-episode windows (horizon=\"full\"), which stop where the \
                         held-out tail starts, a shorter horizon, or validation_fraction=0",
                        options.horizon
                    ),
                ));
            }
        }
        train.sort_unstable_by_key(|w| (w.episode, w.start));
        validation.sort_unstable_by_key(|w| (w.episode, w.start));
        let mut problem = FreeRunProblem::with_windows(self, episodes, train, validation);
        problem.error_scale = self.error_scale(options.normalization);
        problem.threads = options.threads;
        // (1 - r) SSE/N + r |w|^2/P, scaled by N/(1 - r): SSE + lambda |w|^2.
        let (n, p) = (problem.n_errors() as f64, self.network.n_params() as f64);
        problem.decay = r / (1.0 - r) * n / p;
        let windows = [problem.train.len(), problem.validation.len()];
        let training = servo_lm::train(&mut problem, self.network.weights.clone(), &options.train, observer)?;
        let mut model = self.clone();
        model.network.weights = training.x.clone();
        Ok(Refined { model, training, windows, holdout })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Lags, MapMinMax, Network};

    /// A small model and data with enough excitation to make every weight matter.
    fn setup(linear: bool, increment: bool, lags: Lags) -> (NarxModel, Vec<RefineEpisode>) {
        let (nu, ny) = (1, 2);
        let r = lags.n_regressors(nu);
        let mut net = Network::nguyen_widrow(r, 3, ny, 7);
        if linear {
            net = net.with_linear_term();
            let (off, width) = (net.output_offset(), net.row_width());
            for c in 0..ny {
                for m in 0..r {
                    net.weights[off + c * width + 4 + m] = 0.1 * (m as f64 + 1.0) - 0.05 * c as f64;
                }
            }
        }
        for v in net.weights.iter_mut() {
            *v *= 0.5;
        }
        let model = NarxModel {
            lags,
            n_inputs: nu,
            n_outputs: ny,
            input_map: MapMinMax { xmin: vec![-2.0], xmax: vec![2.0] },
            output_map: MapMinMax { xmin: vec![-1.0, -3.0], xmax: vec![1.0, 3.0] },
            network: net,
            increment,
        };
        let t = 40;
        let u: Vec<f64> = (0..t).map(|k| (0.7 * k as f64).sin() * 1.5).collect();
        let y: Vec<f64> = (0..t).flat_map(|k| [(0.3 * k as f64).cos() * 0.5, (0.2 * k as f64).sin()]).collect();
        let w: Vec<f64> = (0..t).map(|k| (1.3 * k as f64).cos()).collect();
        let open = RefineEpisode { u: Signal::new(u.clone(), 1), y: Signal::new(y.clone(), 2), control: None };
        // A gain small enough that the loop does not saturate everywhere, large enough to matter;
        // max_input 1.2 V makes some steps saturate.
        let closed = RefineEpisode {
            u: Signal::new(u, 1),
            y: Signal::new(y, 2),
            control: Some((ClosedLoop { gain: vec![0.8, -0.6], max_input: 1.2 }, Signal::new(w, 1))),
        };
        (model, vec![open, closed])
    }

    fn check_jacobian(linear: bool, increment: bool, lags: Lags) {
        let (model, episodes) = setup(linear, increment, lags);
        let mut problem = FreeRunProblem::new(&model, &episodes, 7, 5);
        problem.error_scale = vec![1.0, 0.5];
        problem.windows_per_block = 100;
        let w0 = model.network.weights.clone();
        let (mut e, mut j) = (DVector::zeros(0), DMatrix::zeros(0, 0));
        problem.block(&w0, 0, &mut e, &mut j).unwrap();
        assert!(e.len() > 100 && j.ncols() == w0.len());
        let mut worst: f64 = 0.0;
        for q in 0..w0.len() {
            let h = 1e-6 * w0[q].abs().max(1.0);
            let (mut ep, mut em) = (DVector::zeros(0), DVector::zeros(0));
            let mut jt = DMatrix::zeros(0, 0);
            let mut wp = w0.clone();
            wp[q] += h;
            problem.block(&wp, 0, &mut ep, &mut jt).unwrap();
            wp[q] -= 2.0 * h;
            problem.block(&wp, 0, &mut em, &mut jt).unwrap();
            for row in 0..e.len() {
                let fd = (ep[row] - em[row]) / (2.0 * h);
                worst = worst.max((fd - j[(row, q)]).abs() / (1.0 + fd.abs()));
            }
        }
        assert!(worst < 1e-6, "worst relative Jacobian error {worst:e}");
        let sse = problem.sse(&w0).unwrap();
        assert!((sse - e.norm_squared()).abs() <= 1e-12 * sse.max(1.0));
        let (mut jj, mut je) = (DMatrix::zeros(w0.len(), w0.len()), DVector::zeros(w0.len()));
        problem.windows_per_block = 2;
        problem.threads = 2;
        let sse2 = problem.normal_equations(&w0, &mut jj, &mut je).unwrap();
        assert!((sse2 - sse).abs() <= 1e-12 * sse.max(1.0));
        assert!((&jj - j.transpose() * &j).amax() <= 1e-10 * jj.amax().max(1.0));
        assert!((&je - j.transpose() * &e).amax() <= 1e-10 * je.amax().max(1.0));
    }

    #[test]
    fn jacobian_matches_finite_differences_paper_network() {
        check_jacobian(false, false, Lags { input: 2, output: vec![2, 1] });
    }

    #[test]
    fn jacobian_matches_finite_differences_linear_tansig_increment() {
        check_jacobian(true, true, Lags { input: 1, output: vec![1, 2] });
    }

    #[test]
    fn jacobian_matches_finite_differences_linear_tansig() {
        check_jacobian(true, false, Lags { input: 3, output: vec![1, 1] });
    }

    #[test]
    fn weight_decay_adds_lambda_to_the_normal_equations_and_its_block() {
        let (model, episodes) = setup(true, false, Lags { input: 2, output: vec![1, 1] });
        let mut problem = FreeRunProblem::new(&model, &episodes, 6, 0);
        let w = model.network.weights.clone();
        let p = w.len();
        let (mut jj0, mut je0) = (DMatrix::zeros(p, p), DVector::zeros(p));
        let sse0 = problem.normal_equations(&w, &mut jj0, &mut je0).unwrap();
        problem.decay = 0.3;
        let (mut jj, mut je) = (DMatrix::zeros(p, p), DVector::zeros(p));
        let sse = problem.normal_equations(&w, &mut jj, &mut je).unwrap();
        assert!((sse - sse0 - 0.3 * w.norm_squared()).abs() < 1e-12 * sse);
        assert!((&jj - &jj0 - DMatrix::identity(p, p) * 0.3).amax() < 1e-12 * jj.amax());
        assert!((&je - &je0 - &w * 0.3).amax() < 1e-12 * je.amax().max(1.0));
        assert!((problem.sse(&w).unwrap() - sse).abs() < 1e-12 * sse);
        // The QR solver's blocks: the last one is the decay's rows.
        let last = problem.n_blocks() - 1;
        let (mut e, mut j) = (DVector::zeros(0), DMatrix::zeros(0, 0));
        problem.block(&w, last, &mut e, &mut j).unwrap();
        assert!((&j.transpose() * &e - &w * 0.3).amax() < 1e-12);
    }

    #[test]
    fn regularization_shrinks_the_weights_and_keeps_validation_plain() {
        let (model, episodes) = setup(true, false, Lags { input: 2, output: vec![1, 1] });
        let run = |r: f64| {
            let opts = RefineOptions {
                horizon: 8,
                validation_fraction: 0.0,
                regularization: r,
                train: Options { epochs: 30, ..Options::default() },
                threads: 1,
                ..RefineOptions::default()
            };
            model.refine(&episodes[..1], &opts, &mut ()).unwrap().model.network.weights.norm()
        };
        assert!(run(0.5) < 0.9 * run(0.0));
        let bad = RefineOptions { regularization: 1.0, ..RefineOptions::default() };
        assert!(model.refine(&episodes[..1], &bad, &mut ()).is_err());
    }

    #[test]
    fn whole_episodes_and_the_tail_holdout() {
        let (model, episodes) = setup(true, false, Lags { input: 2, output: vec![1, 1] });
        let opts = |whole, f, holdout| RefineOptions {
            horizon: 8,
            whole_episodes: whole,
            validation_fraction: f,
            holdout,
            train: Options { epochs: 3, ..Options::default() },
            threads: 1,
            ..RefineOptions::default()
        };
        // Whole episodes of 40 rows, lag 2: one window of 38 steps each; 0.25 of them held out
        // rounds to 1 of 2 windows.
        let r = model.refine(&episodes, &opts(true, 0.25, Holdout::Windows), &mut ()).unwrap();
        assert_eq!((r.windows, r.holdout), ([1, 1], Some(Holdout::Windows)));
        // One episode, one window: the windows' fraction rounds to none, so the tail: 10 of 38
        // steps (ceil 0.25 x 38) validate, the 28 before them train.
        let r = model.refine(&episodes[..1], &opts(true, 0.25, Holdout::Windows), &mut ()).unwrap();
        assert_eq!((r.windows, r.holdout), ([1, 1], Some(Holdout::Tail)));
        assert!(r.training.history[0].vperf.is_finite());
        let ends = [40 - 10];
        let mut p = FreeRunProblem::with_windows(
            &model,
            &episodes[..1],
            tile(&ends, 2, None),
            vec![Window { episode: 0, start: 30, len: 10 }],
        );
        p.error_scale = model.error_scale(Normalization::Standard);
        let w0 = model.network.weights.clone();
        let v = p.validation_mse(&w0).unwrap().unwrap();
        assert!((v - r.training.history[0].vperf).abs() < 1e-12 * v);
        assert_eq!(p.train, vec![Window { episode: 0, start: 2, len: 28 }]);
        // The tail with windows of 8: 3 training windows in the first 30 rows.
        let r = model.refine(&episodes[..1], &opts(false, 0.25, Holdout::Tail), &mut ()).unwrap();
        assert_eq!((r.windows, r.holdout), ([3, 1], Some(Holdout::Tail)));
        let r = model.refine(&episodes[..1], &opts(false, 0.0, Holdout::Tail), &mut ()).unwrap();
        assert_eq!((r.windows, r.holdout), ([4, 0], None));
    }

    #[test]
    fn window_errors_are_the_free_run_errors() {
        let (model, episodes) = setup(true, false, Lags { input: 1, output: vec![1, 1] });
        let problem = FreeRunProblem::new(&model, &episodes[..1], 10, 0);
        let win = problem.train[2];
        let mut sc = problem.scratch(false);
        let mut e = vec![0.0; 20];
        problem.run_window(model.network.weights.as_slice(), win, &mut sc, &mut e, None);
        let ep = &episodes[0];
        let rows = |a: usize, b: usize, s: &Signal| Signal::new(s.data[a * s.cols..b * s.cols].to_vec(), s.cols);
        let sim = model.simulate(&rows(win.start - 1, win.start + 10, &ep.u), &rows(win.start - 1, win.start, &ep.y));
        for k in 0..10 {
            for c in 0..2 {
                let target = model.output_map.apply(c, ep.y.row(win.start + k)[c]);
                let pred = model.output_map.apply(c, sim.row(k)[c]);
                assert!((e[k * 2 + c] - (target - pred)).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn closed_loop_window_errors_are_the_closed_loop_free_run_errors() {
        let (model, episodes) = setup(false, false, Lags { input: 2, output: vec![2, 1] });
        let problem = FreeRunProblem::new(&model, &episodes[1..], 12, 0);
        let win = problem.train[1];
        let mut sc = problem.scratch(false);
        let mut e = vec![0.0; 24];
        problem.run_window(model.network.weights.as_slice(), win, &mut sc, &mut e, None);
        let ep = &episodes[1];
        let (control, w) = ep.control.as_ref().unwrap();
        let rows = |a: usize, b: usize, s: &Signal| Signal::new(s.data[a * s.cols..b * s.cols].to_vec(), s.cols);
        let (a, b) = (win.start - 2, win.start + 12);
        let (y, u) = model.simulate_closed_loop(control, &rows(a, b, w), &rows(a, b, &ep.y), &rows(a, b, &ep.u), None);
        assert!(u.data.iter().any(|v| v.abs() == 1.2), "the test should saturate somewhere");
        for k in 0..12 {
            for c in 0..2 {
                let target = model.output_map.apply(c, ep.y.row(win.start + k)[c]);
                let pred = model.output_map.apply(c, y.row(k)[c]);
                assert!((e[k * 2 + c] - (target - pred)).abs() < 1e-12, "step {k} output {c}");
            }
        }
    }
}
