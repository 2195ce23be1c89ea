use nalgebra::{Matrix4, Vector4};
use num_complex::Complex64;
use servo_control::{linearize, lqr, place_poles, ControlError, DEFAULT_POLES};
use servo_plant::{preset, Plant, PRESETS};

fn plant(name: &str) -> Plant {
    Plant::new(preset(name).unwrap().params).unwrap()
}

#[test]
fn linearisation_matches_model_md() {
    let (a, b) = linearize(&plant("paper"));
    let close = |got: f64, want: f64, tol: f64| assert!((got - want).abs() < tol, "got {got}, want {want}");
    close(a[(1, 1)], -21.021, 1e-3);
    close(a[(1, 2)], -0.00823, 1e-5);
    close(b[1], 0.12532, 1e-5);
    close(a[(3, 1)], 63.700, 1e-3);
    close(a[(3, 2)], 29.752, 1e-3);
    close(b[3], -0.37975, 1e-5);
    let mut eig: Vec<f64> = a.complex_eigenvalues().iter().map(|e| e.re).collect();
    eig.sort_by(f64::total_cmp);
    for (got, want) in eig.iter().zip([-21.022, -5.451, 0.0, 5.453]) {
        close(*got, want, 2e-3);
    }
}

#[test]
fn linearisation_matches_finite_differences() {
    for p in PRESETS {
        let plant = Plant::new(p.params).unwrap();
        let (a, b) = linearize(&plant);
        let h = 1e-6;
        for j in 0..4 {
            let mut plus = [0.0; 4];
            let mut minus = [0.0; 4];
            plus[j] = h;
            minus[j] = -h;
            let (dp, dm) = (plant.derivative(&plus, 0.0), plant.derivative(&minus, 0.0));
            for i in 0..4 {
                let fd = (dp[i] - dm[i]) / (2.0 * h);
                assert!(
                    (fd - a[(i, j)]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "{}: A[{i},{j}] {} vs fd {fd}",
                    p.name,
                    a[(i, j)]
                );
            }
        }
        let (dp, dm) = (plant.derivative(&[0.0; 4], h), plant.derivative(&[0.0; 4], -h));
        for i in 0..4 {
            let fd = (dp[i] - dm[i]) / (2.0 * h);
            assert!((fd - b[i]).abs() < 1e-6 * (1.0 + fd.abs()), "{}: B[{i}] {} vs fd {fd}", p.name, b[i]);
        }
    }
}

#[test]
fn pole_placement_reproduces_the_check_vectors() {
    let (a, b) = linearize(&plant("paper"));
    let k = place_poles(&a, &b, &DEFAULT_POLES).unwrap();
    for (got, want) in k.iter().zip([-103.08, -249.34, -407.29, -74.33]) {
        assert!((got - want).abs() < 0.01, "K = {k}");
    }
    let (a, b) = linearize(&plant("quanser-ip02"));
    let k = place_poles(&a, &b, &DEFAULT_POLES).unwrap();
    for (got, want) in k.iter().zip([-7.47, -12.92, -30.12, -6.00]) {
        assert!((got - want).abs() < 0.01, "K = {k}");
    }
}

#[test]
fn placed_poles_are_the_closed_loop_eigenvalues() {
    let (a, b) = linearize(&plant("paper"));
    let poles =
        [Complex64::new(-3.0, 1.0), Complex64::new(-3.0, -1.0), Complex64::new(-4.0, 0.0), Complex64::new(-10.0, 0.0)];
    let k = place_poles(&a, &b, &poles).unwrap();
    let eig = (a - b * k).complex_eigenvalues();
    for p in poles {
        let nearest = eig.iter().map(|e| (e - p).norm()).fold(f64::INFINITY, f64::min);
        assert!(nearest < 1e-6, "pole {p} missing from {eig}");
    }
}

#[test]
fn bad_pole_lists_are_rejected() {
    let (a, b) = linearize(&plant("paper"));
    let lone =
        [Complex64::new(-1.0, 1.0), Complex64::new(-2.0, 0.0), Complex64::new(-3.0, 0.0), Complex64::new(-4.0, 0.0)];
    assert!(matches!(place_poles(&a, &b, &lone), Err(ControlError::InvalidPoles(_))));
    assert!(matches!(place_poles(&a, &b, &DEFAULT_POLES[..3]), Err(ControlError::InvalidPoles(_))));
    let nan = [
        Complex64::new(f64::NAN, 0.0),
        Complex64::new(-2.0, 0.0),
        Complex64::new(-3.0, 0.0),
        Complex64::new(-4.0, 0.0),
    ];
    assert!(matches!(place_poles(&a, &b, &nan), Err(ControlError::InvalidPoles(_))));
    let b0 = Vector4::zeros();
    assert!(matches!(place_poles(&a, &b0, &DEFAULT_POLES), Err(ControlError::Uncontrollable { .. })));
}

#[test]
fn lqr_solves_the_riccati_equation_and_stabilises() {
    for p in PRESETS {
        let (a, b) = linearize(&Plant::new(p.params).unwrap());
        let q = Matrix4::from_diagonal(&Vector4::new(100.0, 1.0, 100.0, 1.0));
        let r = 0.01;
        let k = lqr(&a, &b, &q, r).unwrap();
        let eig = (a - b * k).complex_eigenvalues();
        assert!(eig.iter().all(|e| e.re < 0.0), "{}: closed loop {eig}", p.name);
        // Optimality: K = R^-1 B' P where P solves A'P + PA - P B R^-1 B' P + Q = 0. Recover P from
        // the closed loop's Lyapunov equation and check the Riccati residual and the gain.
        let acl = a - b * k;
        let c = -(q + k.transpose() * k * r);
        let p_mat = solve_lyapunov_dense(&acl, &c);
        let residual = a.transpose() * p_mat + p_mat * a - p_mat * b * b.transpose() * p_mat / r + q;
        assert!(residual.norm() < 1e-6 * q.norm(), "{}: Riccati residual {}", p.name, residual.norm());
        let k2 = b.transpose() * p_mat / r;
        assert!((k2 - k).norm() < 1e-6 * k.norm(), "{}: {k} vs {k2}", p.name);
    }
}

#[test]
fn lqr_rejects_bad_weights() {
    let (a, b) = linearize(&plant("paper"));
    let q = Matrix4::identity();
    assert!(matches!(lqr(&a, &b, &q, 0.0), Err(ControlError::InvalidWeights { .. })));
    assert!(matches!(lqr(&a, &b, &(-q), 1.0), Err(ControlError::InvalidWeights { .. })));
    let mut asym = q;
    asym[(0, 1)] = 1.0;
    assert!(matches!(lqr(&a, &b, &asym, 1.0), Err(ControlError::InvalidWeights { .. })));
}

/// Independent Lyapunov solve for the test: `A' X + X A = C` by Bartels-Stewart-free brute force
/// (Kronecker with nalgebra's dynamic LU).
fn solve_lyapunov_dense(a: &Matrix4<f64>, c: &Matrix4<f64>) -> Matrix4<f64> {
    let i4 = nalgebra::DMatrix::<f64>::identity(4, 4);
    let at = nalgebra::DMatrix::from_iterator(4, 4, a.transpose().iter().copied());
    let m = i4.kronecker(&at) + at.kronecker(&i4);
    let rhs = nalgebra::DVector::from_column_slice(c.as_slice());
    let x = m.lu().solve(&rhs).unwrap();
    Matrix4::from_column_slice(x.as_slice())
}
