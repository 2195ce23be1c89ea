//! One step of a surrogate's network and its scalings, rearranged once when the surrogate is
//! built so that the step does no work that does not change from step to step.

use crate::surrogate::STATE;
use servo_narx::{tanh, MapMinMax, NarxModel, Source};

/// A regressor read from the held voltage rather than from the episode state.
const HELD: usize = usize::MAX;

/// Hidden neurons summed together: their sums stay in registers over the regressors.
const BLOCK: usize = 4;

/// The network of a 4-output NARX model laid out for one step, and its mapminmax scalings as
/// `(gain, offset)` pairs.
///
/// Every value is the same sum in the same order as `Network::forward_into_slice_with` (each
/// neuron's bias, then its weighted regressors in order; each output's bias, its weighted hidden
/// activations, then its linear terms), and `MapMinMax::apply`/`reverse` with coefficients
/// computed by the same formula, so a step is bit for bit the model's: only the loops run the
/// other way round (every neuron at once per regressor, every output at once per activation),
/// which lets them use vector registers, and the per-step divisions of the scalings' gains are
/// gone.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Layers {
    /// Per regressor, where it comes from: an index into the episode state, or [`HELD`].
    gather: Vec<usize>,
    hidden: usize,
    /// The hidden biases, [`BLOCK`] neurons at a time (the last block padded with zeros).
    hidden_bias: Vec<[f64; BLOCK]>,
    /// The hidden weights, per block of neurons: per regressor, its weight into each neuron.
    hidden_weights: Vec<[f64; BLOCK]>,
    output_bias: [f64; STATE],
    /// Per hidden neuron, its weight into each output.
    output_weights: Vec<[f64; STATE]>,
    /// Per regressor, its linear weight into each output (empty without a linear term).
    linear_weights: Vec<[f64; STATE]>,
    /// The voltage's scaling, `u_normalised = gain u + offset` (u in V).
    input_scale: (f64, f64),
    /// Each output's scaling (its physical unit to the network's).
    output_scale: [(f64, f64); STATE],
}

impl Layers {
    /// `model` must be validated and have one input and [`STATE`] outputs; `sources` are its
    /// regressors' (`Lags::sources`), read from an episode state of `output_depth` rows of
    /// normalised outputs after the observed state, then the past voltages.
    pub(crate) fn new(model: &NarxModel, sources: &[Source], output_depth: usize) -> Self {
        let net = &model.network;
        let (r, s) = (net.n_in, net.hidden);
        let w = net.weights.as_slice();
        let lines = STATE;
        let volts = STATE + STATE * output_depth;
        let gather = sources
            .iter()
            .map(|src| match *src {
                Source::Input { delay: 1, .. } => HELD,
                Source::Input { delay, .. } => volts + delay - 2,
                Source::Output { delay, channel } => lines + (delay - 1) * STATE + channel,
            })
            .collect();
        // Hidden row i: r weights, then the bias.
        let hidden_at = |i: usize, j: usize| if i < s { w[i * (r + 1) + j] } else { 0.0 };
        let blocks = s.div_ceil(BLOCK);
        let hidden_bias = (0..blocks).map(|b| std::array::from_fn(|l| hidden_at(b * BLOCK + l, r))).collect();
        let hidden_weights = (0..blocks)
            .flat_map(|b| (0..r).map(move |j| std::array::from_fn(|l| hidden_at(b * BLOCK + l, j))))
            .collect();
        // Output row o: s hidden weights, the bias, then r linear weights (if linear).
        let (off, width) = (net.output_offset(), net.row_width());
        let row = |o: usize| &w[off + o * width..off + (o + 1) * width];
        let output_bias = std::array::from_fn(|o| row(o)[s]);
        let output_weights = (0..s).map(|j| std::array::from_fn(|o| row(o)[j])).collect();
        let linear_weights =
            if net.linear { (0..r).map(|j| std::array::from_fn(|o| row(o)[s + 1 + j])).collect() } else { Vec::new() };
        let scale = |map: &MapMinMax, c: usize| map.coefficients(c);
        Layers {
            gather,
            hidden: s,
            hidden_bias,
            hidden_weights,
            output_bias,
            output_weights,
            linear_weights,
            input_scale: scale(&model.input_map, 0),
            output_scale: std::array::from_fn(|c| scale(&model.output_map, c)),
        }
    }

    /// A voltage [V] in the network's units (`MapMinMax::apply` of the input).
    #[inline]
    pub(crate) fn normalise_voltage(&self, v: f64) -> f64 {
        let (g, o) = self.input_scale;
        g * v + o
    }

    /// Output `c` back in its physical unit (`MapMinMax::reverse`).
    #[inline]
    pub(crate) fn physical(&self, c: usize, y: f64) -> f64 {
        let (g, o) = self.output_scale[c];
        (y - o) / g
    }

    /// The regressors for the step from `state` with `voltage` [V] held, into `x`.
    #[inline]
    pub(crate) fn regressors(&self, state: &[f64], voltage: f64, x: &mut [f64]) {
        let held = self.normalise_voltage(voltage);
        for (x, &at) in x.iter_mut().zip(&self.gather) {
            *x = if at == HELD { held } else { state[at] };
        }
    }

    /// Hidden activations [`Self::forward`] needs room for (`hidden` rounded up to a block).
    pub(crate) fn activations_len(&self) -> usize {
        self.hidden_bias.len() * BLOCK
    }

