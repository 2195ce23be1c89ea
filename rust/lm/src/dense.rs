use crate::problem::LeastSquaresProblem;
use nalgebra::{DMatrix, DVector};

/// How the Jacobian of a [`ClosureProblem`] is obtained when no Jacobian function is given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FiniteDifference {
    /// Relative step, as MINPACK's lmdif: `h_i = step * |x_i|` (`step` itself where `x_i = 0`),
    /// forward differences. A step relative to each parameter keeps tiny parameters (1e-7 in NIST
    /// Hahn1) resolvable, where `step * max(|x_i|, 1)` would swamp them.
    pub step: f64,
}

impl Default for FiniteDifference {
    fn default() -> Self {
        FiniteDifference { step: f64::EPSILON.sqrt() }
    }
}

type Residuals<'a, E> = Box<dyn FnMut(&DVector<f64>) -> Result<DVector<f64>, E> + 'a>;
type Jacobian<'a, E> = Box<dyn FnMut(&DVector<f64>) -> Result<DMatrix<f64>, E> + 'a>;

/// A least-squares problem from a residual function `r(x)` (and optionally its Jacobian
/// `dr/dx`), for `min ||r(x)||^2`. The errors are the residuals, `N` is their count.
pub struct ClosureProblem<'a, E> {
    n_params: usize,
    n_residuals: usize,
    residuals: Residuals<'a, E>,
    jacobian: Option<Jacobian<'a, E>>,
    fd: FiniteDifference,
}

impl<'a, E> ClosureProblem<'a, E> {
    pub fn new(
        n_params: usize,
        n_residuals: usize,
        residuals: impl FnMut(&DVector<f64>) -> Result<DVector<f64>, E> + 'a,
    ) -> Self {
        ClosureProblem {
            n_params,
            n_residuals,
            residuals: Box::new(residuals),
            jacobian: None,
            fd: FiniteDifference::default(),
        }
    }

    pub fn with_jacobian(mut self, jacobian: impl FnMut(&DVector<f64>) -> Result<DMatrix<f64>, E> + 'a) -> Self {
        self.jacobian = Some(Box::new(jacobian));
        self
    }

    pub fn with_finite_difference(mut self, fd: FiniteDifference) -> Self {
        self.fd = fd;
        self
    }
}

impl<E> LeastSquaresProblem for ClosureProblem<'_, E> {
    type Error = E;

    fn n_params(&self) -> usize {
        self.n_params
    }

    fn n_errors(&self) -> usize {
        self.n_residuals
    }

    fn block(&mut self, x: &DVector<f64>, _b: usize, e: &mut DVector<f64>, j: &mut DMatrix<f64>) -> Result<(), E> {
        let r = (self.residuals)(x)?;
        *j = match &mut self.jacobian {
            Some(jac) => jac(x)?,
            None => {
                let mut out = DMatrix::zeros(r.len(), x.len());
                let mut xh = x.clone();
                for i in 0..x.len() {
                    let h = if x[i] == 0.0 { self.fd.step } else { self.fd.step * x[i].abs() };
                    xh[i] = x[i] + h;
                    let rh = (self.residuals)(&xh)?;
                    xh[i] = x[i];
                    out.set_column(i, &((rh - &r) / h));
                }
                out
            }
        };
        *e = r;
        Ok(())
    }

    fn sse(&mut self, x: &DVector<f64>) -> Result<f64, E> {
        Ok((self.residuals)(x)?.norm_squared())
    }
}
