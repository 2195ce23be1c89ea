//! Many free runs of one model in lockstep: [`NarxModel::simulate_many`] and
//! [`NarxModel::simulate_closed_loop_many`] are [`NarxModel::simulate`] and
//! [`NarxModel::simulate_closed_loop`] (no teacher) of every rollout, bit for bit with the same
//! `tanh` ([`NarxModel::simulate_with`] and [`NarxModel::simulate_closed_loop_with`] with
//! [`Tanh::Portable`], the default here), to about 1e-12 of the default `libm` runs.
//!
//! Layout. Signals in and out are [`Rollouts`]-shaped, rollout-major: value `c` of sample `t` of
//! rollout `b` at `(b * steps + t) * cols + c`, that is B [`Signal`]s one after the other (NumPy's
//! `(B, T, n)` in C order). Inside, rollouts go in blocks of `W` ([`LANES`]), structure of
//! arrays: a [`Block`] holds each rollout's normalised regressor vector (its whole state: the
//! tapped delay lines) as `x[m][lane]`, so every loop of the step runs over the lanes with the
//! same weight and compiles to vector instructions. A block runs all its steps before the next
//! starts (its state stays in L1); the instruction set (AVX-512F, AVX2, or the baseline) is
//! picked at run time ([`servo_simd::dispatch`]), and every choice computes the same bits: the
//! lanes do the scalar code's operations in its order (Rust never fuses a multiply and an add),
//! and with [`Tanh::Portable`] the hidden layer's `tanh` is plain arithmetic too
//! ([`crate::tanh`]).
//!
//! [`BatchModel`] and [`Block`] are the step itself ([`BatchModel::predict`], then
//! [`BatchModel::advance`] with the inputs), for callers that run their own loop over a block
//! of rollouts: a vector environment of learned-model sub-environments, say.

use crate::model::{NarxError, NarxModel};
use crate::regressors::Source;
use crate::simulate::ClosedLoop;
use crate::tanh::{self, Tanh};
use crate::Signal;
use servo_simd::{dispatch, Kernel, Lanes};
use std::borrow::Cow;

/// Rollouts stepped together by [`NarxModel::simulate_many`] (the block width `W`). Sixteen
/// lanes are two AVX-512 or four AVX2 vectors per operation.
pub const LANES: usize = 16;

/// Signals of `batch` rollouts, `steps` samples each, `cols` channels, rollout-major (see the
/// module documentation): rollout `b` is the `Signal` `data[b * steps * cols..][..steps * cols]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Rollouts {
    pub data: Vec<f64>,
    pub batch: usize,
    pub steps: usize,
    pub cols: usize,
}

impl Rollouts {
    pub fn zeros(batch: usize, steps: usize, cols: usize) -> Self {
        Rollouts { data: vec![0.0; batch * steps * cols], batch, steps, cols }
    }

    /// Rollout `b`, `steps x cols` row-major.
    pub fn rollout(&self, b: usize) -> &[f64] {
        let n = self.steps * self.cols;
        &self.data[b * n..(b + 1) * n]
    }

    /// Rollout `b` as a [`Signal`] (panics for a zero-column signal).
    pub fn signal(&self, b: usize) -> Signal {
        Signal::new(self.rollout(b).to_vec(), self.cols)
    }
}

/// Which instruction set the batch kernel may use (the workspace's one picker).
pub use servo_simd::Simd;

/// How the batch kernel runs. Every [`Simd`] gives the same bits; the `tanh` decides which
/// scalar run the batch repeats exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchOptions {
    /// [`Tanh::Portable`] by default (it vectorises; `libm` is one call per value).
    pub tanh: Tanh,
    /// [`Simd::detect`] by default.
    pub simd: Simd,
}

impl Default for BatchOptions {
    fn default() -> Self {
        BatchOptions { tanh: Tanh::Portable, simd: Simd::detect() }
    }
}

/// Where a regressor's value comes from one step later.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Next {
    /// The regressor at this index (the same channel one delay less).
    Regressor(usize),
    /// The new normalised input of this channel.
    Input(usize),
    /// The new normalised output (prediction) of this channel.
    Output(usize),
}

