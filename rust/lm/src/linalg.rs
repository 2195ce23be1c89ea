//! Dense kernels for the damped step: a blocked Cholesky whose trailing updates run through
//! nalgebra's matrix products (matrixmultiply), several times faster than the unblocked
//! factorisation for the 1,000-plus parameters of a large network.

use nalgebra::{DMatrix, DVector};

const BLOCK: usize = 96;

/// `jj += J' J` on the lower triangle (and the diagonal blocks' upper parts) only: about half the
/// multiply-adds of a full `gemm_tr`, block column by block column through matrix products.
/// Finish with [`mirror_lower`] before reading the upper triangle.
pub fn add_gram_lower(jj: &mut DMatrix<f64>, j: &DMatrix<f64>) {
    let p = j.ncols();
    assert_eq!((jj.nrows(), jj.ncols()), (p, p), "J'J must be P x P for J with P columns");
    let mut k = 0;
    while k < p {
        let kb = BLOCK.min(p - k);
        jj.view_mut((k, k), (p - k, kb)).gemm_tr(1.0, &j.columns(k, p - k), &j.columns(k, kb), 1.0);
        k += kb;
    }
}

/// [`add_gram_lower`] for a Jacobian stored row by row (`rows x P`, row-major: each row of `J`
/// contiguous, as a problem that computes one error's derivatives at a time writes it), without
/// copying it into a column-major matrix first.
pub fn add_gram_lower_rows(jj: &mut DMatrix<f64>, j: &[f64], p: usize) {
    assert_eq!((jj.nrows(), jj.ncols()), (p, p), "J'J must be P x P");
    assert!(p > 0 && j.len().is_multiple_of(p), "J must be rows x P");
    let rows = j.len() / p;
    if rows == 0 {
        return;
    }
    let c = jj.as_mut_slice();
    let mut k = 0;
    while k < p {
        let kb = BLOCK.min(p - k);
        // C[k.., k..k+kb] += A B with A = J[:, k..]' ((p - k) x rows) and B = J[:, k..k+kb].
        // Safety: every pointer and stride stays inside `j` (rows x p) and `c` (p x p).
        unsafe {
            matrixmultiply::dgemm(
                p - k,
                rows,
                kb,
                1.0,
                j.as_ptr().add(k),
                1,
                p as isize,
                j.as_ptr().add(k),
                p as isize,
                1,
                1.0,
                c.as_mut_ptr().add(k + k * p),
                1,
                p as isize,
            );
        }
        k += kb;
    }
}

/// Copy the strict lower triangle onto the upper one.
pub fn mirror_lower(a: &mut DMatrix<f64>) {
    let n = a.nrows();
    for c in 0..n {
        for r in c + 1..n {
            a[(c, r)] = a[(r, c)];
        }
    }
}

/// Factor the symmetric positive definite `a` in place: on success its lower triangle holds `L`
/// with `a = L L'` (the strict upper triangle is left as it was). Returns `false` if a pivot is
/// not positive and finite (the matrix is not numerically positive definite).
pub fn cholesky_in_place(a: &mut DMatrix<f64>) -> bool {
    let n = a.nrows();
    assert_eq!(n, a.ncols(), "cholesky needs a square matrix");
    let mut k = 0;
    while k < n {
        let kb = BLOCK.min(n - k);
        // Diagonal block: unblocked, left-looking within the block.
        for j in k..k + kb {
            let mut d = a[(j, j)];
            for p in k..j {
                d -= a[(j, p)] * a[(j, p)];
            }
            if !(d > 0.0 && d.is_finite()) {
                return false;
            }
            let d = d.sqrt();
            a[(j, j)] = d;
            for i in j + 1..k + kb {
                let mut s = a[(i, j)];
                for p in k..j {
                    s -= a[(i, p)] * a[(j, p)];
                }
                a[(i, j)] = s / d;
            }
        }
        let rest = n - k - kb;
        if rest > 0 {
            // Panel: L21 = A21 L11^-T, by forward substitution on each row.
            let l11 = a.view((k, k), (kb, kb)).lower_triangle();
            let a21t = a.view((k + kb, k), (rest, kb)).transpose();
            let l21t = l11.solve_lower_triangular(&a21t).expect("positive diagonal");
            let l21 = l21t.transpose();
            a.view_mut((k + kb, k), (rest, kb)).copy_from(&l21);
            // Trailing update of the lower part, A22 -= L21 L21', one column panel at a time so
            // only (about) the lower triangle is computed.
            let mut c = 0;
            while c < rest {
                let cb = BLOCK.min(rest - c);
                let rows = rest - c;
                let lower = l21.rows(c, rows);
                let panel = l21.rows(c, cb);
                let mut target = a.view_mut((k + kb + c, k + kb + c), (rows, cb));
                target.gemm(-1.0, &lower, &panel.transpose(), 1.0);
                c += cb;
            }
        }
        k += kb;
    }
    true
}

