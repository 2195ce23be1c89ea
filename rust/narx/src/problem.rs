use crate::network::Network;
use nalgebra::{DMatrix, DMatrixView, DVector};
use servo_lm::LeastSquaresProblem;
use std::convert::Infallible;

/// Regression samples: regressors `x` (Q x r) and targets `t` (Q x O), row-major, normalised.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleSet {
    pub x: Vec<f64>,
    pub t: Vec<f64>,
}

impl SampleSet {
    pub fn len(&self, r: usize) -> usize {
        self.x.len().checked_div(r).unwrap_or(0)
    }
}

/// Series-parallel NARX training as a least-squares problem for trainlm.
///
/// Errors are `e_ko = c_o (t_ko - y_ko)` for sample `k` and output `o`: with `c_o` the output's
/// mapminmax reverse gain the errors are in target units (normalisation "none", the toolbox's
/// default), with `c_o = 1` they are in normalised units ("standard").
///
/// `J'J` is formed without `J`: for one hidden layer the hidden-hidden block is
/// `sum_k (C o d_k d_k') (x) (x_k x_k')` with `C = W2' diag(c^2) W2`, so it costs one product of
/// the packed pairs `d_ki d_kj` (S(S+1)/2 columns) with the packed pairs `x_ka x_kb`
/// ((r+1)(r+2)/2 columns) instead of `O` rank-one updates of size `P^2` per sample. Each output
/// row's weights see the features `h = [a; 1; x]` (`x` only with a linear term), so the blocks
/// that touch them are products of `h` with itself and with the packed `d x`.
#[derive(Debug, Clone)]
pub struct NarxProblem {
    pub shape: Network,
    pub train: SampleSet,
    pub validation: Option<SampleSet>,
    pub test: Option<SampleSet>,
    /// Per-output error scale `c_o`.
    pub error_scale: Vec<f64>,
    /// Samples per block of dense Jacobian rows (QR solve, tests).
    pub block_samples: usize,
    /// Worker threads for the normal equations.
    pub threads: usize,
    /// The training-set forward pass of the last `sse` call: an accepted trial point is where the
    /// next normal equations are formed, so its activations need not be computed twice.
    cache: ForwardCache,
    /// One per worker, kept between epochs: the per-sample columns are megabytes, and allocating
    /// them afresh every epoch cost page faults and zeroing (a third of a hidden-10 epoch).
    workers: Vec<Columns>,
    /// The sums of each piece of the training samples, kept between epochs too.
    pieces: Vec<Sums>,
}

#[derive(Debug, Clone, Default)]
struct ForwardCache {
    weights: Vec<f64>,
    /// Hidden activations, Q x S.
    a: Vec<f64>,
    /// Outputs, Q x O.
    y: Vec<f64>,
}

/// Packed index of the unordered pair `(i, j)`, `i <= j < n`.
#[inline]
fn pair(i: usize, j: usize, n: usize) -> usize {
    let (a, b) = if i <= j { (i, j) } else { (j, i) };
    a * n - a * (a + 1) / 2 + b
}

/// The packed products `v_i v_j`, `i <= j`, row by row (the order of [`pair`]), into `out`.
#[inline]
fn pairs(v: &[f64], out: &mut [f64]) {
    let mut rest = out;
    for (i, &vi) in v.iter().enumerate() {
        let (head, tail) = rest.split_at_mut(v.len() - i);
        for (f, &vj) in head.iter_mut().zip(&v[i..]) {
            *f = vi * vj;
        }
        rest = tail;
    }
}

/// The normal equations' sums over one piece of the training samples.
#[derive(Debug, Clone, Default)]
struct Sums {
    g: DMatrix<f64>,
    cross: DMatrix<f64>,
    hh: DMatrix<f64>,
    je: DVector<f64>,
    sse: f64,
}

/// One worker's per-sample columns: column-major blocks of `rows` columns, one per sample, of the
/// packed pairs `d_i d_j` (ps), packed pairs `x_a x_b` (px), `d_i x_a` (ph) and the output
/// features `h` (width).
#[derive(Debug, Clone, Default)]
struct Columns {
    ft: Vec<f64>,
    et: Vec<f64>,
    dxt: Vec<f64>,
    ht: Vec<f64>,
}

