use crate::network::Network;
use nalgebra::{DMatrix, DVector};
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

struct Partial {
    g: DMatrix<f64>,
    cross: DMatrix<f64>,
    hh: DMatrix<f64>,
    je: DVector<f64>,
    sse: f64,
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
    fn forward_sse(&self, w: &DVector<f64>, set: &SampleSet, mut keep: Option<&mut ForwardCache>) -> f64 {
        let (r, s, o) = self.dims();
        let q = set.t.len() / o;
        let (mut a, mut y) = (vec![0.0; s], vec![0.0; o]);
        if let Some(c) = keep.as_deref_mut() {
            c.weights.clear();
            c.weights.extend_from_slice(w.as_slice());
            c.a.resize(q * s, 0.0);
            c.y.resize(q * o, 0.0);
        }
        let mut sse = 0.0;
        for k in 0..q {
            self.shape.forward_into(w, &set.x[k * r..(k + 1) * r], &mut a, &mut y);
            for j in 0..o {
                let e = self.error_scale[j] * (set.t[k * o + j] - y[j]);
                sse += e * e;
            }
            if let Some(c) = keep.as_deref_mut() {
                c.a[k * s..(k + 1) * s].copy_from_slice(&a);
                c.y[k * o..(k + 1) * o].copy_from_slice(&y);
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

    /// Sufficient statistics of samples `range` of the training set.
    fn partial(&self, w: &DVector<f64>, range: std::ops::Range<usize>) -> Partial {
        let (r, s, o) = self.dims();
        let (ps, px, ph) = (s * (s + 1) / 2, (r + 1) * (r + 2) / 2, s * (r + 1));
        let off = self.shape.output_offset();
        let width = self.shape.row_width();
        let ws = w.as_slice();
        let c2: Vec<f64> = self.error_scale.iter().map(|c| c * c).collect();
        let mut out = Partial {
            g: DMatrix::zeros(ps, px),
            cross: DMatrix::zeros(ph, width),
            hh: DMatrix::zeros(width, width),
            je: DVector::zeros(self.shape.n_params()),
            sse: 0.0,
        };
        // Samples per block: long enough for the products to run at gemm speed, short enough that
        // the packed-pair block (ps x B) stays near 8 MB.
        let block = ((1 << 20) / ps.max(1)).clamp(256, 4096);
        let mut a = vec![0.0; s];
        let mut y = vec![0.0; o];
        let mut xt = vec![1.0; r + 1];
        let (mut g, mut d) = (vec![0.0; s], vec![0.0; s]);
        let cached = self.cache.weights.as_slice() == ws;
        let mut start = range.start;
        while start < range.end {
            let rows = block.min(range.end - start);
            // Per-sample columns (contiguous in column-major storage); products through gemm.
            let mut ft = DMatrix::zeros(ps, rows);
            let mut et = DMatrix::zeros(px, rows);
            let mut dxt = DMatrix::zeros(ph, rows);
            let mut ht = DMatrix::zeros(width, rows);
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
                let hcol = &mut ht.as_mut_slice()[b * width..(b + 1) * width];
                hcol[..s].copy_from_slice(&a);
                hcol[s] = 1.0;
                hcol[s + 1..].copy_from_slice(&x[..width - s - 1]);
                // Residuals r = t - y, weighted; g = d o (W2' (c^2 o r)) drives the hidden J'e.
                g.fill(0.0);
                for j in 0..o {
                    let res = self.train.t[k * o + j] - y[j];
                    out.sse += c2[j] * res * res;
                    let row = &ws[off + j * width..off + j * width + s];
                    for i in 0..s {
                        g[i] += row[i] * c2[j] * res;
                    }
                    for (m, hm) in hcol.iter().enumerate() {
                        out.je[off + j * width + m] -= c2[j] * res * hm;
                    }
                }
                for (di, ai) in d.iter_mut().zip(&a) {
                    *di = 1.0 - ai * ai;
                }
                let fcol = &mut ft.as_mut_slice()[b * ps..(b + 1) * ps];
                let dcol = &mut dxt.as_mut_slice()[b * ph..(b + 1) * ph];
                let mut col = 0;
                for i in 0..s {
                    g[i] *= d[i];
                    for (al, &xa) in xt.iter().enumerate() {
                        out.je[i * (r + 1) + al] -= g[i] * xa;
                        dcol[i * (r + 1) + al] = d[i] * xa;
                    }
                    for &dj in &d[i..] {
                        fcol[col] = d[i] * dj;
                        col += 1;
                    }
                }
                let ecol = &mut et.as_mut_slice()[b * px..(b + 1) * px];
                let mut col = 0;
                for al in 0..=r {
                    for be in al..=r {
                        ecol[col] = xt[al] * xt[be];
                        col += 1;
                    }
                }
            }
            out.g.gemm(1.0, &ft, &et.transpose(), 1.0);
            let htt = ht.transpose();
            out.cross.gemm(1.0, &dxt, &htt, 1.0);
            out.hh.gemm(1.0, &ht, &htt, 1.0);
            start += rows;
        }
        out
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
        let threads = self.threads.max(1).min(q.div_ceil(512).max(1));
        let chunk = q.div_ceil(threads);
        let this = &*self;
        let parts: Vec<Partial> = if threads == 1 {
            vec![this.partial(w, 0..q)]
        } else {
            std::thread::scope(|sc| {
                let handles: Vec<_> = (0..threads)
                    .map(|t| {
                        let range = (t * chunk).min(q)..((t + 1) * chunk).min(q);
                        sc.spawn(move || this.partial(w, range))
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().expect("worker panicked")).collect()
            })
        };
        let mut total = parts.into_iter().reduce(|mut a, b| {
            a.g += b.g;
            a.cross += b.cross;
            a.hh += b.hh;
            a.je += b.je;
            a.sse += b.sse;
            a
        });
        let p = total.as_mut().expect("at least one part");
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
        Ok(p.sse)
    }

    fn validation_mse(&mut self, w: &DVector<f64>) -> Result<Option<f64>, Infallible> {
        Ok(self.validation.as_ref().filter(|v| !v.t.is_empty()).map(|v| self.set_mse(w, v)))
    }

    fn test_mse(&mut self, w: &DVector<f64>) -> Result<Option<f64>, Infallible> {
        Ok(self.test.as_ref().filter(|v| !v.t.is_empty()).map(|v| self.set_mse(w, v)))
    }
}