/// What [`BatchModel`] derives from a model: mapminmax gains and offsets, and how the delay
/// lines shift. Owned, so that a caller stepping many times (a vector environment) builds it
/// once and lends it to [`BatchModel::with_plan`] at every step.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchPlan {
    /// `(gain, offset)` of each input's mapminmax (normalised = gain * physical + offset).
    input_map: Vec<(f64, f64)>,
    /// `(gain, offset)` of each output's mapminmax.
    output_map: Vec<(f64, f64)>,
    /// Per regressor, in regressor order.
    next: Vec<Next>,
    /// Increment models: the regressor holding `y_c(k-1)` for each output `c`.
    last_output: Vec<usize>,
}

/// A model laid out for the batch kernel: the model borrowed, its [`BatchPlan`] owned or
/// borrowed. Borrowed from a validated [`NarxModel`].
#[derive(Debug, Clone)]
pub struct BatchModel<'m> {
    model: &'m NarxModel,
    plan: Cow<'m, BatchPlan>,
}

/// The state of `W` rollouts of one [`BatchModel`], structure of arrays (`[channel][lane]`), all
/// normalised (mapminmax units).
#[derive(Debug, Clone, PartialEq)]
pub struct Block<const W: usize> {
    /// Regressors in regressor order ([`crate::Lags`]): the tapped delay lines, which are the
    /// whole state of a rollout.
    pub x: Vec<[f64; W]>,
    /// Predictions `y(k)` from the last [`BatchModel::predict`].
    pub y: Vec<[f64; W]>,
    /// Inputs `u(k)` for the next [`BatchModel::advance`].
    pub u: Vec<[f64; W]>,
    /// Hidden activations of the last prediction.
    hidden: Vec<[f64; W]>,
}

impl BatchPlan {
    /// `(gain, offset)` of input `c`'s mapminmax: normalised = gain * physical + offset.
    #[inline(always)]
    pub fn input_coefficients(&self, c: usize) -> (f64, f64) {
        self.input_map[c]
    }

    /// `(gain, offset)` of output `c`'s mapminmax: physical = (normalised - offset) / gain.
    #[inline(always)]
    pub fn output_coefficients(&self, c: usize) -> (f64, f64) {
        self.output_map[c]
    }

    /// Panics unless the model is valid ([`NarxModel::validate`]); a loaded or trained one is.
    pub fn new(model: &NarxModel) -> Self {
        let sources = model.lags.sources(model.n_inputs);
        let index = |s: Source| sources.iter().position(|v| *v == s).expect("a valid model (NarxModel::validate)");
        let next = sources
            .iter()
            .map(|s| match *s {
                Source::Input { delay: 1, channel } => Next::Input(channel),
                Source::Input { delay, channel } => Next::Regressor(index(Source::Input { delay: delay - 1, channel })),
                Source::Output { delay: 1, channel } => Next::Output(channel),
                Source::Output { delay, channel } => {
                    Next::Regressor(index(Source::Output { delay: delay - 1, channel }))
                }
            })
            .collect();
        let last_output = if model.increment {
            (0..model.n_outputs).map(|channel| index(Source::Output { delay: 1, channel })).collect()
        } else {
            Vec::new()
        };
        BatchPlan {
            input_map: (0..model.n_inputs).map(|c| model.input_map.coefficients(c)).collect(),
            output_map: (0..model.n_outputs).map(|c| model.output_map.coefficients(c)).collect(),
            next,
            last_output,
        }
    }
}

impl<'m> BatchModel<'m> {
    /// Panics unless the model is valid ([`NarxModel::validate`]); a loaded or trained one is.
    pub fn new(model: &'m NarxModel) -> Self {
        BatchModel { model, plan: Cow::Owned(BatchPlan::new(model)) }
    }

    /// `model` with a plan built from it before ([`BatchPlan::new`] of the same model): no
    /// allocation.
    pub fn with_plan(model: &'m NarxModel, plan: &'m BatchPlan) -> Self {
        BatchModel { model, plan: Cow::Borrowed(plan) }
    }