/// The most pieces the training samples are cut into for the normal equations (at least 512
/// samples each). Fixed, not one per thread: the pieces' sums are added in order, so `J'J` is the
/// same whatever the number of threads, and a worker whose core is busy takes fewer pieces.
const PIECES: usize = 8;

/// Above this size [bytes] of one piece's packed-pair sums (hidden above about 110 at lags 2/2)
/// there is one piece per worker instead, as many sums as before the pieces: an epoch is then
/// long enough that a busy core costs little, and memory stays what it was.
const PIECE_SUMS_BYTES: usize = 4 << 20;

/// The pieces the normal equations of `q` training samples are summed over, for `threads`
/// workers and `pair_sums` values in a piece's packed-pair sums (`ps * px`).
fn n_pieces(q: usize, threads: usize, pair_sums: usize) -> usize {
    let most = q.div_ceil(512).max(1);
    if pair_sums.saturating_mul(8) > PIECE_SUMS_BYTES {
        threads.max(1).min(most)
    } else {
        PIECES.min(most)
    }
}

impl NarxProblem {
    /// A problem with 256-sample Jacobian blocks and one worker thread per core.
    pub fn new(
        shape: Network,
        train: SampleSet,
        validation: Option<SampleSet>,
        test: Option<SampleSet>,
        error_scale: Vec<f64>,
    ) -> Self {
        NarxProblem {
            shape,
            train,
            validation,
            test,
            error_scale,
            block_samples: 256,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cache: ForwardCache::default(),
            workers: Vec::new(),
            pieces: Vec::new(),
        }
    }

    fn dims(&self) -> (usize, usize, usize) {
        (self.shape.n_in, self.shape.hidden, self.shape.n_out)
    }

    /// Weighted SSE of a sample set.
    pub fn set_sse(&self, w: &DVector<f64>, set: &SampleSet) -> f64 {
        self.forward_sse(w, set, None)
    }

    /// Weighted SSE of `set`, keeping the forward pass in `keep` when given.
    ///
    /// The samples' forward passes (the `tanh`s: most of the cost) run on the worker threads;
    /// the errors are then summed on this thread in sample order, so the SSE does not depend on
    /// the number of threads.
    fn forward_sse(&self, w: &DVector<f64>, set: &SampleSet, keep: Option<&mut ForwardCache>) -> f64 {
        let (r, s, o) = self.dims();
        let q = set.t.len() / o;
        let mut local = ForwardCache::default();
        let c = keep.unwrap_or(&mut local);
        c.weights.clear();
        c.weights.extend_from_slice(w.as_slice());
        c.a.resize(q * s, 0.0);
        c.y.resize(q * o, 0.0);
        let forward = |first: usize, a: &mut [f64], y: &mut [f64]| {
            let mut none: [f64; 0] = [];
            for (b, yk) in y.chunks_exact_mut(o).enumerate() {
                let k = first + b;
                let ak = if s == 0 { &mut none[..] } else { &mut a[b * s..(b + 1) * s] };
                self.shape.forward_into(w, &set.x[k * r..(k + 1) * r], ak, yk);
            }
        };
        // Below about a thousand samples a thread costs more than it saves.
        let threads = self.threads.max(1).min(q.div_ceil(1024).max(1));
        if threads == 1 {
            forward(0, &mut c.a, &mut c.y);
        } else {
            // Pieces handed out one at a time, this thread working too: on a shared machine a
            // worker whose core is busy takes fewer of them instead of holding the others up.
            const PIECE: usize = 256;
            let mut pieces = Vec::with_capacity(q.div_ceil(PIECE));
            let (mut a_rest, mut y_rest) = (&mut c.a[..], &mut c.y[..]);
            for first in (0..q).step_by(PIECE) {
                let n = PIECE.min(q - first);
                let (a, a_tail) = std::mem::take(&mut a_rest).split_at_mut(n * s);
                let (y, y_tail) = std::mem::take(&mut y_rest).split_at_mut(n * o);
                (a_rest, y_rest) = (a_tail, y_tail);
                pieces.push((first, a, y));
            }
            let queue = std::sync::Mutex::new(pieces.into_iter());
            let work = || loop {
                let piece = queue.lock().expect("no worker panics holding the queue").next();
                match piece {
                    Some((first, a, y)) => forward(first, a, y),
                    None => break,
                }
            };
            std::thread::scope(|sc| {
                for _ in 1..threads {
                    sc.spawn(work);
                }
                work();
            });
        }
        let mut sse = 0.0;
        for (tk, yk) in set.t.chunks_exact(o).zip(c.y.chunks_exact(o)) {
            for j in 0..o {
                let e = self.error_scale[j] * (tk[j] - yk[j]);
                sse += e * e;
            }
        }
        sse
    }

