use nalgebra::{DMatrix, DVector};

/// A least-squares problem: errors `e(x)` (length [`n_errors`](Self::n_errors)) and their
/// Jacobian `J = de/dx`, delivered in blocks of rows so memory stays bounded.
///
/// The sign convention is trainlm's: `e = target - output`, and `J` is the Jacobian of `e`
/// (for a plain residual function `r(x)`, `e = r`).
pub trait LeastSquaresProblem {
    /// What a failed evaluation reports (a Python exception, say); training stops and returns it.
    type Error;

    fn n_params(&self) -> usize;

    /// `N`: the number of error elements (samples x outputs); `perf = e'e / N`.
    fn n_errors(&self) -> usize;

    /// Number of row blocks of the errors and Jacobian.
    fn n_blocks(&self) -> usize {
        1
    }

    /// Errors and Jacobian rows of block `b` at `x`; `e` and `j` are resized by the callee.
    fn block(
        &mut self,
        x: &DVector<f64>,
        b: usize,
        e: &mut DVector<f64>,
        j: &mut DMatrix<f64>,
    ) -> Result<(), Self::Error>;

    /// Training sum of squared errors at `x`. Non-finite values make a step be rejected.
    fn sse(&mut self, x: &DVector<f64>) -> Result<f64, Self::Error>;

    /// `J'J` into `jj` (P x P, both triangles), `J'e` into `je`, and return `e'e`. The default
    /// accumulates block by block; override to exploit structure.
    fn normal_equations(
        &mut self,
        x: &DVector<f64>,
        jj: &mut DMatrix<f64>,
        je: &mut DVector<f64>,
    ) -> Result<f64, Self::Error> {
        let p = self.n_params();
        jj.fill(0.0);
        je.fill(0.0);
        let mut sse = 0.0;
        let mut e = DVector::zeros(0);
        let mut j = DMatrix::zeros(0, p);
        for b in 0..self.n_blocks() {
            self.block(x, b, &mut e, &mut j)?;
            crate::linalg::add_gram_lower(jj, &j);
            je.gemv_tr(1.0, &j, &e, 1.0);
            sse += e.norm_squared();
        }
        crate::linalg::mirror_lower(jj);
        Ok(sse)
    }

    /// Validation MSE at `x`, if the problem has a validation set.
    fn validation_mse(&mut self, _x: &DVector<f64>) -> Result<Option<f64>, Self::Error> {
        Ok(None)
    }

    /// Test MSE at `x`, if the problem has a test set (recorded, never used to decide anything).
    fn test_mse(&mut self, _x: &DVector<f64>) -> Result<Option<f64>, Self::Error> {
        Ok(None)
    }
}
