use crate::config::{env_config, PyEnvConfig};
use crate::rig::PyRigConfig;
use crate::{errors, params};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat, PyInt, PyTuple};
use pyo3::{intern, IntoPyObjectExt, PyTypeInfo};
use servo_env::start::{Pcg64, Replay};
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

/// `obj` as a float64 array if it holds real numbers: a float or integer dtype (or Python
/// ints and floats). Refused, as a `DataError` naming `field`: bool (a voltage is not a truth
/// value), complex (the imaginary part would be dropped), strings and bytes (`"3.0"` is not a
/// number), objects, datetimes, and masked arrays (numpy would drop the mask).
pub(crate) fn real_array<'py>(
    obj: &Bound<'py, PyAny>,
    field: &str,
    what: &str,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let py = obj.py();
    let numpy = py.import(intern!(py, "numpy"))?;
    let refuse = |why: String| errors::data(field, format!("{field} must be {what}, got {why}"));
    // Only an ndarray subclass can be masked: plain arrays, scalars and lists skip the call.
    let subclass = obj.cast::<PyUntypedArray>().is_ok() && !plain_ndarray(obj);
    if subclass && numpy.getattr(intern!(py, "ma"))?.call_method1(intern!(py, "isMaskedArray"), (obj,))?.is_truthy()? {
        return Err(refuse("a masked array (pass its .filled(...) values)".into()));
    }
    let arr = numpy.call_method1(intern!(py, "asarray"), (obj,)).map_err(|_| refuse(format!("{obj}")))?;
    let kind: String = arr.getattr(intern!(py, "dtype"))?.getattr(intern!(py, "kind"))?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        let dtype = arr.getattr(intern!(py, "dtype"))?;
        return Err(refuse(format!("{obj:.60} of dtype {dtype} (real numbers only: float or integer)")));
    }
    let converted = arr.call_method1(intern!(py, "astype"), (intern!(py, "float64"),))?;
    Ok(converted.cast_into::<PyArrayDyn<f64>>()?)
}

/// `obj` is exactly a numpy `ndarray` (not a subclass such as a masked array).
pub(crate) fn plain_ndarray(obj: &Bound<'_, PyAny>) -> bool {
    obj.get_type().is(PyUntypedArray::type_object(obj.py()))
}

/// One voltage from a float32/float64 array of shape (1,) or (), a Python or numpy real scalar,
/// or a one-element sequence ([`real_array`]'s dtypes). Anything else is a `DataError`.
pub(crate) fn parse_action(action: &Bound<'_, PyAny>) -> PyResult<f64> {
    if let Ok(v) = action.cast_exact::<PyFloat>() {
        return Ok(v.value());
    }
    if let Ok(v) = action.cast_exact::<PyInt>() {
        // Exactly int (bool is a subclass, refused below); beyond f64's range it is not a voltage.
        return v.extract::<f64>().map_err(|_| {
            errors::data("action", "action must be a voltage [V], got an int beyond the float range".into())
        });
    }
    if plain_ndarray(action) {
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
    }
    // Other dtypes, scalars and sequences: real numbers only, then the same shape rule.
    let a = real_array(action, "action", "a voltage [V] (a real number)")?;
    if a.ndim() <= 1 && a.len() == 1 {
        Ok(a.readonly().as_array().iter().next().copied().unwrap())
    } else {
        Err(shape_error(a.shape()))
    }
}

/// The PCG64 generator of a numpy `bit_generator.state` (`inc` odd, as NumPy keeps it).
pub(crate) fn pcg64(state: u128, inc: u128) -> PyResult<Pcg64> {
    Pcg64::from_parts(state, inc).ok_or_else(|| errors::data("rng_inc", format!("a PCG64 increment is odd, got {inc}")))
}

/// `draws` (a generator's 64-bit outputs, `random_raw`) checked to be the `expected` a reset reads.
pub(crate) fn replay<'a>(draws: &'a PyReadonlyArray1<'_, u64>, expected: usize) -> PyResult<Replay<'a>> {
    let raw = draws.as_slice().map_err(|_| errors::data("draws", "draws must be a contiguous uint64 array".into()))?;
    if raw.len() != expected {
        return Err(errors::data(
            "draws",
            format!("a random start reads {expected} 64-bit outputs (start_draws), got {}", raw.len()),
        ));
    }
    Ok(Replay::new(raw))
}

