//! The equations of motion (paper eqs. 4, 5, 11, 12, armature inductance neglected) and the
//! zero-order-hold RK4 integrator.

use crate::params::{ParamError, Params};
use crate::trig;

/// `[x, x_dot, theta, theta_dot]`: cart position [m], cart velocity [m/s], pendulum angle from
/// upright [rad] (positive leans toward `+x`), pendulum angular velocity [rad/s].
pub type State = [f64; 4];

/// The plant with its derived coefficients precomputed.
///
/// Eliminating the motor torque from eqs. 11 and 12 gives the drive force
/// `u = alpha V - beta x' - Jr x''`, so the cart and pendulum obey
///
/// ```text
/// [ M + m + Jr      m l cos(th) ] [x'' ]   [ alpha V - beta x' + m l th'^2 sin(th) ]
/// [ m l cos(th)     J + m l^2   ] [th''] = [ m g l sin(th) - Bp th'                ]
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    pub(crate) params: Params,
    /// Voltage-to-force gain `Ki / (Ra n r)` [N/V].
    pub alpha: f64,
    /// Total viscous drag on the cart, motor and back-EMF reflected, plus track friction [N s/m].
    pub beta: f64,
    /// Rotor inertia reflected to the cart, `Jm / (n r)^2` [kg].
    pub reflected_inertia: f64,
    /// `M + m + Jr` [kg].
    pub(crate) mass_total: f64,
    /// `m l` [kg m].
    pub(crate) ml: f64,
    /// `J + m l^2` [kg m^2].
    pub(crate) inertia_pivot: f64,
    /// `m g l` [N m].
    pub(crate) mgl: f64,
    /// `sin`/`cos` from [`trig::sin_cos`] instead of `libm` (see [`Plant::with_portable_trig`]).
    portable_trig: bool,
}

impl Plant {
    /// Build the plant, rejecting any out-of-range parameter by name.
    pub fn new(params: Params) -> Result<Self, ParamError> {
        params.validate()?;
        let p = params;
        let nr = p.gear_ratio * p.gear_radius;
        let alpha = p.torque_constant / (p.armature_resistance * nr);
        let beta = p.cart_friction
            + (p.motor_friction + p.torque_constant * p.back_emf_constant / p.armature_resistance) / (nr * nr);
        let reflected_inertia = p.rotor_inertia / (nr * nr);
        let ml = p.pendulum_mass * p.length;
        Ok(Plant {
            params,
            alpha,
            beta,
            reflected_inertia,
            mass_total: p.cart_mass + p.pendulum_mass + reflected_inertia,
            ml,
            inertia_pivot: p.pendulum_inertia + ml * p.length,
            mgl: ml * p.gravity,
            portable_trig: false,
        })
    }

    /// This plant with `sin`/`cos` from [`trig::sin_cos`] (plain IEEE operations, within an
    /// epsilon of `libm`) rather than `libm`: what [`crate::step_many`]'s SIMD lanes compute, so a
    /// portable plant's [`step`](Self::step) is theirs bit for bit. `libm` stays the default
    /// because it is about twice as fast near upright (a closed-loop collection runs at half the
    /// speed with the portable functions); states agree to about 1e-16 either way.
    pub fn with_portable_trig(mut self, on: bool) -> Self {
        self.portable_trig = on;
        self
    }

