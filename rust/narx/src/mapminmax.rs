/// MATLAB's `mapminmax`: each channel mapped linearly so its min and max become -1 and 1;
/// a constant channel passes unchanged.
#[derive(Debug, Clone, PartialEq)]
pub struct MapMinMax {
    pub xmin: Vec<f64>,
    pub xmax: Vec<f64>,
}

impl MapMinMax {
    /// Settings from the rows of every signal given (row-major, `cols` channels).
    pub fn fit<'a>(cols: usize, signals: impl IntoIterator<Item = &'a [f64]>) -> Self {
        let mut xmin = vec![f64::INFINITY; cols];
        let mut xmax = vec![f64::NEG_INFINITY; cols];
        for s in signals {
            for row in s.chunks_exact(cols) {
                for c in 0..cols {
                    xmin[c] = xmin[c].min(row[c]);
                    xmax[c] = xmax[c].max(row[c]);
                }
            }
        }
        MapMinMax { xmin, xmax }
    }

    /// `(gain, offset)` of channel `c`: `y = gain * x + offset`.
    #[inline]
    pub fn coefficients(&self, c: usize) -> (f64, f64) {
        let span = self.xmax[c] - self.xmin[c];
        if span > 0.0 && span.is_finite() {
            let g = 2.0 / span;
            (g, -1.0 - g * self.xmin[c])
        } else {
            (1.0, 0.0)
        }
    }

    #[inline]
    pub fn apply(&self, c: usize, x: f64) -> f64 {
        let (g, o) = self.coefficients(c);
        g * x + o
    }

    #[inline]
    pub fn reverse(&self, c: usize, y: f64) -> f64 {
        let (g, o) = self.coefficients(c);
        (y - o) / g
    }

    pub fn len(&self) -> usize {
        self.xmin.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xmin.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_to_minus_one_one_and_back() {
        let m = MapMinMax::fit(2, [[0.0, 5.0, 10.0, 5.0].as_slice(), [5.0, 5.0].as_slice()]);
        assert_eq!(m.apply(0, 0.0), -1.0);
        assert_eq!(m.apply(0, 10.0), 1.0);
        assert_eq!(m.apply(0, 5.0), 0.0);
        assert_eq!(m.apply(1, 5.0), 5.0, "a constant channel passes unchanged");
        assert!((m.reverse(0, m.apply(0, 3.3)) - 3.3).abs() < 1e-15);
    }
}