#[pymethods]
impl EnvCore {
    #[new]
    #[pyo3(signature = (params, config=None, portable_trig=false, rig=None))]
    fn new(
        params: &Bound<'_, PyDict>,
        config: Option<PyRef<'_, PyEnvConfig>>,
        portable_trig: bool,
        rig: Option<PyRef<'_, PyRigConfig>>,
    ) -> PyResult<Self> {
        let plant = params::plant_from(params)?.with_portable_trig(portable_trig);
        let config = env_config(config);
        let core = match rig {
            Some(r) => servo_env::EnvCore::with_rig(plant, config, r.inner),
            None => servo_env::EnvCore::new(plant, config),
        }
        .map_err(errors::env)?;
        Ok(EnvCore { core })
    }

    /// Start an episode at `state` [x m, x_dot m/s, theta rad, theta_dot rad/s]; returns the
    /// observation. `noise_seed` seeds a rig's measurement noise.
    #[pyo3(signature = (state, noise_seed=0))]
    fn reset<'py>(&mut self, py: Python<'py>, state: [f64; 4], noise_seed: u64) -> PyResult<Bound<'py, PyArray1<f32>>> {
        self.core.reset_seeded(state, noise_seed).map_err(errors::env)?;
        Ok(observation(py, &self.core.observation()))
    }

    /// The rig (a copy), or None.
    #[getter]
    fn rig(&self) -> Option<PyRigConfig> {
        self.core.rig().map(|r| PyRigConfig { inner: *r.config() })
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
        self.core.reset_random(&mut rng).map_err(errors::env)?;
        Ok((observation(py, &self.core.observation()), rng.to_parts().0))
    }

    /// 64-bit outputs `reset_draws` takes: 4 (one per state), and a rig's noise seed.
    #[getter]
    fn start_draws(&self) -> usize {
        self.core.start_draws()
    }

    /// Start an episode at a random state made from `draws`, the env's `np_random` outputs
    /// (`bit_generator.random_raw(start_draws)`): the start `reset_random` would draw from that
    /// generator's state, without its state copied out and back. Returns the observation.
    fn reset_draws<'py>(
        &mut self,
        py: Python<'py>,
        draws: PyReadonlyArray1<'py, u64>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let mut rng = replay(&draws, self.core.start_draws())?;
        self.core.reset_random(&mut rng).map_err(errors::env)?;
        Ok(observation(py, &self.core.observation()))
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
        if servo_env::non_finite(&t.state) {
            info.set_item(intern!(py, "non_finite"), true)?;
        }
        Ok((observation(py, &t.observation), t.reward, t.terminated, false, info))
    }

    /// The exact state (float64, a fresh array).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.core.state())
    }

    /// The observation in float64 (a fresh array): what [`observation`] rounds to float32.
    #[getter]
    fn observed<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.core.observation())
    }

    /// The observation (float32, a fresh array): the state, or on a rig what its controller sees.
    fn observation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        observation(py, &self.core.observation())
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
                this.rig().into_bound_py_any(py)?,
            ],
        )?;
        let rig_state = this.core.rig().map_or_else(Vec::new, |r| r.snapshot());
        let state = (this.core.state(), this.core.time(), this.core.needs_reset(), rig_state).into_pyobject(py)?;
        Ok((slf.get_type().into_any(), args, state))
    }

    /// Restores state, time, the reset flag and (a fourth item, on a rig) the rig's episode state.
    #[pyo3(signature = (state))]
    fn __setstate__(&mut self, state: &Bound<'_, PyTuple>) -> PyResult<()> {
        let (s, time, needs_reset): ([f64; 4], f64, bool) =
            (state.get_item(0)?.extract()?, state.get_item(1)?.extract()?, state.get_item(2)?.extract()?);
        let rig_state: Vec<f64> = if state.len() > 3 { state.get_item(3)?.extract()? } else { Vec::new() };
        self.core.restore(s, time, needs_reset).map_err(errors::env)?;
        self.core.restore_rig(&rig_state).map_err(errors::env)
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
