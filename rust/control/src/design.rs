use nalgebra::{Matrix4, RowVector4, SMatrix, Vector4};
use num_complex::Complex64;
use std::fmt;

type Matrix8 = SMatrix<f64, 8, 8>;

/// Why a gain could not be designed.
#[derive(Debug, Clone, PartialEq)]
pub enum ControlError {
    /// The pole list is not 4 finite values closed under complex conjugation.
    InvalidPoles(String),
    /// The pair `(A, B)` is not (numerically) controllable.
    Uncontrollable { condition: f64 },
    /// LQR weights (`field` `Q` or `R`) are not symmetric positive (semi-)definite.
    InvalidWeights { field: &'static str, why: String },
    /// The Riccati iteration did not converge.
    NoConvergence(String),
}

impl fmt::Display for ControlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ControlError::InvalidPoles(why) => write!(f, "invalid poles: {why}"),
            ControlError::Uncontrollable { condition } => {
                write!(f, "the plant is not controllable (controllability matrix condition number {condition:e})")
            }
            ControlError::InvalidWeights { why, .. } => write!(f, "invalid LQR weights: {why}"),
            ControlError::NoConvergence(why) => write!(f, "LQR did not converge: {why}"),
        }
    }
}

impl std::error::Error for ControlError {}

impl ControlError {
    /// The argument the error is about (`params` for a plant that cannot be controlled).
    pub fn field(&self) -> &'static str {
        match self {
            ControlError::InvalidPoles(_) => "poles",
            ControlError::Uncontrollable { .. } => "params",
            ControlError::InvalidWeights { field, .. } => field,
            ControlError::NoConvergence(_) => "Q",
        }
    }
}

/// `[B, AB, A^2 B, A^3 B]`.
pub fn controllability_matrix(a: &Matrix4<f64>, b: &Vector4<f64>) -> Matrix4<f64> {
    let mut c = Matrix4::zeros();
    let mut col = *b;
    for j in 0..4 {
        c.set_column(j, &col);
        col = a * col;
    }
    c
}

/// Gain `K` placing the eigenvalues of `A - B K` at `poles` (Ackermann's formula,
/// `K = e4' C^-1 phi(A)`, with `phi` the desired characteristic polynomial).
pub fn place_poles(a: &Matrix4<f64>, b: &Vector4<f64>, poles: &[Complex64]) -> Result<RowVector4<f64>, ControlError> {
    let coeffs = real_polynomial(poles)?;
    let c = controllability_matrix(a, b);
    let svd = c.svd(false, false);
    let condition = svd.singular_values.max() / svd.singular_values.min();
    if !condition.is_finite() || condition > 1e14 {
        return Err(ControlError::Uncontrollable { condition });
    }
    // phi(A) = A^4 + c3 A^3 + c2 A^2 + c1 A + c0 I, by Horner.
    let mut phi = Matrix4::identity();
    for &ci in coeffs.iter().rev().skip(1) {
        phi = phi * a + Matrix4::identity() * ci;
    }
    let c_inv = c.try_inverse().ok_or(ControlError::Uncontrollable { condition })?;
    let last_row = c_inv.row(3).into_owned();
    Ok(last_row * phi)
}

/// Coefficients `[c0, c1, c2, c3, 1]` of `prod (s - p_i)`, which must be real.
fn real_polynomial(poles: &[Complex64]) -> Result<[f64; 5], ControlError> {
    if poles.len() != 4 {
        return Err(ControlError::InvalidPoles(format!("expected 4 poles (one per state), got {}", poles.len())));
    }
    if let Some(p) = poles.iter().find(|p| !p.re.is_finite() || !p.im.is_finite()) {
        return Err(ControlError::InvalidPoles(format!("pole {p} is not finite")));
    }
    for p in poles {
        if p.im != 0.0 {
            let has_conjugate = poles.iter().any(|q| (q - p.conj()).norm() <= 1e-9 * (1.0 + p.norm()));
            if !has_conjugate {
                return Err(ControlError::InvalidPoles(format!(
                    "complex pole {p} has no conjugate partner; complex poles must come in pairs"
                )));
            }
        }
    }
    let mut poly = vec![Complex64::new(1.0, 0.0)]; // highest power first
    for p in poles {
        let mut next = vec![Complex64::new(0.0, 0.0); poly.len() + 1];
        for (i, c) in poly.iter().enumerate() {
            next[i] += c;
            next[i + 1] -= c * p;
        }
        poly = next;
    }
    let mut out = [0.0; 5];
    for (i, c) in poly.iter().rev().enumerate() {
        out[i] = c.re;
    }
    Ok(out)
}

