use crate::model::{normalise, NarxModel};
use crate::regressors::Source;
use crate::tanh::Tanh;
use crate::Signal;

/// A linear state-feedback loop closed around the model: `u = sat(-K y_hat + w)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoop {
    /// Gain `K`, `n_inputs x n_outputs` row-major (V/m, V s/m, V/rad, V s/rad for the pendulum).
    pub gain: Vec<f64>,
    /// Saturation of each input (may be infinite) [V].
    pub max_input: f64,
}

impl NarxModel {
    #[inline(always)]
    fn step_normalised<const PORTABLE: bool>(
        &self,
        k: usize,
        un: &Signal,
        yn: &Signal,
        x: &mut [f64],
        a: &mut [f64],
        out: &mut [f64],
    ) {
        self.lags.fill(k, |i| un.row(i), |i| yn.row(i), x);
        self.network.forward_into_slice_with::<PORTABLE>(self.network.weights.as_slice(), x, a, out);
        if self.increment {
            for (o, last) in out.iter_mut().zip(yn.row(k - 1)) {
                *o += last;
            }
        }
    }

    fn buffers(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        (vec![0.0; self.network.n_in], vec![0.0; self.network.hidden], vec![0.0; self.n_outputs])
    }

    fn physical(&self, yn: &[f64], out: &mut [f64]) {
        for (c, (o, v)) in out.iter_mut().zip(yn).enumerate() {
            *o = self.output_map.reverse(c, *v);
        }
    }

    /// One-step-ahead (series-parallel) predictions of `y[L..]` from measured `u` and `y`.
    pub fn predict(&self, u: &Signal, y: &Signal) -> Signal {
        let l = self.max_lag();
        let t = y.rows();
        let (un, yn) = (normalise(u, &self.input_map), normalise(y, &self.output_map));
        let (mut x, mut a, mut o) = self.buffers();
        let mut out = Signal::zeros(t.saturating_sub(l), self.n_outputs);
        for k in l..t {
            self.step_normalised::<false>(k, &un, &yn, &mut x, &mut a, &mut o);
            self.physical(&o, out.row_mut(k - l));
        }
        out
    }

    /// Free run (parallel): the model's own outputs fed back, driven by `u` (T rows), started
    /// from the first `L` rows of `y_init`. Returns the predictions of `y[L..T]`.
    pub fn simulate(&self, u: &Signal, y_init: &Signal) -> Signal {
        self.simulate_free::<false>(u, y_init, None)
    }

    /// [`simulate`](Self::simulate) with every prediction clamped to `[lo[c], hi[c]]` (physical
    /// units) before it is fed back; NaN becomes `lo`. A run that never leaves the bound is
    /// `simulate` bit for bit. The check that `lo < hi` is the caller's.
    pub fn simulate_bounded(&self, u: &Signal, y_init: &Signal, lo: &[f64], hi: &[f64]) -> Signal {
        self.simulate_free::<false>(u, y_init, Some((lo, hi)))
    }

    /// [`simulate`](Self::simulate) with the hidden layer's `tanh` chosen: with
    /// [`Tanh::Portable`] each rollout of [`simulate_many`](Self::simulate_many) is this bit for bit.
    pub fn simulate_with(&self, tanh: Tanh, u: &Signal, y_init: &Signal) -> Signal {
        match tanh {
            Tanh::Libm => self.simulate_free::<false>(u, y_init, None),
            Tanh::Portable => self.simulate_free::<true>(u, y_init, None),
        }
    }