    /// The model laid out here.
    pub fn model(&self) -> &NarxModel {
        self.model
    }

    /// A block of `W` rollouts, every value zero.
    pub fn block<const W: usize>(&self) -> Block<W> {
        let m = self.model;
        Block {
            x: vec![[0.0; W]; m.network.n_in],
            y: vec![[0.0; W]; m.n_outputs],
            u: vec![[0.0; W]; m.n_inputs],
            hidden: vec![[0.0; W]; m.network.hidden],
        }
    }

    /// Start lane `lane` of `block` at sample `k = L` from the first `L` samples of its inputs
    /// `u` and outputs `y` (physical, `L x n` row-major, as [`NarxModel::simulate`] takes them).
    pub fn start<const W: usize>(&self, block: &mut Block<W>, lane: usize, u: &[f64], y: &[f64]) {
        let m = self.model;
        let (l, nu, ny) = (m.max_lag(), m.n_inputs, m.n_outputs);
        let un: Vec<f64> = (0..l * nu).map(|j| self.normalise_input(j % nu, u[j])).collect();
        let yn: Vec<f64> = (0..l * ny).map(|j| self.normalise_output(j % ny, y[j])).collect();
        let mut x = vec![0.0; m.network.n_in];
        m.lags.fill(l, |i| &un[i * nu..(i + 1) * nu], |i| &yn[i * ny..(i + 1) * ny], &mut x);
        for (row, v) in block.x.iter_mut().zip(&x) {
            row[lane] = *v;
        }
    }

    /// Input `c` in mapminmax units, as [`crate::MapMinMax::apply`] computes it.
    #[inline(always)]
    pub fn normalise_input(&self, c: usize, v: f64) -> f64 {
        let (g, o) = self.plan.input_map[c];
        g * v + o
    }

    /// Output `c` in mapminmax units.
    #[inline(always)]
    pub fn normalise_output(&self, c: usize, v: f64) -> f64 {
        let (g, o) = self.plan.output_map[c];
        g * v + o
    }

    /// Output `c` in physical units, as [`crate::MapMinMax::reverse`] computes it.
    #[inline(always)]
    pub fn physical_output(&self, c: usize, v: f64) -> f64 {
        let (g, o) = self.plan.output_map[c];
        (v - o) / g
    }

    /// One step's prediction for every lane: `block.y = f(block.x)` (normalised; with the last
    /// output added for increment models), the hidden layer's `tanh` `libm`'s or
    /// ([`PORTABLE`](crate::tanh)) the portable one. Inlined, so that a caller compiled for wider
    /// vectors (`#[target_feature]`) gets them here too.
    #[inline(always)]
    pub fn predict<const W: usize, const PORTABLE: bool>(&self, block: &mut Block<W>) {
        let net = &self.model.network;
        let (r, s) = (net.n_in, net.hidden);
        let w = net.weights.as_slice();
        // The scalar order of every sum (bias first, then the weights in order), lane by lane.
        // Every neuron's sum first, then every `tanh` in one loop: the neurons' dependency
        // chains (a sum, a polynomial, a division) are independent, and one loop over them all
        // lets the core overlap them where a `tanh` after each sum would wait on its latency.
        for (i, a) in block.hidden.iter_mut().enumerate() {
            let row = &w[i * (r + 1)..(i + 1) * (r + 1)];
            // A local sum, stored once: summed in place the loop stayed scalar.
            let mut n = [row[r]; W];
            for (wv, xm) in row[..r].iter().zip(&block.x) {
                for l in 0..W {
                    n[l] += wv * xm[l];
                }
            }
            *a = n;
        }
        if PORTABLE {
            tanh::tanh_in_place(&mut block.hidden);
        } else {
            for a in block.hidden.iter_mut() {
                for l in 0..W {
                    a[l] = a[l].tanh();
                }
            }
        }
        let (off, width) = (net.output_offset(), net.row_width());
        for (o, y) in block.y.iter_mut().enumerate() {
            let row = &w[off + o * width..off + (o + 1) * width];
            let mut v = [row[s]; W];
            for (wv, a) in row[..s].iter().zip(&block.hidden) {
                for l in 0..W {
                    v[l] += wv * a[l];
                }
            }
            for (wv, xm) in row[s + 1..].iter().zip(&block.x) {
                for l in 0..W {
                    v[l] += wv * xm[l];
                }
            }
            if let Some(&m) = self.plan.last_output.get(o) {
                let last = &block.x[m];
                for l in 0..W {
                    v[l] += last[l];
                }
            }
            *y = v;
        }
    }