    fn set_mse(&self, w: &DVector<f64>, set: &SampleSet) -> f64 {
        let n = set.t.len();
        if n == 0 {
            f64::NAN
        } else {
            self.set_sse(w, set) / n as f64
        }
    }

    /// Sufficient statistics of samples `range` of the training set, into `out` (its buffers
    /// reused, its sums reset).
    fn partial(&self, w: &DVector<f64>, range: std::ops::Range<usize>, out: &mut Sums, cols: &mut Columns) {
        let (r, s, o) = self.dims();
        let (ps, px, ph) = (s * (s + 1) / 2, (r + 1) * (r + 2) / 2, s * (r + 1));
        let off = self.shape.output_offset();
        let width = self.shape.row_width();
        let ws = w.as_slice();
        let c2: Vec<f64> = self.error_scale.iter().map(|c| c * c).collect();
        let zero = |m: &mut DMatrix<f64>, rows: usize, cols: usize| {
            if m.shape() == (rows, cols) {
                m.fill(0.0);
            } else {
                *m = DMatrix::zeros(rows, cols);
            }
        };
        zero(&mut out.g, ps, px);
        zero(&mut out.cross, ph, width);
        zero(&mut out.hh, width, width);
        if out.je.len() == self.shape.n_params() {
            out.je.fill(0.0);
        } else {
            out.je = DVector::zeros(self.shape.n_params());
        }
        out.sse = 0.0;
        // Samples per block: long enough for the products to run at gemm speed, short enough that
        // the packed-pair block (ps x B) stays near 8 MB.
        let block = ((1 << 20) / ps.max(1)).clamp(256, 4096);
        let most = block.min(range.len());
        // Every entry of a block's columns is written before it is read: no zeroing needed.
        for (buf, len) in [(&mut cols.ft, ps), (&mut cols.et, px), (&mut cols.dxt, ph), (&mut cols.ht, width)] {
            if buf.len() < len * most {
                buf.resize(len * most, 0.0);
            }
        }
        let mut a = vec![0.0; s];
        let mut y = vec![0.0; o];
        let mut xt = vec![1.0; r + 1];
        let (mut g, mut d) = (vec![0.0; s], vec![0.0; s]);
        let cached = self.cache.weights.as_slice() == ws;
        let mut start = range.start;
        while start < range.end {
            let rows = block.min(range.end - start);
            // Per-sample columns (contiguous in column-major storage); products through gemm.
            for b in 0..rows {
                let k = start + b;
                let x = &self.train.x[k * r..(k + 1) * r];
                xt[..r].copy_from_slice(x);
                if cached {
                    a.copy_from_slice(&self.cache.a[k * s..(k + 1) * s]);
                    y.copy_from_slice(&self.cache.y[k * o..(k + 1) * o]);
                } else {
                    self.shape.forward_into(w, x, &mut a, &mut y);
                }
                // Features h = [a; 1; x] of the output rows.
                let hcol = &mut cols.ht[b * width..(b + 1) * width];
                hcol[..s].copy_from_slice(&a);
                hcol[s] = 1.0;
                hcol[s + 1..].copy_from_slice(&x[..width - s - 1]);
                // Residuals r = t - y, weighted; g = d o (W2' (c^2 o r)) drives the hidden J'e.
                // (Loops over zipped slices: no bounds checks, so the compiler can use vectors;
                // every value is the same expression as before, in the same order.)
                g.fill(0.0);
                let (je_hidden, je_out) = out.je.as_mut_slice().split_at_mut(off);
                let t = &self.train.t[k * o..(k + 1) * o];
                for (j, (je_row, (&tj, &yj))) in je_out.chunks_exact_mut(width).zip(t.iter().zip(&y)).enumerate() {
                    let res = tj - yj;
                    out.sse += c2[j] * res * res;
                    let row = &ws[off + j * width..off + j * width + s];
                    for (gi, &wi) in g.iter_mut().zip(row) {
                        *gi += wi * c2[j] * res;
                    }
                    let cr = c2[j] * res;
                    for (je, &hm) in je_row.iter_mut().zip(hcol.iter()) {
                        *je -= cr * hm;
                    }
                }
                for (di, ai) in d.iter_mut().zip(&a) {
                    *di = 1.0 - ai * ai;
                }
                let rp = r + 1;
                let dcol = &mut cols.dxt[b * ph..(b + 1) * ph];
                for (((gi, &di), je_row), d_row) in
                    g.iter_mut().zip(&d).zip(je_hidden.chunks_exact_mut(rp)).zip(dcol.chunks_exact_mut(rp))
                {
                    *gi *= di;
                    let gi = *gi;
                    for ((je, dx), &xa) in je_row.iter_mut().zip(d_row.iter_mut()).zip(&xt) {
                        *je -= gi * xa;
                        *dx = di * xa;
                    }
                }
                pairs(&d, &mut cols.ft[b * ps..(b + 1) * ps]);
                pairs(&xt, &mut cols.et[b * px..(b + 1) * px]);
            }
            // The transposes as strided views of the same columns (gemm packs its operands
            // whatever their strides): no copies.
            let ft = DMatrixView::from_slice(&cols.ft[..ps * rows], ps, rows);
            let dxt = DMatrixView::from_slice(&cols.dxt[..ph * rows], ph, rows);
            let ht = DMatrixView::from_slice(&cols.ht[..width * rows], width, rows);
            let ett = DMatrixView::from_slice_with_strides(&cols.et[..px * rows], rows, px, px, 1);
            let htt = DMatrixView::from_slice_with_strides(&cols.ht[..width * rows], rows, width, width, 1);
            out.g.gemm(1.0, &ft, &ett, 1.0);
            out.cross.gemm(1.0, &dxt, &htt, 1.0);
            out.hh.gemm(1.0, &ht, &htt, 1.0);
            start += rows;
        }
    }
}

