/// Tapped delay lines: `y(k) = f(u(k-1..k-input), y_j(k-1..k-output[j]))`.
///
/// Regressor order is the toolbox's, delay-major within each tapped line: all inputs at `k-1`,
/// all at `k-2`, ...; then the fed-back outputs at `k-1` (those with at least one lag), at
/// `k-2`, and so on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Lags {
    /// Delays on every input (the same for all inputs).
    pub input: usize,
    /// Feedback delays per output (0: that output is not fed back).
    pub output: Vec<usize>,
}

impl Lags {
    /// The largest lag `L`: predictions exist for `k >= L`.
    pub fn max_lag(&self) -> usize {
        self.output.iter().copied().max().unwrap_or(0).max(self.input)
    }

    /// Number of regressors for `n_inputs` inputs.
    pub fn n_regressors(&self, n_inputs: usize) -> usize {
        self.input * n_inputs + self.output.iter().sum::<usize>()
    }

    /// [`Lags::n_regressors`], or None where it would overflow (lags read from a file).
    pub fn checked_n_regressors(&self, n_inputs: usize) -> Option<usize> {
        self.output.iter().try_fold(self.input.checked_mul(n_inputs)?, |sum, &lag| sum.checked_add(lag))
    }

    /// Where each regressor comes from, in regressor order.
    pub fn sources(&self, n_inputs: usize) -> Vec<Source> {
        let mut out = Vec::with_capacity(self.n_regressors(n_inputs));
        for delay in 1..=self.input {
            out.extend((0..n_inputs).map(|channel| Source::Input { delay, channel }));
        }
        for delay in 1..=self.output.iter().copied().max().unwrap_or(0) {
            for (channel, &lag) in self.output.iter().enumerate() {
                if lag >= delay {
                    out.push(Source::Output { delay, channel });
                }
            }
        }
        out
    }

    /// Write the regressor for target index `k` from normalised histories: `u_at(i)` and
    /// `y_at(i)` give the rows at sample `i < k`.
    #[inline]
    pub fn fill<'a>(
        &self,
        k: usize,
        u_at: impl Fn(usize) -> &'a [f64],
        y_at: impl Fn(usize) -> &'a [f64],
        out: &mut [f64],
    ) {
        let mut n = 0;
        for d in 1..=self.input {
            for &v in u_at(k - d) {
                out[n] = v;
                n += 1;
            }
        }
        let max_out = self.output.iter().copied().max().unwrap_or(0);
        for d in 1..=max_out {
            let row = y_at(k - d);
            for (j, &lag) in self.output.iter().enumerate() {
                if lag >= d {
                    out[n] = row[j];
                    n += 1;
                }
            }
        }
        debug_assert_eq!(n, out.len());
    }
}

/// A regressor: input or output `channel`, `delay` samples back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Input { delay: usize, channel: usize },
    Output { delay: usize, channel: usize },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toolbox_order_with_per_output_lags() {
        let lags = Lags { input: 2, output: vec![2, 1] };
        assert_eq!(lags.max_lag(), 2);
        assert_eq!(lags.n_regressors(1), 5);
        let u = [[10.0], [11.0], [12.0]];
        let y = [[0.0, 100.0], [1.0, 101.0], [2.0, 102.0]];
        let mut out = [0.0; 5];
        lags.fill(2, |i| &u[i][..], |i| &y[i][..], &mut out);
        // u(k-1), u(k-2), y1(k-1), y2(k-1), y1(k-2)
        assert_eq!(out, [11.0, 10.0, 1.0, 101.0, 0.0]);
        let src = lags.sources(1);
        assert_eq!(src.len(), 5);
        assert_eq!(src[1], Source::Input { delay: 2, channel: 0 });
        assert_eq!(src[4], Source::Output { delay: 2, channel: 0 });
    }
}