    /// Shift every lane's delay lines by one sample: `block.u` (`u(k)`) and `block.y` (`y(k)`)
    /// come in, the oldest values drop out; `block.x` is then the regressor for `k + 1`.
    #[inline(always)]
    pub fn advance<const W: usize>(&self, block: &mut Block<W>) {
        // Each regressor's source has a shorter delay, so a lower index in its line: going down
        // reads every source before it is overwritten.
        let next = &self.plan.next;
        for m in (0..next.len()).rev() {
            block.x[m] = match next[m] {
                Next::Regressor(j) => block.x[j],
                Next::Input(c) => block.u[c],
                Next::Output(c) => block.y[c],
            };
        }
    }
}

/// The lengths of a batch of signals with at least `min_rows` rows each, checked.
fn rows_of(what: &'static str, data: &[f64], batch: usize, cols: usize, min_rows: usize) -> Result<usize, NarxError> {
    if batch == 0 {
        if !data.is_empty() {
            return Err(NarxError::data(what, format!("{what}: {} values for a batch of 0 rollouts", data.len())));
        }
        return Ok(0);
    }
    let per = batch * cols;
    if per == 0 || !data.len().is_multiple_of(per) {
        return Err(NarxError::data(
            what,
            format!("{what}: {} values are not {batch} rollouts of whole samples of {cols} channels", data.len()),
        ));
    }
    let rows = data.len() / per;
    if rows < min_rows {
        return Err(NarxError::data(
            what,
            format!("{what} needs at least {min_rows} samples per rollout (the largest lag), got {rows}"),
        ));
    }
    Ok(rows)
}

impl NarxModel {
    /// Free runs of `batch` rollouts, each [`simulate`](Self::simulate) of its own inputs:
    /// `u` is `batch x T x n_inputs` and `y_init` `batch x T0 x n_outputs` (`T0 >= L`, the first
    /// `L` samples used), both rollout-major (see [`crate::batch`]). Returns the predictions of
    /// `y[L..T]`, `batch x (T - L) x n_outputs`: empty for `batch = 0` or `T <= L`. Equal bit for
    /// bit to [`simulate_with`](Self::simulate_with)`(Tanh::Portable, ..)` of every rollout.
    /// Errors name a length that does not fit.
    pub fn simulate_many(&self, u: &[f64], y_init: &[f64], batch: usize) -> Result<Rollouts, NarxError> {
        self.simulate_many_with(&BatchOptions::default(), u, y_init, batch)
    }

    /// [`simulate_many`](Self::simulate_many) with the `tanh` and instruction set chosen.
    pub fn simulate_many_with(
        &self,
        options: &BatchOptions,
        u: &[f64],
        y_init: &[f64],
        batch: usize,
    ) -> Result<Rollouts, NarxError> {
        let l = self.max_lag();
        let t = rows_of("u", u, batch, self.n_inputs, 0)?;
        let init = rows_of("y_init", y_init, batch, self.n_outputs, l)?;
        let steps = t.saturating_sub(l);
        let mut y_out = Rollouts::zeros(batch, steps, self.n_outputs);
        if steps == 0 {
            return Ok(y_out);
        }
        let kernel = BatchModel::new(self);
        let run = Open { kernel: &kernel, u, y_init, init_rows: init };
        match options.tanh {
            Tanh::Portable => dispatch(options.simd, OpenRun::<true> { run: &run, y_out: &mut y_out }),
            Tanh::Libm => dispatch(options.simd, OpenRun::<false> { run: &run, y_out: &mut y_out }),
        }
        Ok(y_out)
    }