impl LeastSquaresProblem for NarxProblem {
    type Error = Infallible;

    fn n_params(&self) -> usize {
        self.shape.n_params()
    }

    fn n_errors(&self) -> usize {
        self.train.t.len()
    }

    fn n_blocks(&self) -> usize {
        let q = self.train.t.len() / self.shape.n_out;
        q.div_ceil(self.block_samples.max(1))
    }

    fn block(
        &mut self,
        w: &DVector<f64>,
        blk: usize,
        e: &mut DVector<f64>,
        j: &mut DMatrix<f64>,
    ) -> Result<(), Infallible> {
        let (r, s, o) = self.dims();
        let q = self.train.t.len() / o;
        let start = blk * self.block_samples;
        let end = (start + self.block_samples).min(q);
        let off = self.shape.output_offset();
        let width = self.shape.row_width();
        let ws = w.as_slice();
        *e = DVector::zeros((end - start) * o);
        *j = DMatrix::zeros((end - start) * o, self.shape.n_params());
        let mut a = vec![0.0; s];
        let mut y = vec![0.0; o];
        for k in start..end {
            let x = &self.train.x[k * r..(k + 1) * r];
            self.shape.forward_into(w, x, &mut a, &mut y);
            for out in 0..o {
                let row = (k - start) * o + out;
                let c = self.error_scale[out];
                e[row] = c * (self.train.t[k * o + out] - y[out]);
                let base = off + out * width;
                for i in 0..s {
                    let v = -c * ws[base + i] * (1.0 - a[i] * a[i]);
                    for (al, &xa) in x.iter().chain(std::iter::once(&1.0)).enumerate() {
                        j[(row, i * (r + 1) + al)] = v * xa;
                    }
                    j[(row, base + i)] = -c * a[i];
                }
                j[(row, base + s)] = -c;
                for m in s + 1..width {
                    j[(row, base + m)] = -c * x[m - s - 1];
                }
            }
        }
        Ok(())
    }