    /// The network's normalised outputs for regressors `x`; `a` holds the hidden activations
    /// ([`Self::activations_len`] values, the first `hidden` of them used). `portable`: `servo_narx::tanh::tanh` (the vector env's bits), else
    /// `libm`'s.
    #[inline(always)]
    pub(crate) fn forward(&self, x: &[f64], a: &mut [f64], portable: bool) -> [f64; STATE] {
        let mut y = self.output_bias;
        if self.hidden > 0 {
            let r = x.len();
            for ((sums, bias), weights) in
                a.chunks_exact_mut(BLOCK).zip(&self.hidden_bias).zip(self.hidden_weights.chunks_exact(r))
            {
                let mut n = *bias;
                for (w, &xj) in weights.iter().zip(x) {
                    for l in 0..BLOCK {
                        n[l] += w[l] * xj;
                    }
                }
                sums.copy_from_slice(&n);
            }
            let a = &mut a[..self.hidden];
            if portable {
                activate_portable(a);
            } else {
                for n in a.iter_mut() {
                    *n = n.tanh();
                }
            }
            for (w, &aj) in self.output_weights.iter().zip(a.iter()) {
                for o in 0..STATE {
                    y[o] += w[o] * aj;
                }
            }
        }
        for (w, &xj) in self.linear_weights.iter().zip(x) {
            for o in 0..STATE {
                y[o] += w[o] * xj;
            }
        }
        y
    }
}

/// The portable `tanh` of every value, four at a time: [`tanh::tanh_in_place`] is [`tanh::tanh`]
/// value for value, bit for bit, and evaluates its exponential branch only when a group needs it.
#[inline(always)]
fn activate_portable(a: &mut [f64]) {
    let mut fours = a.chunks_exact_mut(4);
    for c in &mut fours {
        let v: &mut [f64; 4] = c.try_into().expect("chunks of 4");
        tanh::tanh_in_place(std::slice::from_mut(v));
    }
    for n in fours.into_remainder() {
        *n = tanh::tanh(*n);
    }
}

/// [`Layers::forward`] compiled for the widest instruction set the CPU has
/// ([`servo_simd::dispatch`]): the same operations in the same order (no fused multiply-adds),
/// so the same bits, with the neuron blocks in one vector register instead of two.
pub(crate) struct Forward<'a> {
    pub(crate) layers: &'a Layers,
    pub(crate) x: &'a [f64],
    pub(crate) a: &'a mut [f64],
    pub(crate) portable: bool,
}

impl servo_simd::Kernel for Forward<'_> {
    type Output = [f64; STATE];

    #[inline(always)]
    fn run<L: servo_simd::Lanes>(self) -> [f64; STATE] {
        self.layers.forward(self.x, self.a, self.portable)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use servo_narx::{Lags, Network};

    fn model(lags: Lags, hidden: usize, linear: bool, scale: f64) -> NarxModel {
        let r = lags.n_regressors(1);
        let n = Network::n_params_for(r, hidden, STATE, linear);
        let mut seed = 99u64;
        let weights = nalgebra::DVector::from_fn(n, |_, _| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * scale
        });
        NarxModel {
            lags,
            n_inputs: 1,
            n_outputs: STATE,
            input_map: MapMinMax { xmin: vec![-24.0], xmax: vec![24.0] },
            output_map: MapMinMax { xmin: vec![-0.1, -0.15, -0.2, -1.2], xmax: vec![0.09, 0.13, 0.21, 1.23] },
            network: Network { n_in: r, hidden, n_out: STATE, linear, weights },
            increment: false,
        }
    }

    #[test]
    fn a_step_is_the_networks_forward_pass_bit_for_bit() {
        // Hidden sizes off and on the block width, with and without the linear term; weights
        // large enough that neurons sit on both sides of the portable tanh's branch point.
        for (lags, hidden, linear) in [
            (Lags { input: 1, output: vec![1; 4] }, 10, true),
            (Lags { input: 1, output: vec![1; 4] }, 0, true),
            (Lags { input: 2, output: vec![2; 4] }, 6, false),
            (Lags { input: 3, output: vec![2, 1, 2, 0] }, 5, true),
            (Lags { input: 1, output: vec![1; 4] }, 1, false),
            (Lags { input: 2, output: vec![1; 4] }, 8, true),
        ] {
            let m = model(lags, hidden, linear, 3.0);
            let sources = m.lags.sources(1);
            let depth = m.lags.output.iter().copied().max().unwrap();
            let layers = Layers::new(&m, &sources, depth);
            let net = &m.network;
            let (mut a, mut a_ref) = (vec![0.0; layers.activations_len()], vec![0.0; hidden]);
            let mut seed = 7u64;
            for k in 0..2000 {
                let x: Vec<f64> = (0..net.n_in)
                    .map(|_| {
                        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                        ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2.5
                    })
                    .collect();
                let w = net.weights.as_slice();
                let mut want = [0.0; STATE];
                net.forward_into_slice_with::<false>(w, &x, &mut a_ref, &mut want);
                assert_eq!(layers.forward(&x, &mut a, false), want, "libm, hidden {hidden}, sample {k}");
                net.forward_into_slice_with::<true>(w, &x, &mut a_ref, &mut want);
                assert_eq!(layers.forward(&x, &mut a, true), want, "portable, hidden {hidden}, sample {k}");
                // Compiled for every instruction set this CPU has: the same bits.
                for simd in [servo_simd::Simd::Baseline, servo_simd::Simd::Avx2, servo_simd::Simd::Avx512] {
                    let got = servo_simd::dispatch(simd, Forward { layers: &layers, x: &x, a: &mut a, portable: true });
                    assert_eq!(got, want, "portable, {simd:?}, hidden {hidden}, sample {k}");
                }
            }
            for c in 0..STATE {
                let v = 0.37 * c as f64 - 0.2;
                assert_eq!(layers.physical(c, v), m.output_map.reverse(c, v));
            }
            assert_eq!(layers.normalise_voltage(3.7), m.input_map.apply(0, 3.7));
        }
    }
}
