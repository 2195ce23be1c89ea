use crate::tanh;
use nalgebra::DVector;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A two-layer feed-forward network: `y = W2 [tanh(W1 [x; 1]); 1]` (tansig hidden layer,
/// purelin outputs), all in mapminmax-normalised units; with `linear`, a linear term over the
/// same regressors runs in parallel: `y = W2 [tanh(W1 [x; 1]); 1] + L x` (the structure of
/// MATLAB's `nlarx` sigmoid networks). With `linear` and no hidden neurons it is an ARX model.
///
/// Weight layout (the flat vector trainlm sees): for each hidden neuron `i`, its `r` input
/// weights then its bias (`i * (r + 1) ..`); then for each output `o` one row of
/// [`row_width`](Self::row_width): its `S` hidden weights, its bias, and (with `linear`) its `r`
/// linear weights (`S (r + 1) + o row_width ..`). Without `linear` this is the toolbox's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    /// Regressors `r`.
    pub n_in: usize,
    /// Hidden neurons `S`.
    pub hidden: usize,
    /// Outputs `O`.
    pub n_out: usize,
    /// A linear term `L x` in parallel with the hidden layer.
    pub linear: bool,
    pub weights: DVector<f64>,
}

impl Network {
    pub fn n_params_for(n_in: usize, hidden: usize, n_out: usize, linear: bool) -> usize {
        hidden * (n_in + 1) + n_out * (hidden + 1 + if linear { n_in } else { 0 })
    }

    /// [`Network::n_params_for`], or None where it would overflow (counts read from a file).
    pub fn checked_n_params_for(n_in: usize, hidden: usize, n_out: usize, linear: bool) -> Option<usize> {
        let row = hidden.checked_add(1)?.checked_add(if linear { n_in } else { 0 })?;
        hidden.checked_mul(n_in.checked_add(1)?)?.checked_add(n_out.checked_mul(row)?)
    }

    pub fn n_params(&self) -> usize {
        Self::n_params_for(self.n_in, self.hidden, self.n_out, self.linear)
    }

    /// Weights per output row: `S` hidden weights, the bias, and `r` linear weights with `linear`.
    #[inline]
    pub fn row_width(&self) -> usize {
        self.hidden + 1 + if self.linear { self.n_in } else { 0 }
    }

    /// Offset of the output layer in the weight vector.
    #[inline]
    pub fn output_offset(&self) -> usize {
        self.hidden * (self.n_in + 1)
    }

    /// Nguyen-Widrow (`initnw`) for the tansig layer, uniform(-1, 1) for the output layer.
    pub fn nguyen_widrow(n_in: usize, hidden: usize, n_out: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut w = DVector::zeros(Self::n_params_for(n_in, hidden, n_out, false));
        let magnitude = 0.7 * (hidden as f64).powf(1.0 / n_in.max(1) as f64);
        for i in 0..hidden {
            let base = i * (n_in + 1);
            let mut row: Vec<f64> = (0..n_in).map(|_| rng.sample::<f64, _>(StandardNormal)).collect();
            let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
            for v in &mut row {
                *v *= magnitude / norm;
            }
            // linspace(-1, 1, S) (MATLAB gives [1] for S = 1), signed like the first weight.
            let spread = if hidden == 1 { 1.0 } else { -1.0 + 2.0 * i as f64 / (hidden - 1) as f64 };
            let sign = if n_in > 0 && row[0] < 0.0 { -1.0 } else { 1.0 };
            let bias = magnitude * spread * sign;
            // Inputs span [-1, 1] after mapminmax; tansig's active region is [-2, 2]: double both.
            for (a, v) in row.iter().enumerate() {
                w[base + a] = 2.0 * v;
            }
            w[base + n_in] = 2.0 * bias;
        }
        let off = hidden * (n_in + 1);
        for k in off..w.len() {
            w[k] = rng.random_range(-1.0..1.0);
        }
        Network { n_in, hidden, n_out, linear: false, weights: w }
    }

    /// This network with a linear term added (its weights zero), the rest unchanged.
    pub fn with_linear_term(&self) -> Self {
        if self.linear {
            return self.clone();
        }
        let (r, s) = (self.n_in, self.hidden);
        let off = self.output_offset();
        let mut w = Vec::with_capacity(Self::n_params_for(r, s, self.n_out, true));
        w.extend_from_slice(&self.weights.as_slice()[..off]);
        for o in 0..self.n_out {
            w.extend_from_slice(&self.weights.as_slice()[off + o * (s + 1)..off + (o + 1) * (s + 1)]);
            w.extend(std::iter::repeat_n(0.0, r));
        }
        Network { linear: true, weights: DVector::from_vec(w), ..*self }
    }

    /// Outputs for one regressor `x` (normalised), written to `y`; `a` receives the hidden
    /// activations (length `S`).
    #[inline]
    pub fn forward_into(&self, w: &DVector<f64>, x: &[f64], a: &mut [f64], y: &mut [f64]) {
        self.forward_into_slice(w.as_slice(), x, a, y)
    }

    /// [`forward_into`](Self::forward_into) with the weights as a slice.
    #[inline]
    pub fn forward_into_slice(&self, ws: &[f64], x: &[f64], a: &mut [f64], y: &mut [f64]) {
        self.forward_into_slice_with::<false>(ws, x, a, y)
    }

    /// [`forward_into_slice`](Self::forward_into_slice) with the hidden layer's `tanh` chosen at
    /// compile time: `libm` (`PORTABLE = false`, what training and every default path use) or
    /// [`crate::tanh::tanh`], whose bits the batch kernel's lanes reproduce.
    #[inline(always)]
    pub fn forward_into_slice_with<const PORTABLE: bool>(&self, ws: &[f64], x: &[f64], a: &mut [f64], y: &mut [f64]) {
        let r = self.n_in;
        for (i, ai) in a.iter_mut().enumerate() {
            let row = &ws[i * (r + 1)..(i + 1) * (r + 1)];
            let mut n = row[r];
            for (wv, xv) in row[..r].iter().zip(x) {
                n += wv * xv;
            }
            *ai = if PORTABLE { tanh::tanh(n) } else { n.tanh() };
        }
        let off = self.output_offset();
        let s = self.hidden;
        let width = self.row_width();
        for (o, yo) in y.iter_mut().enumerate() {
            let row = &ws[off + o * width..off + (o + 1) * width];
            let mut v = row[s];
            for (wv, av) in row[..s].iter().zip(a.iter()) {
                v += wv * av;
            }
            for (wv, xv) in row[s + 1..].iter().zip(x) {
                v += wv * xv;
            }
            *yo = v;
        }
    }

    /// Outputs for one regressor with this network's own weights.
    pub fn forward(&self, x: &[f64], y: &mut [f64]) {
        let mut a = vec![0.0; self.hidden];
        self.forward_into(&self.weights, x, &mut a, y);
    }
}