    /// Whether [`Plant::with_portable_trig`] is on.
    pub fn portable_trig(&self) -> bool {
        self.portable_trig
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Time derivative of the state under armature voltage `voltage` [V].
    ///
    /// `sin` and `cos` come from `libm`, or with [`Plant::with_portable_trig`] from
    /// [`trig::sin_cos`], which [`crate::step_many`]'s SIMD lanes reproduce exactly.
    #[inline]
    pub fn derivative(&self, s: &State, voltage: f64) -> State {
        if self.portable_trig {
            self.derivative_with::<true>(s, voltage)
        } else {
            self.derivative_with::<false>(s, voltage)
        }
    }

    /// [`derivative`](Self::derivative) with the sine and cosine chosen at compile time, so the
    /// choice is made once per step rather than eight times (measured: a run-time branch in
    /// here halved the speed of a closed-loop collection).
    #[inline(always)]
    fn derivative_with<const PORTABLE: bool>(&self, s: &State, voltage: f64) -> State {
        let [_, x_dot, theta, theta_dot] = *s;
        let (sin, cos) = if PORTABLE { trig::sin_cos(theta) } else { theta.sin_cos() };
        let f_cart = self.alpha * voltage - self.beta * x_dot + self.ml * theta_dot * theta_dot * sin;
        let f_pend = self.mgl * sin - self.params.pivot_damping * theta_dot;
        let mlc = self.ml * cos;
        let det = self.mass_total * self.inertia_pivot - mlc * mlc;
        let (num_x, num_theta) = (self.inertia_pivot * f_cart - mlc * f_pend, self.mass_total * f_pend - mlc * f_cart);
        let (x_acc, theta_acc) = if PORTABLE {
            // One division and two products, as the SIMD lanes do it (a division costs several
            // products there, and this is evaluated eight times a step).
            let inv_det = 1.0 / det;
            (num_x * inv_det, num_theta * inv_det)
        } else {
            // The default path's arithmetic is unchanged since the figures in the docs were taken.
            (num_x / det, num_theta / det)
        };
        [x_dot, x_acc, theta_dot, theta_acc]
    }

    /// Advance `s` by `dt` [s] with the voltage held constant (zero-order hold), using `substeps`
    /// classic RK4 steps of `dt / substeps` each.
    #[inline]
    pub fn step(&self, s: &State, voltage: f64, dt: f64, substeps: u32) -> State {
        if self.portable_trig {
            self.step_with::<true>(s, voltage, dt, substeps)
        } else {
            self.step_with::<false>(s, voltage, dt, substeps)
        }
    }

    #[inline(always)]
    fn step_with<const PORTABLE: bool>(&self, s: &State, voltage: f64, dt: f64, substeps: u32) -> State {
        let h = dt / substeps as f64;
        let mut y = *s;
        for _ in 0..substeps {
            y = self.rk4::<PORTABLE>(&y, voltage, h);
        }
        y
    }

    #[inline(always)]
    fn rk4<const PORTABLE: bool>(&self, y: &State, voltage: f64, h: f64) -> State {
        let k1 = self.derivative_with::<PORTABLE>(y, voltage);
        let k2 = self.derivative_with::<PORTABLE>(&axpy(y, 0.5 * h, &k1), voltage);
        let k3 = self.derivative_with::<PORTABLE>(&axpy(y, 0.5 * h, &k2), voltage);
        let k4 = self.derivative_with::<PORTABLE>(&axpy(y, h, &k3), voltage);
        let mut out = *y;
        for i in 0..4 {
            out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }

    /// Total mechanical energy [J]: cart with reflected rotor inertia, pendulum translation and
    /// rotation, gravity measured from the pivot height. Conserved when `Bm = Kb = Bp = Beq = 0`
    /// and `V = 0`.
    pub fn energy(&self, s: &State) -> f64 {
        let p = &self.params;
        let [_, x_dot, theta, theta_dot] = *s;
        let (sin, cos) = theta.sin_cos();
        let cart = 0.5 * (p.cart_mass + self.reflected_inertia) * x_dot * x_dot;
        let vx = x_dot + p.length * cos * theta_dot;
        let vy = -p.length * sin * theta_dot;
        let bob = 0.5 * p.pendulum_mass * (vx * vx + vy * vy) + 0.5 * p.pendulum_inertia * theta_dot * theta_dot;
        cart + bob + self.mgl * cos
    }
}

#[inline]
fn axpy(y: &State, a: f64, k: &State) -> State {
    [y[0] + a * k[0], y[1] + a * k[1], y[2] + a * k[2], y[3] + a * k[3]]
}