    /// Closed-loop free runs of `batch` rollouts, each
    /// [`simulate_closed_loop`](Self::simulate_closed_loop) (no teacher) of its own excitation:
    /// `u[k] = sat(-K y_hat[k] + w[k])` on the model's own predictions. `w` is
    /// `batch x T x n_inputs`, `y_init` `batch x T0 x n_outputs` and `u_init`
    /// `batch x T1 x n_inputs` (`T0, T1 >= L`), rollout-major. Returns `(y_hat[L..T], u[L..T])`,
    /// empty for `batch = 0` or `T <= L`. Equal bit for bit to
    /// [`simulate_closed_loop_with`](Self::simulate_closed_loop_with)`(Tanh::Portable, ..)` of
    /// every rollout. Errors name a length that does not fit, a gain of the wrong size, or a
    /// saturation that is NaN or negative.
    pub fn simulate_closed_loop_many(
        &self,
        control: &ClosedLoop,
        w: &[f64],
        y_init: &[f64],
        u_init: &[f64],
        batch: usize,
    ) -> Result<(Rollouts, Rollouts), NarxError> {
        self.simulate_closed_loop_many_with(&BatchOptions::default(), control, w, y_init, u_init, batch)
    }

    /// [`simulate_closed_loop_many`](Self::simulate_closed_loop_many) with the `tanh` and
    /// instruction set chosen.
    pub fn simulate_closed_loop_many_with(
        &self,
        options: &BatchOptions,
        control: &ClosedLoop,
        w: &[f64],
        y_init: &[f64],
        u_init: &[f64],
        batch: usize,
    ) -> Result<(Rollouts, Rollouts), NarxError> {
        let (l, nu, ny) = (self.max_lag(), self.n_inputs, self.n_outputs);
        if control.gain.len() != nu * ny {
            return Err(NarxError::data(
                "gain",
                format!("the gain has {} entries, a {nu} x {ny} matrix needs {}", control.gain.len(), nu * ny),
            ));
        }
        if control.max_input.is_nan() || control.max_input < 0.0 {
            return Err(NarxError::data(
                "max_input",
                format!("max_input must be >= 0 (may be infinite), got {}", control.max_input),
            ));
        }
        let t = rows_of("w", w, batch, nu, 0)?;
        let init_rows = (rows_of("y_init", y_init, batch, ny, l)?, rows_of("u_init", u_init, batch, nu, l)?);
        let steps = t.saturating_sub(l);
        let (mut y_out, mut u_out) = (Rollouts::zeros(batch, steps, ny), Rollouts::zeros(batch, steps, nu));
        if steps == 0 {
            return Ok((y_out, u_out));
        }
        let kernel = BatchModel::new(self);
        let run =
            Closed { kernel: &kernel, gain: &control.gain, max_input: control.max_input, w, y_init, u_init, init_rows };
        let out = (&mut y_out, &mut u_out);
        match options.tanh {
            Tanh::Portable => dispatch(options.simd, ClosedRun::<true> { run: &run, out }),
            Tanh::Libm => dispatch(options.simd, ClosedRun::<false> { run: &run, out }),
        }
        Ok((y_out, u_out))
    }
}

/// One open-loop batch run: the model, the inputs (rollout-major) and the rows of `y_init`.
struct Open<'a> {
    kernel: &'a BatchModel<'a>,
    u: &'a [f64],
    y_init: &'a [f64],
    init_rows: usize,
}

/// One closed-loop batch run.
struct Closed<'a> {
    kernel: &'a BatchModel<'a>,
    /// `K`, `n_inputs x n_outputs` row-major.
    gain: &'a [f64],
    /// Saturation of every input [V for the pendulum].
    max_input: f64,
    w: &'a [f64],
    y_init: &'a [f64],
    u_init: &'a [f64],
    /// Rows per rollout of `y_init` and `u_init`.
    init_rows: (usize, usize),
}