    fn simulate_free<const PORTABLE: bool>(
        &self,
        u: &Signal,
        y_init: &Signal,
        bound: Option<(&[f64], &[f64])>,
    ) -> Signal {
        let l = self.max_lag();
        let t = u.rows();
        let un = normalise(u, &self.input_map);
        let mut yn = Signal::zeros(t.max(l), self.n_outputs);
        for k in 0..l {
            for c in 0..self.n_outputs {
                yn.row_mut(k)[c] = self.output_map.apply(c, y_init.row(k)[c]);
            }
        }
        let (mut x, mut a, mut o) = self.buffers();
        let mut out = Signal::zeros(t.saturating_sub(l), self.n_outputs);
        for k in l..t {
            self.step_normalised::<PORTABLE>(k, &un, &yn, &mut x, &mut a, &mut o);
            let row = out.row_mut(k - l);
            self.physical(&o, row);
            match bound {
                None => yn.row_mut(k).copy_from_slice(&o),
                Some((lo, hi)) => {
                    // Inside the bound the normalised prediction is fed back as it is (so an
                    // unclamped run is `simulate` bit for bit), a clamped one normalised again.
                    for c in 0..self.n_outputs {
                        let v = row[c];
                        if v >= lo[c] && v <= hi[c] {
                            yn.row_mut(k)[c] = o[c];
                        } else {
                            row[c] = if v > hi[c] { hi[c] } else { lo[c] };
                            yn.row_mut(k)[c] = self.output_map.apply(c, row[c]);
                        }
                    }
                }
            }
        }
        out
    }

    /// k-step-ahead predictions: from every start `s >= L`, measured history before `s`, then
    /// `k` steps of free run; the prediction at `s + k - 1` is kept. Returns the predictions of
    /// `y[L + k - 1 ..]`. `k = 1` is [`predict`](Self::predict).
    pub fn k_step(&self, u: &Signal, y: &Signal, k: usize) -> Signal {
        let l = self.max_lag();
        let t = y.rows();
        let k = k.max(1);
        let (un, yn) = (normalise(u, &self.input_map), normalise(y, &self.output_map));
        let rows = (t + 1).saturating_sub(l + k);
        let mut out = Signal::zeros(rows, self.n_outputs);
        let (mut x, mut a, mut o) = self.buffers();
        let mut scratch = yn.clone();
        for s in l..l + rows {
            // The window s..s+k is overwritten by predictions; restore it from the measurements after.
            for j in s..s + k {
                self.step_normalised::<false>(j, &un, &scratch, &mut x, &mut a, &mut o);
                scratch.row_mut(j).copy_from_slice(&o);
            }
            self.physical(scratch.row(s + k - 1), out.row_mut(s - l));
            for j in s..s + k {
                scratch.row_mut(j).copy_from_slice(yn.row(j));
            }
        }
        out
    }

    /// Closed-loop free run: at each `k >= L` the model predicts `y_hat[k]` from its own past
    /// outputs, then the controller applies `u[k] = sat(-K y_hat[k] + w[k])`. `y_init`, `u_init`
    /// give the first `L` rows. With `teacher` (the measured outputs) the controller and the
    /// feedback see the measurements instead: that is the one-step prediction under the same
    /// voltages. Returns `(y_hat[L..T], u[L..T])`.
    pub fn simulate_closed_loop(
        &self,
        control: &ClosedLoop,
        w: &Signal,
        y_init: &Signal,
        u_init: &Signal,
        teacher: Option<&Signal>,
    ) -> (Signal, Signal) {
        self.closed_loop::<false>(control, w, y_init, u_init, teacher)
    }

    /// [`simulate_closed_loop`](Self::simulate_closed_loop) with the hidden layer's `tanh` chosen:
    /// with [`Tanh::Portable`] (and no teacher) each rollout of
    /// [`simulate_closed_loop_many`](Self::simulate_closed_loop_many) is this bit for bit.
    pub fn simulate_closed_loop_with(
        &self,
        tanh: Tanh,
        control: &ClosedLoop,
        w: &Signal,
        y_init: &Signal,
        u_init: &Signal,
        teacher: Option<&Signal>,
    ) -> (Signal, Signal) {
        match tanh {
            Tanh::Libm => self.closed_loop::<false>(control, w, y_init, u_init, teacher),
            Tanh::Portable => self.closed_loop::<true>(control, w, y_init, u_init, teacher),
        }
    }

