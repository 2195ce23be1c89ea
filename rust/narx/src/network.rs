use nalgebra::DVector;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A two-layer feed-forward network: `y = W2 [tanh(W1 [x; 1]); 1]` (tansig hidden layer,
/// purelin outputs), all in mapminmax-normalised units.
///
/// Weight layout (the flat vector trainlm sees): for each hidden neuron `i`, its `r` input
/// weights then its bias (`i * (r + 1) ..`); then for each output `o`, its `S` hidden weights then
/// its bias (`S (r + 1) + o (S + 1) ..`).
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    /// Regressors `r`.
    pub n_in: usize,
    /// Hidden neurons `S`.
    pub hidden: usize,
    /// Outputs `O`.
    pub n_out: usize,
    pub weights: DVector<f64>,
}

impl Network {
    pub fn n_params_for(n_in: usize, hidden: usize, n_out: usize) -> usize {
        hidden * (n_in + 1) + n_out * (hidden + 1)
    }

    pub fn n_params(&self) -> usize {
        Self::n_params_for(self.n_in, self.hidden, self.n_out)
    }

    /// Offset of the output layer in the weight vector.
    #[inline]
    pub fn output_offset(&self) -> usize {
        self.hidden * (self.n_in + 1)
    }

    /// Nguyen-Widrow (`initnw`) for the tansig layer, uniform(-1, 1) for the output layer.
    pub fn nguyen_widrow(n_in: usize, hidden: usize, n_out: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut w = DVector::zeros(Self::n_params_for(n_in, hidden, n_out));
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
        Network { n_in, hidden, n_out, weights: w }
    }

    /// Outputs for one regressor `x` (normalised), written to `y`; `a` receives the hidden
    /// activations (length `S`).
    #[inline]
    pub fn forward_into(&self, w: &DVector<f64>, x: &[f64], a: &mut [f64], y: &mut [f64]) {
        let r = self.n_in;
        let ws = w.as_slice();
        for (i, ai) in a.iter_mut().enumerate() {
            let row = &ws[i * (r + 1)..(i + 1) * (r + 1)];
            let mut n = row[r];
            for (wv, xv) in row[..r].iter().zip(x) {
                n += wv * xv;
            }
            *ai = n.tanh();
        }
        let off = self.output_offset();
        let s = self.hidden;
        for (o, yo) in y.iter_mut().enumerate() {
            let row = &ws[off + o * (s + 1)..off + (o + 1) * (s + 1)];
            let mut v = row[s];
            for (wv, av) in row[..s].iter().zip(a.iter()) {
                v += wv * av;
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
