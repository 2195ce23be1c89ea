use crate::config::{env_config, PyEnvConfig};
use crate::{errors, params};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use pyo3::{intern, IntoPyObjectExt};
use servo_env::start::Pcg64;
use servo_plant::State;

/// The native core of `ServoPendulum-v0`: one plant, its limits, and the current state.
///
/// `step` does the whole transition in one call and returns the Gymnasium tuple
/// `(obs float32 (4,), reward float, terminated bool, False, {"voltage": V, "time": s})`.
#[pyclass(module = "servo_pendulum._native", name = "EnvCore")]
pub struct EnvCore {
    core: servo_env::EnvCore,
}

pub(crate) fn observation<'py>(py: Python<'py>, s: &State) -> Bound<'py, PyArray1<f32>> {
    PyArray1::from_slice(py, &[s[0] as f32, s[1] as f32, s[2] as f32, s[3] as f32])
}

fn shape_error(shape: &[usize]) -> PyErr {
    errors::data(
        "action",
        format!("action must be one voltage [V] of shape (1,) (or a scalar), got an array of shape {shape:?}"),
    )
}

/// One voltage from a float32/float64 array of shape (1,) or (), a Python or numpy scalar, or a
/// one-element sequence. Anything else is a `DataError`.
pub(crate) fn parse_action(action: &Bound<'_, PyAny>) -> PyResult<f64> {
    if let Ok(a) = action.cast::<PyArrayDyn<f32>>() {
        if a.ndim() > 1 || a.len() != 1 {
            return Err(shape_error(a.shape()));
        }
        // SAFETY: the array holds exactly one element, so its data pointer addresses it.
        return Ok(unsafe { *a.data() } as f64);
    }
    if let Ok(a) = action.cast::<PyArrayDyn<f64>>() {
        if a.ndim() > 1 || a.len() != 1 {
            return Err(shape_error(a.shape()));
        }
        // SAFETY: as above, one element.
        return Ok(unsafe { *a.data() });
    }
    let py = action.py();
    // Other dtypes and sequences: let numpy convert, then apply the same shape rule.
    let numpy = py.import(intern!(py, "numpy"))?;
    let converted = numpy
        .call_method1(intern!(py, "asarray"), (action, intern!(py, "float64")))
        .map_err(|_| errors::data("action", format!("action must be a voltage [V], got {action}")))?;
    match converted.cast::<PyArrayDyn<f64>>() {
        Ok(a) if a.ndim() <= 1 && a.len() == 1 => Ok(a.readonly().as_array().iter().next().copied().unwrap()),
        Ok(a) => Err(shape_error(a.shape())),
        Err(_) => Err(errors::data("action", format!("action must be a voltage [V], got {action}"))),
    }
}

/// The PCG64 generator of a numpy `bit_generator.state` (`inc` odd, as NumPy keeps it).
pub(crate) fn pcg64(state: u128, inc: u128) -> PyResult<Pcg64> {
    Pcg64::from_parts(state, inc).ok_or_else(|| errors::data("rng_inc", format!("a PCG64 increment is odd, got {inc}")))
}

#[pymethods]
impl EnvCore {
    #[new]
    #[pyo3(signature = (params, config=None, portable_trig=false))]
    fn new(params: &Bound<'_, PyDict>, config: Option<PyRef<'_, PyEnvConfig>>, portable_trig: bool) -> PyResult<Self> {
        let plant = params::plant_from(params)?.with_portable_trig(portable_trig);
        let config = env_config(config);
        let core = servo_env::EnvCore::new(plant, config).map_err(errors::env)?;
        Ok(EnvCore { core })
    }