/// An open-loop run as a [`Kernel`]: [`dispatch`] compiles [`Open::run`] once per instruction
/// set, so its lane loops (plain loops over arrays in memory, which the compiler vectorises)
/// become vectors of that width: the same operations, so the same bits, in each. The block width
/// stays [`LANES`] whatever the instruction set (the layout of [`Block`]s the vector env shares),
/// so the kernel's [`Lanes`] type goes unused.
struct OpenRun<'a, 'r, const PORTABLE: bool> {
    run: &'a Open<'a>,
    y_out: &'r mut Rollouts,
}

impl<const PORTABLE: bool> Kernel for OpenRun<'_, '_, PORTABLE> {
    type Output = ();
    #[inline(always)]
    fn run<L: Lanes>(self) {
        self.run.run::<LANES, PORTABLE>(self.y_out)
    }
}

/// A closed-loop run as a [`Kernel`], as [`OpenRun`].
struct ClosedRun<'a, 'r, const PORTABLE: bool> {
    run: &'a Closed<'a>,
    out: (&'r mut Rollouts, &'r mut Rollouts),
}

impl<const PORTABLE: bool> Kernel for ClosedRun<'_, '_, PORTABLE> {
    type Output = ();
    #[inline(always)]
    fn run<L: Lanes>(self) {
        let (y_out, u_out) = self.out;
        self.run.run::<LANES, PORTABLE>(y_out, u_out)
    }
}

/// Steps a block runs between copies of its excitation in and its outputs out: each lane's
/// rows then move as one contiguous run (16 interleaved rollouts, one sample at a time, were
/// cache misses on every lane's row).
const CHUNK: usize = 64;