    fn sse(&mut self, w: &DVector<f64>) -> Result<f64, Infallible> {
        let mut cache = std::mem::take(&mut self.cache);
        let sse = self.forward_sse(w, &self.train, Some(&mut cache));
        self.cache = cache;
        Ok(sse)
    }

    fn normal_equations(
        &mut self,
        w: &DVector<f64>,
        jj: &mut DMatrix<f64>,
        je: &mut DVector<f64>,
    ) -> Result<f64, Infallible> {
        let (r, s, o) = self.dims();
        let q = self.train.t.len() / o;
        let pair_sums = (s * (s + 1) / 2) * ((r + 1) * (r + 2) / 2);
        let n_pieces = n_pieces(q, self.threads, pair_sums);
        let threads = self.threads.max(1).min(n_pieces);
        let len = q.div_ceil(n_pieces);
        let mut parts = std::mem::take(&mut self.pieces);
        parts.resize_with(n_pieces, Sums::default);
        let mut cols = std::mem::take(&mut self.workers);
        cols.resize_with(threads, Columns::default);
        let this = &*self;
        {
            let queue = std::sync::Mutex::new(parts.iter_mut().enumerate());
            let work = |c: &mut Columns| loop {
                let next = queue.lock().expect("no worker panics holding the queue").next();
                match next {
                    Some((i, piece)) => this.partial(w, (i * len).min(q)..((i + 1) * len).min(q), piece, c),
                    None => break,
                }
            };
            let (first, rest) = cols.split_first_mut().expect("at least one worker");
            if rest.is_empty() {
                work(first);
            } else {
                std::thread::scope(|sc| {
                    for c in rest.iter_mut() {
                        sc.spawn(move || work(c));
                    }
                    work(first);
                });
            }
        }
        // Summed in piece order.
        let (p, rest) = parts.split_first_mut().expect("at least one piece");
        for b in rest.iter() {
            p.g += &b.g;
            p.cross += &b.cross;
            p.hh += &b.hh;
            p.je += &b.je;
            p.sse += b.sse;
        }
        let off = self.shape.output_offset();
        let ws = w.as_slice();
        let c2: Vec<f64> = self.error_scale.iter().map(|c| c * c).collect();
        let width = self.shape.row_width();
        // C = W2s' diag(c^2) W2s.
        let mut cmat = DMatrix::<f64>::zeros(s, s);
        for out in 0..o {
            let row = &ws[off + out * width..off + out * width + s];
            for i in 0..s {
                for jn in 0..s {
                    cmat[(i, jn)] += c2[out] * row[i] * row[jn];
                }
            }
        }
        jj.fill(0.0);
        let rp = r + 1;
        for i in 0..s {
            for jn in 0..s {
                let cij = cmat[(i, jn)];
                let prow = pair(i, jn, s);
                for al in 0..rp {
                    for be in 0..rp {
                        jj[(i * rp + al, jn * rp + be)] = cij * p.g[(prow, pair(al, be, rp))];
                    }
                }
            }
        }
        for out in 0..o {
            let base = off + out * width;
            for i in 0..s {
                let scale = c2[out] * ws[base + i];
                for al in 0..rp {
                    let hrow = i * rp + al;
                    for jn in 0..width {
                        let v = scale * p.cross[(hrow, jn)];
                        jj[(hrow, base + jn)] = v;
                        jj[(base + jn, hrow)] = v;
                    }
                }
            }
            for a in 0..width {
                for b in 0..width {
                    jj[(base + a, base + b)] = c2[out] * p.hh[(a, b)];
                }
            }
        }
        je.copy_from(&p.je);
        let sse = p.sse;
        (self.pieces, self.workers) = (parts, cols);
        Ok(sse)
    }

    fn validation_mse(&mut self, w: &DVector<f64>) -> Result<Option<f64>, Infallible> {
        Ok(self.validation.as_ref().filter(|v| !v.t.is_empty()).map(|v| self.set_mse(w, v)))
    }

    fn test_mse(&mut self, w: &DVector<f64>) -> Result<Option<f64>, Infallible> {
        Ok(self.test.as_ref().filter(|v| !v.t.is_empty()).map(|v| self.set_mse(w, v)))
    }
}