    /// Start an episode at `state` [x m, x_dot m/s, theta rad, theta_dot rad/s]; returns the observation.
    fn reset<'py>(&mut self, py: Python<'py>, state: [f64; 4]) -> PyResult<Bound<'py, PyArray1<f32>>> {
        self.core.reset(state).map_err(errors::env)?;
        Ok(observation(py, &state))
    }

    /// Start an episode at a random state, drawn in Rust from the PCG64 generator whose
    /// `(state, inc)` are given (the env's `np_random`); returns the observation and the
    /// generator's new state.
    fn reset_random<'py>(
        &mut self,
        py: Python<'py>,
        rng_state: u128,
        rng_inc: u128,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, u128)> {
        let mut rng = pcg64(rng_state, rng_inc)?;
        let state = self.core.reset_random(&mut rng).map_err(errors::env)?;
        Ok((observation(py, &state), rng.to_parts().0))
    }

    /// Apply `action` (voltage [V], or excitation added to the LSVF output) for one period.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, f64, bool, bool, Bound<'py, PyDict>)> {
        let voltage = parse_action(action)?;
        let t = self.core.step(voltage).map_err(errors::env)?;
        let info = PyDict::new(py);
        info.set_item(intern!(py, "voltage"), t.voltage)?;
        info.set_item(intern!(py, "time"), t.time)?;
        Ok((observation(py, &t.state), t.reward, t.terminated, false, info))
    }

    /// The exact state (float64, a fresh array).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.core.state())
    }

    /// The observation of the current state (float32, a fresh array).
    fn observation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        observation(py, &self.core.state())
    }

    /// Simulated time since reset [s].
    #[getter]
    fn time(&self) -> f64 {
        self.core.time()
    }

    #[getter]
    fn needs_reset(&self) -> bool {
        self.core.needs_reset()
    }

    /// The voltage [V] the amplifier would apply for `action` in the current state.
    fn applied_voltage(&self, action: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self.core.applied_voltage(parse_action(action)?))
    }

    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        params::params_dict(py, self.core.plant().params())
    }

    /// The episode rules (a copy).
    #[getter]
    fn config(&self) -> PyEnvConfig {
        PyEnvConfig { inner: *self.core.config() }
    }

    #[getter]
    fn dt(&self) -> f64 {
        self.core.config().dt
    }

    #[getter]
    fn substeps(&self) -> u32 {
        self.core.config().substeps
    }

    #[getter]
    fn max_voltage(&self) -> f64 {
        self.core.config().max_voltage
    }

    #[getter]
    fn x_limit(&self) -> f64 {
        self.core.config().x_limit
    }

    #[getter]
    fn theta_limit(&self) -> f64 {
        self.core.config().theta_limit
    }

    #[getter]
    fn gain(&self) -> Option<[f64; 4]> {
        self.core.config().controller
    }

    #[getter]
    fn reward(&self) -> &'static str {
        self.core.config().reward.name()
    }

    /// The plant's sine and cosine are the portable ones of the vector env (not `libm`).
    #[getter]
    fn portable_trig(&self) -> bool {
        self.core.plant().portable_trig()
    }

    /// Pickling: rebuild from the configuration, then restore state, time and the reset flag.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let this = slf.borrow();
        let args = PyTuple::new(
            py,
            [
                params::params_dict(py, this.core.plant().params())?.into_any(),
                this.config().into_bound_py_any(py)?,
                this.core.plant().portable_trig().into_bound_py_any(py)?,
            ],
        )?;
        let state = (this.core.state(), this.core.time(), this.core.needs_reset()).into_pyobject(py)?;
        Ok((slf.get_type().into_any(), args, state))
    }

    fn __setstate__(&mut self, state: ([f64; 4], f64, bool)) -> PyResult<()> {
        let (s, time, needs_reset) = state;
        self.core.restore(s, time, needs_reset).map_err(errors::env)
    }

    fn __repr__(&self) -> String {
        let c = self.core.config();
        format!(
            "EnvCore(dt={}, substeps={}, max_voltage={}, reward={:?}, lsvf={})",
            c.dt,
            c.substeps,
            c.max_voltage,
            c.reward.name(),
            c.controller.is_some()
        )
    }
}
