use nalgebra::{Matrix4, Vector4};
use servo_plant::Plant;

/// Jacobians `(A, B)` of the plant at the upright equilibrium (`s = 0`, `V = 0`), so that
/// `ds/dt ~= A s + B V` nearby. Analytic: at upright every term that multiplies `cos(theta)`'s or
/// the determinant's derivative also multiplies a force that is zero there.
pub fn linearize(plant: &Plant) -> (Matrix4<f64>, Vector4<f64>) {
    let p = plant.params();
    let a_mass = p.cart_mass + p.pendulum_mass + plant.reflected_inertia; // [kg]
    let ml = p.pendulum_mass * p.length; // [kg m]
    let c_inertia = p.pendulum_inertia + ml * p.length; // [kg m^2]
    let mgl = ml * p.gravity; // [N m]
    let det = a_mass * c_inertia - ml * ml;
    let (beta, alpha, bp) = (plant.beta, plant.alpha, p.pivot_damping);
    #[rustfmt::skip]
    let a = Matrix4::new(
        0.0, 1.0,                        0.0,                     0.0,
        0.0, -c_inertia * beta / det,    -ml * mgl / det,         ml * bp / det,
        0.0, 0.0,                        0.0,                     1.0,
        0.0, ml * beta / det,            a_mass * mgl / det,      -a_mass * bp / det,
    );
    let b = Vector4::new(0.0, c_inertia * alpha / det, 0.0, -ml * alpha / det);
    (a, b)
}