/// Continuous-time LQR gain minimising `integral(s' Q s + R V^2) dt` for `ds/dt = A s + B V`:
/// `K = R^-1 B' P` with `P` the stabilising solution of the algebraic Riccati equation, found by
/// the matrix sign function of the Hamiltonian and polished by Newton-Kleinman steps.
pub fn lqr(a: &Matrix4<f64>, b: &Vector4<f64>, q: &Matrix4<f64>, r: f64) -> Result<RowVector4<f64>, ControlError> {
    if !(r.is_finite() && r > 0.0) {
        return Err(ControlError::InvalidWeights {
            field: "R",
            why: format!("R must be positive and finite, got {r}"),
        });
    }
    if q.iter().any(|v| !v.is_finite()) || (q - q.transpose()).abs().max() > 1e-12 * q.abs().max().max(1.0) {
        return Err(ControlError::InvalidWeights { field: "Q", why: "Q must be finite and symmetric".into() });
    }
    if q.symmetric_eigenvalues().min() < -1e-12 * q.abs().max().max(1.0) {
        return Err(ControlError::InvalidWeights { field: "Q", why: "Q must be positive semi-definite".into() });
    }
    let c = controllability_matrix(a, b);
    let sv = c.svd(false, false).singular_values;
    let condition = sv.max() / sv.min();
    if !condition.is_finite() || condition > 1e14 {
        return Err(ControlError::Uncontrollable { condition });
    }

    let s = b * b.transpose() / r; // B R^-1 B'
    let mut h = Matrix8::zeros();
    h.fixed_view_mut::<4, 4>(0, 0).copy_from(a);
    h.fixed_view_mut::<4, 4>(0, 4).copy_from(&(-s));
    h.fixed_view_mut::<4, 4>(4, 0).copy_from(&(-q));
    h.fixed_view_mut::<4, 4>(4, 4).copy_from(&(-a.transpose()));

    let mut z = h;
    let mut converged = false;
    for _ in 0..100 {
        let inv = z.try_inverse().ok_or_else(|| {
            ControlError::NoConvergence("the Hamiltonian has eigenvalues on the imaginary axis".into())
        })?;
        let det = z.determinant().abs();
        let scale = if det.is_finite() && det > 0.0 { det.powf(-1.0 / 8.0) } else { 1.0 };
        let next = (z * scale + inv / scale) * 0.5;
        let change = (next - z).norm() / next.norm();
        z = next;
        if change < 1e-13 {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(ControlError::NoConvergence("matrix sign iteration did not settle in 100 steps".into()));
    }
    // The stable invariant subspace [I; P] satisfies (W + I) [I; P] = 0.
    let mut lhs = SMatrix::<f64, 8, 4>::zeros();
    lhs.fixed_view_mut::<4, 4>(0, 0).copy_from(&z.fixed_view::<4, 4>(0, 4));
    lhs.fixed_view_mut::<4, 4>(4, 0).copy_from(&(z.fixed_view::<4, 4>(4, 4) + Matrix4::identity()));
    let mut rhs = SMatrix::<f64, 8, 4>::zeros();
    rhs.fixed_view_mut::<4, 4>(0, 0).copy_from(&(-(z.fixed_view::<4, 4>(0, 0) + Matrix4::identity())));
    rhs.fixed_view_mut::<4, 4>(4, 0).copy_from(&(-z.fixed_view::<4, 4>(4, 0)));
    let p = lhs.svd(true, true).solve(&rhs, 1e-14).map_err(|e| ControlError::NoConvergence(e.to_string()))?;
    let mut p = (p + p.transpose()) * 0.5;

    // Newton-Kleinman polish: solve (A - S P)' X + X (A - S P) + Q + P S P = 0.
    for _ in 0..3 {
        let acl = a - s * p;
        let rhs = -(q + p * s * p);
        match solve_lyapunov(&acl, &rhs) {
            Some(next) => p = (next + next.transpose()) * 0.5,
            None => break,
        }
    }
    let k = (b.transpose() * p) / r;
    Ok(k)
}

/// Solve `A' X + X A = C` by vectorisation (16x16, fine for four states).
fn solve_lyapunov(a: &Matrix4<f64>, c: &Matrix4<f64>) -> Option<Matrix4<f64>> {
    let mut m = SMatrix::<f64, 16, 16>::zeros();
    // vec(A' X + X A) = (I kron A' + A' kron I) vec(X), column-major vec.
    for i in 0..4 {
        for j in 0..4 {
            let row = i + 4 * j; // entry (i, j)
            for k in 0..4 {
                m[(row, k + 4 * j)] += a[(k, i)]; // (A' X)_{ij} = sum_k A_{ki} X_{kj}
                m[(row, i + 4 * k)] += a[(k, j)]; // (X A)_{ij} = sum_k X_{ik} A_{kj}
            }
        }
    }
    let rhs = SMatrix::<f64, 16, 1>::from_column_slice(c.as_slice());
    let x = m.lu().solve(&rhs)?;
    Some(Matrix4::from_column_slice(x.as_slice()))
}