/// Solve `L L' x = b` for the factor left in the lower triangle of `l` by [`cholesky_in_place`].
pub fn cholesky_solve(l: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
    let n = l.nrows();
    let mut y = b.clone();
    for i in 0..n {
        let mut s = y[i];
        for p in 0..i {
            s -= l[(i, p)] * y[p];
        }
        y[i] = s / l[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = y[i];
        for p in i + 1..n {
            s -= l[(p, i)] * y[p];
        }
        y[i] = s / l[(i, i)];
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd(n: usize) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n + 3, n, |i, j| (((i * 31 + j * 17) % 23) as f64 - 11.0) / 7.0);
        a.transpose() * &a + DMatrix::identity(n, n) * 0.1
    }

    #[test]
    fn blocked_cholesky_matches_nalgebra_across_block_edges() {
        for n in [1, 5, 95, 96, 97, 250] {
            let a = spd(n);
            let mut f = a.clone();
            assert!(cholesky_in_place(&mut f));
            let l = f.lower_triangle();
            let reference = a.clone().cholesky().unwrap().l();
            assert!((&l - &reference).amax() < 1e-9 * reference.amax(), "n = {n}");
            let b = DVector::from_fn(n, |i, _| i as f64 - 2.0);
            let x = cholesky_solve(&f, &b);
            assert!((&a * &x - &b).amax() < 1e-8 * b.amax().max(1.0), "n = {n}");
        }
    }

    #[test]
    fn not_positive_definite_is_reported() {
        let mut a = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(!cholesky_in_place(&mut a));
        let mut nan = DMatrix::from_element(3, 3, f64::NAN);
        assert!(!cholesky_in_place(&mut nan));
    }
}

#[cfg(test)]
mod gram_tests {
    use super::*;

    #[test]
    fn lower_gram_equals_the_full_product() {
        for p in [1, 5, 96, 97, 250] {
            let j = DMatrix::from_fn(300, p, |r, c| ((r * 31 + c * 17) % 23) as f64 / 7.0 - 1.3);
            let mut jj = DMatrix::from_element(p, p, 0.5);
            add_gram_lower(&mut jj, &j);
            mirror_lower(&mut jj);
            let full = j.transpose() * &j + DMatrix::from_element(p, p, 0.5);
            assert!((&jj - &full).amax() <= 1e-9 * full.amax(), "P = {p}");
            let rows: Vec<f64> = (0..300).flat_map(|r| (0..p).map(move |c| (r, c))).map(|(r, c)| j[(r, c)]).collect();
            let mut jj2 = DMatrix::from_element(p, p, 0.5);
            add_gram_lower_rows(&mut jj2, &rows, p);
            mirror_lower(&mut jj2);
            assert!((&jj2 - &full).amax() <= 1e-9 * full.amax(), "rows, P = {p}");
        }
    }
}
