//! `RigConfig` and the mismatch draw (`servo_rig`), conversions only.

use crate::{errors, params};
use numpy::{ndarray::Array3, IntoPyArray, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use servo_plant::Friction;
use servo_rig::{Actuation, Estimator, Mismatch, RigConfig, Sensing, Window, IP02_SPREAD};

/// A rig around the plant (`servo_rig::RigConfig`); every keyword not given is the IP02-like
/// rig's (`RigConfig.IP02` in Rust, docs/rig.md): encoders `x_resolution` [m/count],
/// `theta_resolution` [rad/count] (0 = continuous), their zero `x_offset` [m], `theta_offset`
/// [rad] and noise `x_noise_std` [m], `theta_noise_std` [rad]; the velocity estimator
/// `estimator_order` (1 or 2), `estimator_cutoff_hz` [Hz], `estimator_damping` [-]; the
/// actuation `delay_samples` [samples], `deadband` [V] and the amplifier's `voltage_offset` [V]; dry friction `cart_coulomb` [N],
/// `pivot_coulomb` [N m] smoothed below `cart_stick_velocity` [m/s], `pivot_stick_velocity`
/// [rad/s]. Checked when an env or a collection uses it (the cutoff against its sample period).
#[pyclass(module = "servo_pendulum._native", name = "RigConfig", eq)]
#[derive(Clone, PartialEq)]
pub struct PyRigConfig {
    pub(crate) inner: RigConfig,
}

/// The keywords, in the order `__getstate__` writes them.
const FIELDS: [&str; 16] = [
    "x_resolution",
    "theta_resolution",
    "x_offset",
    "theta_offset",
    "x_noise_std",
    "theta_noise_std",
    "estimator_order",
    "estimator_cutoff_hz",
    "estimator_damping",
    "delay_samples",
    "deadband",
    "cart_coulomb",
    "pivot_coulomb",
    "cart_stick_velocity",
    "pivot_stick_velocity",
    "voltage_offset",
];

fn values(r: &RigConfig) -> [f64; 16] {
    let (s, e, a, f) = (&r.sensing, &r.estimator, &r.actuation, &r.friction);
    [
        s.x_resolution,
        s.theta_resolution,
        s.x_offset,
        s.theta_offset,
        s.x_noise_std,
        s.theta_noise_std,
        e.order as f64,
        e.cutoff_hz,
        e.damping,
        a.delay_samples,
        a.deadband,
        f.cart_coulomb,
        f.pivot_coulomb,
        f.cart_stick_velocity,
        f.pivot_stick_velocity,
        a.voltage_offset,
    ]
}

#[pymethods]
impl PyRigConfig {
    #[new]
    #[pyo3(signature = (*, x_resolution=None, theta_resolution=None, x_offset=None, theta_offset=None, x_noise_std=None, theta_noise_std=None, estimator_order=None, estimator_cutoff_hz=None, estimator_damping=None, delay_samples=None, deadband=None, cart_coulomb=None, pivot_coulomb=None, cart_stick_velocity=None, pivot_stick_velocity=None, voltage_offset=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        x_resolution: Option<f64>,
        theta_resolution: Option<f64>,
        x_offset: Option<f64>,
        theta_offset: Option<f64>,
        x_noise_std: Option<f64>,
        theta_noise_std: Option<f64>,
        estimator_order: Option<u32>,
        estimator_cutoff_hz: Option<f64>,
        estimator_damping: Option<f64>,
        delay_samples: Option<f64>,
        deadband: Option<f64>,
        cart_coulomb: Option<f64>,
        pivot_coulomb: Option<f64>,
        cart_stick_velocity: Option<f64>,
        pivot_stick_velocity: Option<f64>,
        voltage_offset: Option<f64>,
    ) -> Self {
        let d = RigConfig::IP02;
        PyRigConfig {
            inner: RigConfig {
                sensing: Sensing {
                    x_resolution: x_resolution.unwrap_or(d.sensing.x_resolution),
                    theta_resolution: theta_resolution.unwrap_or(d.sensing.theta_resolution),
                    x_offset: x_offset.unwrap_or(d.sensing.x_offset),
                    theta_offset: theta_offset.unwrap_or(d.sensing.theta_offset),
                    x_noise_std: x_noise_std.unwrap_or(d.sensing.x_noise_std),
                    theta_noise_std: theta_noise_std.unwrap_or(d.sensing.theta_noise_std),
                },
                estimator: Estimator {
                    order: estimator_order.unwrap_or(d.estimator.order),
                    cutoff_hz: estimator_cutoff_hz.unwrap_or(d.estimator.cutoff_hz),
                    damping: estimator_damping.unwrap_or(d.estimator.damping),
                },
                actuation: Actuation {
                    delay_samples: delay_samples.unwrap_or(d.actuation.delay_samples),
                    deadband: deadband.unwrap_or(d.actuation.deadband),
                    voltage_offset: voltage_offset.unwrap_or(d.actuation.voltage_offset),
                },
                friction: Friction {
                    cart_coulomb: cart_coulomb.unwrap_or(d.friction.cart_coulomb),
                    pivot_coulomb: pivot_coulomb.unwrap_or(d.friction.pivot_coulomb),
                    cart_stick_velocity: cart_stick_velocity.unwrap_or(d.friction.cart_stick_velocity),
                    pivot_stick_velocity: pivot_stick_velocity.unwrap_or(d.friction.pivot_stick_velocity),
                },
            },
        }
    }

    /// Check every setting for sample period `dt` [s]; raises naming the field.
    fn validate(&self, dt: f64) -> PyResult<()> {
        self.inner.validate(dt).map_err(|e| errors::env(e.into()))
    }

    /// This rig's velocity estimates from `positions` (T, 2) `[x m, theta rad]` read every `dt`
    /// [s]: (T, 2) `[x_dot m/s, theta_dot rad/s]`, the filters at rest on the first reading
    /// (estimates 0), as a rig episode starts. What the rig's controller would compute from them.
    fn estimate_velocities<'py>(
        &self,
        py: Python<'py>,
        positions: &Bound<'py, PyAny>,
        dt: f64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.inner.estimator.validate(dt).map_err(|e| errors::env(e.into()))?;
        // Lists, integers, float32 and views read as numpy reads them; anything else (complex,
        // strings, objects) is named.
        let bad = || errors::data("positions", "positions must be real numbers of shape (T, 2) [x, theta]".into());
        let np = py.import("numpy")?;
        let raw = np.call_method1("asarray", (positions,)).map_err(|_| bad())?;
        let kind: String = raw.getattr("dtype")?.getattr("kind")?.extract()?;
        if !"biuf".contains(kind.as_str()) {
            return Err(bad());
        }
        let positions: PyReadonlyArray2<'py, f64> =
            np.call_method1("ascontiguousarray", (raw, "float64"))?.extract().map_err(|_| bad())?;
        let a = positions.as_array();
        if a.ncols() != 2 {
            return Err(errors::data("positions", format!("positions must be (T, 2) [x, theta], got {:?}", a.shape())));
        }
        if a.iter().any(|v| !v.is_finite()) {
            return Err(errors::data("positions", "positions must be finite".into()));
        }
        let rows: Vec<[f64; 2]> = a.rows().into_iter().map(|r| [r[0], r[1]]).collect();
        let out = servo_rig::EstimatorState::run(&self.inner.estimator, dt, &rows);
        let flat: Vec<f64> = out.into_iter().flatten().collect();
        Ok(numpy::ndarray::Array2::from_shape_vec((rows.len(), 2), flat)
            .expect("two estimates per reading")
            .into_pyarray(py))
    }

    /// The keywords and their values (plain floats; `estimator_order` an int).
    fn as_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, v) in FIELDS.iter().zip(values(&self.inner)) {
            if *name == "estimator_order" {
                d.set_item(name, v as u32)?;
            } else {
                d.set_item(name, v)?;
            }
        }
        Ok(d)
    }

    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>, Bound<'py, PyDict>)> {
        let py = slf.py();
        Ok((slf.get_type().into_any(), PyTuple::empty(py), slf.borrow().as_dict(py)?))
    }

    fn __setstate__(&mut self, state: &Bound<'_, PyDict>) -> PyResult<()> {
        let f = |name: &str| -> PyResult<Option<f64>> { crate::config::field(state, name) };
        *self = Self::new(
            f("x_resolution")?,
            f("theta_resolution")?,
            f("x_offset")?,
            f("theta_offset")?,
            f("x_noise_std")?,
            f("theta_noise_std")?,
            crate::config::field(state, "estimator_order")?,
            f("estimator_cutoff_hz")?,
            f("estimator_damping")?,
            f("delay_samples")?,
            f("deadband")?,
            f("cart_coulomb")?,
            f("pivot_coulomb")?,
            f("cart_stick_velocity")?,
            f("pivot_stick_velocity")?,
            f("voltage_offset")?,
        );
        Ok(())
    }

    pub(crate) fn __repr__(&self) -> String {
        let parts: Vec<String> = FIELDS.iter().zip(values(&self.inner)).map(|(n, v)| format!("{n}={v:?}")).collect();
        format!("RigConfig({})", parts.join(", "))
    }
}