    fn closed_loop<const PORTABLE: bool>(
        &self,
        control: &ClosedLoop,
        w: &Signal,
        y_init: &Signal,
        u_init: &Signal,
        teacher: Option<&Signal>,
    ) -> (Signal, Signal) {
        let l = self.max_lag();
        let t = w.rows();
        let (nu, ny) = (self.n_inputs, self.n_outputs);
        let mut un = Signal::zeros(t.max(l), nu);
        let mut yn = Signal::zeros(t.max(l), ny);
        for k in 0..l {
            for c in 0..ny {
                yn.row_mut(k)[c] = self.output_map.apply(c, y_init.row(k)[c]);
            }
            for c in 0..nu {
                un.row_mut(k)[c] = self.input_map.apply(c, u_init.row(k)[c]);
            }
        }
        let (mut x, mut a, mut o) = self.buffers();
        let mut y_out = Signal::zeros(t.saturating_sub(l), ny);
        let mut u_out = Signal::zeros(t.saturating_sub(l), nu);
        let mut y_phys = vec![0.0; ny];
        for k in l..t {
            self.step_normalised::<PORTABLE>(k, &un, &yn, &mut x, &mut a, &mut o);
            self.physical(&o, y_out.row_mut(k - l));
            match teacher {
                Some(measured) => {
                    y_phys.copy_from_slice(measured.row(k));
                    for c in 0..ny {
                        yn.row_mut(k)[c] = self.output_map.apply(c, y_phys[c]);
                    }
                }
                None => {
                    y_phys.copy_from_slice(y_out.row(k - l));
                    yn.row_mut(k).copy_from_slice(&o);
                }
            }
            for i in 0..nu {
                let mut v = w.row(k)[i];
                for c in 0..ny {
                    v -= control.gain[i * ny + c] * y_phys[c];
                }
                let v = v.clamp(-control.max_input, control.max_input);
                u_out.row_mut(k - l)[i] = v;
                un.row_mut(k)[i] = self.input_map.apply(i, v);
            }
        }
        (y_out, u_out)
    }

    /// The one-step map's Jacobian `dy(k)/dx(k)` in physical units at the regressor `x`
    /// (physical, regressor order), `n_outputs x n_regressors` row-major: what a linearisation
    /// around an operating point (upright at rest: `x = 0`) needs.
    pub fn regressor_jacobian(&self, x: &[f64]) -> Vec<f64> {
        let net = &self.network;
        let (r, s, o) = (net.n_in, net.hidden, net.n_out);
        assert_eq!(x.len(), r, "one value per regressor");
        let sources = self.lags.sources(self.n_inputs);
        let gain = |src: &Source| match *src {
            Source::Input { channel, .. } => self.input_map.coefficients(channel).0,
            Source::Output { channel, .. } => self.output_map.coefficients(channel).0,
        };
        let xn: Vec<f64> = x
            .iter()
            .zip(&sources)
            .map(|(v, src)| match *src {
                Source::Input { channel, .. } => self.input_map.apply(channel, *v),
                Source::Output { channel, .. } => self.output_map.apply(channel, *v),
            })
            .collect();
        let w = net.weights.as_slice();
        let (off, width) = (net.output_offset(), net.row_width());
        let d: Vec<f64> = (0..s)
            .map(|h| {
                let row = &w[h * (r + 1)..(h + 1) * (r + 1)];
                let n = row[r] + row[..r].iter().zip(&xn).map(|(a, b)| a * b).sum::<f64>();
                1.0 - n.tanh().powi(2)
            })
            .collect();
        let mut out = vec![0.0; o * r];
        for c in 0..o {
            let base = off + c * width;
            for (m, src) in sources.iter().enumerate() {
                let mut v = if net.linear { w[base + s + 1 + m] } else { 0.0 };
                for h in 0..s {
                    v += w[base + h] * d[h] * w[h * (r + 1) + m];
                }
                if self.increment && *src == (Source::Output { delay: 1, channel: c }) {
                    v += 1.0;
                }
                out[c * r + m] = v * gain(src) / self.output_map.coefficients(c).0;
            }
        }
        out
    }
}