impl Open<'_> {
    /// Block by block: each block runs all its steps before the next; the inputs and the
    /// outputs through per-chunk buffers in the block's `[sample][lane]` layout.
    #[inline(always)]
    fn run<const W: usize, const PORTABLE: bool>(&self, y_out: &mut Rollouts) {
        let kernel = self.kernel;
        let m = kernel.model;
        let (l, nu, ny) = (m.max_lag(), m.n_inputs, m.n_outputs);
        let (batch, steps) = (y_out.batch, y_out.steps);
        let t = steps + l;
        let mut block = kernel.block::<W>();
        let (mut u_buf, mut y_buf) = (vec![[0.0; W]; CHUNK * nu], vec![[0.0; W]; CHUNK * ny]);
        for b0 in (0..batch).step_by(W) {
            let lanes = W.min(batch - b0);
            // Spare lanes of the last block compute on zeros and are never read.
            block.x.iter_mut().for_each(|v| *v = [0.0; W]);
            u_buf.iter_mut().for_each(|v| *v = [0.0; W]);
            for lane in 0..lanes {
                let b = b0 + lane;
                kernel.start(&mut block, lane, &self.u[b * t * nu..], &self.y_init[b * self.init_rows * ny..]);
            }
            for k0 in (l..t).step_by(CHUNK) {
                let len = CHUNK.min(t - k0);
                for lane in 0..lanes {
                    let u = &self.u[((b0 + lane) * t + k0) * nu..][..len * nu];
                    for (slot, &v) in u_buf.iter_mut().zip(u) {
                        slot[lane] = v;
                    }
                }
                for j in 0..len {
                    kernel.predict::<W, PORTABLE>(&mut block);
                    // Whole lane arrays in and out of locals, so the lane loops are vector
                    // operations (and plain loops, not `map`, which may stay a call compiled for
                    // the baseline).
                    for c in 0..ny {
                        let ((g, o), yn) = (kernel.plan.output_map[c], block.y[c]);
                        let mut yp = [0.0; W];
                        for l in 0..W {
                            yp[l] = (yn[l] - o) / g;
                        }
                        y_buf[j * ny + c] = yp;
                    }
                    for (c, un) in block.u.iter_mut().enumerate() {
                        let (v, (g, o)) = (u_buf[j * nu + c], kernel.plan.input_map[c]);
                        for l in 0..W {
                            un[l] = g * v[l] + o;
                        }
                    }
                    kernel.advance(&mut block);
                }
                for lane in 0..lanes {
                    let row0 = (b0 + lane) * steps + k0 - l;
                    for (o, yp) in y_out.data[row0 * ny..][..len * ny].iter_mut().zip(&y_buf) {
                        *o = yp[lane];
                    }
                }
            }
        }
    }
}
impl Closed<'_> {
    /// Block by block: predict, controller on the physical predictions, shift; the excitation
    /// and the outputs through per-chunk buffers in the block's `[sample][lane]` layout.
    #[inline(always)]
    fn run<const W: usize, const PORTABLE: bool>(&self, y_out: &mut Rollouts, u_out: &mut Rollouts) {
        let kernel = self.kernel;
        let m = kernel.model;
        let (l, nu, ny) = (m.max_lag(), m.n_inputs, m.n_outputs);
        let (batch, steps) = (y_out.batch, y_out.steps);
        let t = steps + l;
        let (lo, hi) = (-self.max_input, self.max_input);
        let mut block = kernel.block::<W>();
        let mut y_phys = vec![[0.0; W]; ny];
        let (mut w_buf, mut y_buf, mut u_buf) =
            (vec![[0.0; W]; CHUNK * nu], vec![[0.0; W]; CHUNK * ny], vec![[0.0; W]; CHUNK * nu]);
        for b0 in (0..batch).step_by(W) {
            let lanes = W.min(batch - b0);
            // Spare lanes of the last block compute on zeros and are never read.
            block.x.iter_mut().for_each(|v| *v = [0.0; W]);
            w_buf.iter_mut().for_each(|v| *v = [0.0; W]);
            for lane in 0..lanes {
                let b = b0 + lane;
                let (yi, ui) = self.init_rows;
                kernel.start(&mut block, lane, &self.u_init[b * ui * nu..], &self.y_init[b * yi * ny..]);
            }
            for k0 in (l..t).step_by(CHUNK) {
                let len = CHUNK.min(t - k0);
                for lane in 0..lanes {
                    let w = &self.w[((b0 + lane) * t + k0) * nu..][..len * nu];
                    for (slot, &v) in w_buf.iter_mut().zip(w) {
                        slot[lane] = v;
                    }
                }
                for j in 0..len {
                    kernel.predict::<W, PORTABLE>(&mut block);
                    // Whole lane arrays in and out of locals, so the lane loops are vector
                    // operations (and plain loops, not `map`, which may stay a call compiled for
                    // the baseline).
                    for (c, yp) in y_phys.iter_mut().enumerate() {
                        let ((g, o), yn) = (kernel.plan.output_map[c], block.y[c]);
                        for l in 0..W {
                            yp[l] = (yn[l] - o) / g;
                        }
                    }
                    y_buf[j * ny..(j + 1) * ny].copy_from_slice(&y_phys);
                    // u = sat(w - K y) in the scalar loop's order, the clamp as f64::clamp does it.
                    for i in 0..nu {
                        let mut v = w_buf[j * nu + i];
                        for (c, yp) in y_phys.iter().enumerate() {
                            let (g, yp) = (self.gain[i * ny + c], *yp);
                            for lane in 0..W {
                                v[lane] -= g * yp[lane];
                            }
                        }
                        let (g, o) = kernel.plan.input_map[i];
                        for l in 0..W {
                            let s = if v[l] < lo { lo } else { v[l] };
                            v[l] = if s > hi { hi } else { s };
                            block.u[i][l] = g * v[l] + o;
                        }
                        u_buf[j * nu + i] = v;
                    }
                    kernel.advance(&mut block);
                }
                for lane in 0..lanes {
                    let row0 = (b0 + lane) * steps + k0 - l;
                    for (o, yp) in y_out.data[row0 * ny..][..len * ny].iter_mut().zip(&y_buf) {
                        *o = yp[lane];
                    }
                    for (o, up) in u_out.data[row0 * nu..][..len * nu].iter_mut().zip(&u_buf) {
                        *o = up[lane];
                    }
                }
            }
        }
    }
}