/// The relative half-widths of the default mismatch, in `param_info()` order.
#[pyfunction]
pub fn ip02_spread() -> [f64; 14] {
    IP02_SPREAD
}

/// A seeded "true rig": `params` perturbed by `spread` (14 relative half-widths in
/// `param_info()` order, default `ip02_spread()`), each value `nominal (1 + spread u)` with `u`
/// uniform in [-1, 1].
#[pyfunction]
#[pyo3(signature = (params, seed, spread=None))]
pub fn draw_mismatch<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyDict>,
    seed: u64,
    spread: Option<[f64; 14]>,
) -> PyResult<Bound<'py, PyDict>> {
    let nominal = *params::plant_from(params)?.params();
    let m = Mismatch { spread: spread.unwrap_or(IP02_SPREAD), seed };
    let drawn = m.draw(&nominal).map_err(|e| errors::env(e.into()))?;
    params::params_dict(py, &drawn)
}

/// Open-loop replays of `commands` (T,) [V] over windows (`servo_rig::replay_windows`): window
/// `w` starts at sample `starts[w]` from state `states[w]` [m, m/s, rad, rad/s], runs `length`
/// samples through `rig`'s delay, deadband and dry friction on the plant of `params`, and gives
/// the true states (W, length, 4) at the samples after its start. `threads` (0: one per core)
/// split the windows; the result does not depend on it.
#[pyfunction]
#[pyo3(signature = (params, rig, commands, starts, states, length, *, dt, substeps, threads=0))]
#[allow(clippy::too_many_arguments)]
pub fn replay_windows<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyDict>,
    rig: PyRef<'py, PyRigConfig>,
    commands: PyReadonlyArray1<'py, f64>,
    starts: Vec<usize>,
    states: PyReadonlyArray2<'py, f64>,
    length: usize,
    dt: f64,
    substeps: u32,
    threads: usize,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let cfg = rig.inner;
    let plant = params::plant_from(params)?.with_friction(cfg.friction).map_err(errors::param)?;
    let states = states.as_array();
    if states.shape() != [starts.len(), 4] {
        let msg = format!("states must have shape ({}, 4), one per start, got {:?}", starts.len(), states.shape());
        return Err(errors::data("states", msg));
    }
    let windows: Vec<Window> =
        starts.iter().zip(states.rows()).map(|(&start, s)| Window { start, state: [s[0], s[1], s[2], s[3]] }).collect();
    let commands = commands.as_slice().map_err(|_| errors::data("commands", "must be contiguous".to_owned()))?.to_vec();
    let out = errors::detach(py, || {
        let threads = if threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { threads };
        servo_rig::replay_windows_threaded(&plant, &cfg.actuation, dt, substeps, &commands, &windows, length, threads)
    })?
    .map_err(|e| errors::env(e.into()))?;
    let flat: Vec<f64> = out.iter().flatten().copied().collect();
    Ok(Array3::from_shape_vec((windows.len(), length, 4), flat).expect("W x length x 4").into_pyarray(py))
}
