//! `VectorCore`: the native batch of `ServoPendulum-v0` sub-envs (the `servo-vector` crate).

use crate::config::{env_config, PyEnvConfig};
use crate::errors;
use crate::narx::NarxNet;
use numpy::ndarray::{Array1, Array2};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use servo_env::EnvConfig;
use servo_plant::{Params, Plant, State, PARAM_INFO};
use servo_vector::{
    Autoreset, Batch, BatchOptions, ChaChaPosition, Dynamics, Phase, Randomization, Reset, Snapshot, Spread, StepOut,
    VecError,
};

/// What `VectorCore` needs of a batch, whatever its dynamics: the true plant's batch and a
/// learned model's are both `Batch<D>`, behind one Python class.
trait AnyBatch: Send + Sync {
    fn len(&self) -> usize;
    fn state_len(&self) -> usize;
    fn states(&self) -> &[f64];
    fn time(&self, i: usize) -> f64;
    fn steps(&self, i: usize) -> u64;
    fn phase(&self, i: usize) -> Phase;
    fn last_voltage(&self, i: usize) -> f64;
    fn config(&self, i: usize) -> &EnvConfig;
    fn params(&self, i: usize) -> Option<Params>;
    fn nominal_params(&self, i: usize) -> Option<Params>;
    fn autoreset(&self) -> Autoreset;
    fn max_episode_steps(&self) -> Option<u64>;
    fn threads(&self) -> usize;
    fn set_threads(&mut self, threads: usize);
    fn parallel_min(&self) -> usize;
    fn set_parallel_min(&mut self, n: usize);
    fn observe(&self, obs: &mut [f32]) -> Result<(), VecError>;
    fn reset(&mut self, request: &Reset<'_>, obs: &mut [f32]) -> Result<(), VecError>;
    fn step(&mut self, actions: &[f64], out: StepOut<'_>) -> Result<(), VecError>;
    fn snapshot(&self) -> Snapshot;
    fn restore(&mut self, snap: &Snapshot) -> Result<(), VecError>;
    fn any_refused(&self) -> bool;
    fn refusal(&self, i: usize) -> Option<String>;
}

macro_rules! forward {
    ($($name:ident(&self $(, $arg:ident: $ty:ty)*) -> $ret:ty;)*) => {
        $(fn $name(&self $(, $arg: $ty)*) -> $ret { Batch::$name(self $(, $arg)*) })*
    };
}

impl<D: Dynamics + Send> AnyBatch for Batch<D>
where
    D::Model: Send,
{
    forward! {
        len(&self) -> usize;
        state_len(&self) -> usize;
        states(&self) -> &[f64];
        time(&self, i: usize) -> f64;
        steps(&self, i: usize) -> u64;
        phase(&self, i: usize) -> Phase;
        last_voltage(&self, i: usize) -> f64;
        config(&self, i: usize) -> &EnvConfig;
        params(&self, i: usize) -> Option<Params>;
        nominal_params(&self, i: usize) -> Option<Params>;
        autoreset(&self) -> Autoreset;
        max_episode_steps(&self) -> Option<u64>;
        threads(&self) -> usize;
        parallel_min(&self) -> usize;
        observe(&self, obs: &mut [f32]) -> Result<(), VecError>;
        snapshot(&self) -> Snapshot;
        any_refused(&self) -> bool;
        refusal(&self, i: usize) -> Option<String>;
    }
    fn set_threads(&mut self, threads: usize) {
        Batch::set_threads(self, threads)
    }
    fn set_parallel_min(&mut self, n: usize) {
        Batch::set_parallel_min(self, n)
    }
    fn reset(&mut self, request: &Reset<'_>, obs: &mut [f32]) -> Result<(), VecError> {
        Batch::reset(self, request, obs)
    }
    fn step(&mut self, actions: &[f64], out: StepOut<'_>) -> Result<(), VecError> {
        Batch::step(self, actions, out)
    }
    fn restore(&mut self, snap: &Snapshot) -> Result<(), VecError> {
        Batch::restore(self, snap)
    }
}

fn vec_error(py: Python<'_>, e: VecError) -> PyErr {
    match e {
        VecError::Param(p) => errors::param(p),
        VecError::Randomization { .. } => errors::ParameterError::new_err(e.to_string()),
        VecError::NeedsReset { .. } => match py
            .import(intern!(py, "gymnasium.error"))
            .and_then(|m| m.getattr(intern!(py, "ResetNeeded")))
            .and_then(|cls| cls.call1((e.to_string(),)))
        {
            Ok(err) => PyErr::from_value(err),
            Err(import_failed) => import_failed,
        },
        other => PyValueError::new_err(other.to_string()),
    }
}

/// The autoreset mode by name; None: `BatchOptions`'s default.
fn parse_autoreset(name: Option<&str>) -> PyResult<Autoreset> {
    let Some(name) = name else { return Ok(BatchOptions::default().autoreset) };
    Autoreset::parse(name).ok_or_else(|| {
        PyValueError::new_err(format!("autoreset must be \"next_step\", \"same_step\" or \"disabled\", got {name:?}"))
    })
}

fn params_row(p: &Params) -> [f64; 14] {
    std::array::from_fn(|j| p.get(PARAM_INFO[j].name).expect("table names are fields"))
}

fn params_from_row(row: &[f64]) -> Result<Params, servo_plant::ParamError> {
    let mut p = Params::PAPER;
    for (info, &v) in PARAM_INFO.iter().zip(row) {
        p.set(info.name, v)?;
    }
    Ok(p)
}

fn phase_code(p: Phase) -> u8 {
    match p {
        Phase::NeedsReset => 0,
        Phase::Running => 1,
        Phase::Ended => 2,
    }
}

fn phase_from(code: u8) -> PyResult<Phase> {
    match code {
        0 => Ok(Phase::NeedsReset),
        1 => Ok(Phase::Running),
        2 => Ok(Phase::Ended),
        c => Err(PyValueError::new_err(format!("VectorCore state: unknown phase code {c}"))),
    }
}

/// Actions `(n, 1)` or `(n,)` of voltages [V] from a float32/float64 array, or anything numpy can
/// convert; anything else is a `ValueError` naming the shape.
fn parse_actions(actions: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<f64>> {
    let shape_error = |shape: &[usize]| {
        PyValueError::new_err(format!(
            "actions must have shape ({n}, 1) or ({n},): one voltage [V] per sub-env, got an array of shape {shape:?}"
        ))
    };
    let fits = |shape: &[usize]| matches!(shape, [m] if *m == n) || matches!(shape, [m, 1] if *m == n);
    if let Ok(a) = actions.cast::<PyArrayDyn<f32>>() {
        if !fits(a.shape()) {
            return Err(shape_error(a.shape()));
        }
        let a = a.readonly();
        return Ok(match a.as_slice() {
            Ok(s) => s.iter().map(|&v| v as f64).collect(),
            Err(_) => a.as_array().iter().map(|&v| v as f64).collect(),
        });
    }
    if let Ok(a) = actions.cast::<PyArrayDyn<f64>>() {
        if !fits(a.shape()) {
            return Err(shape_error(a.shape()));
        }
        let a = a.readonly();
        return Ok(match a.as_slice() {
            Ok(s) => s.to_vec(),
            Err(_) => a.as_array().iter().copied().collect(),
        });
    }
    let py = actions.py();
    let converted = py
        .import(intern!(py, "numpy"))?
        .call_method1(intern!(py, "asarray"), (actions, intern!(py, "float64")))
        .map_err(|_| PyValueError::new_err(format!("actions must be voltages [V], got {actions}")))?;
    match converted.cast::<PyArrayDyn<f64>>() {
        Ok(a) if fits(a.shape()) => Ok(a.readonly().as_array().iter().copied().collect()),
        Ok(a) => Err(shape_error(a.shape())),
        Err(_) => Err(PyValueError::new_err(format!("actions must be voltages [V], got {actions}"))),
    }
}

/// The native batch behind `ServoPendulumVectorEnv` and the SB3 adapter: `n` sub-envs, each a
/// `ServoPendulum-v0` episode with its own physical parameters, stepped in one call with the GIL
/// released (threads across cores from `PARALLEL_MIN_ENVS` sub-envs up).
///
/// `params` is `(n, 14)` in `param_info()` order. `randomize` lists `(name, "range", lo, hi)` or
/// `(name, "relative", spread, 0.0)`. `step` returns fresh arrays `(obs float32 (n, 4), reward
/// float64 (n,), terminated bool (n,), truncated bool (n,), voltage (n,), time (n,), final_obs,
/// final_voltage, final_time)`; the last three are `None` unless `autoreset="same_step"`, and then
/// hold, where `terminated | truncated`, the ended episode's last observation, voltage and time.
#[pyclass(module = "servo_pendulum._native", name = "VectorCore")]
pub struct VectorCore {
    batch: Box<dyn AnyBatch>,
    /// The surrogate's network and domain margin for a learned model's batch (`None`: the true
    /// plant's), to pickle it by.
    net: Option<(Py<NarxNet>, f64)>,
    randomize: Vec<(String, String, f64, f64)>,
    seed: u64,
}

type StepResult<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Option<Bound<'py, PyArray2<f32>>>,
    Option<Bound<'py, PyArray1<f64>>>,
    Option<Bound<'py, PyArray1<f64>>>,
);

#[pymethods]
impl VectorCore {
    #[new]
    #[pyo3(signature = (
        params, config=None, gains=None, max_episode_steps=BatchOptions::default().max_episode_steps,
        autoreset=None, randomize=Vec::new(), seed=0, threads=0
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        params: PyReadonlyArray2<'_, f64>,
        config: Option<PyRef<'_, PyEnvConfig>>,
        gains: Option<PyReadonlyArray2<'_, f64>>,
        max_episode_steps: Option<u64>,
        autoreset: Option<&str>,
        randomize: Vec<(String, String, f64, f64)>,
        seed: u64,
        threads: usize,
    ) -> PyResult<Self> {
        let config = env_config(config);
        let table = params.as_array();
        if table.ncols() != PARAM_INFO.len() {
            return Err(PyValueError::new_err(format!(
                "params must have shape (n, {}) in param_info() order, got {:?}",
                PARAM_INFO.len(),
                table.shape()
            )));
        }
        let n = table.nrows();
        let plants = table
            .rows()
            .into_iter()
            .enumerate()
            .map(|(i, row)| {
                params_from_row(&row.to_vec())
                    .and_then(Plant::new)
                    .map_err(|e| errors::ParameterError::new_err(format!("sub-env {i}: {e}")))
            })
            .collect::<PyResult<Vec<_>>>()?;
        let autoreset_mode = parse_autoreset(autoreset)?;
        let gains: Option<Vec<[f64; 4]>> = match gains {
            None => None,
            Some(g) => {
                let g = g.as_array();
                if g.shape() != [n, 4] {
                    return Err(PyValueError::new_err(format!(
                        "gains must have shape ({n}, 4): one LSVF gain per sub-env, got {:?}",
                        g.shape()
                    )));
                }
                Some(g.rows().into_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect())
            }
        };
        // One gain per sub-env when given, else the config's (None: no inner loop) for all.
        let configs = (0..n)
            .map(|i| EnvConfig { controller: gains.as_ref().map_or(config.controller, |g| Some(g[i])), ..config })
            .collect();
        let mut r = Randomization::new();
        for (name, kind, a, b) in &randomize {
            let spread = match kind.as_str() {
                "range" => Spread::Range { lo: *a, hi: *b },
                "relative" => Spread::Relative(*a),
                other => {
                    return Err(PyValueError::new_err(format!(
                        "randomize kind must be \"range\" or \"relative\", got {other:?}"
                    )))
                }
            };
            r = r.with(name, spread).map_err(|e| vec_error(py, e))?;
        }
        let options = BatchOptions { max_episode_steps, autoreset: autoreset_mode, randomization: r, seed, threads };
        let batch = Batch::new(servo_vector::TruePlant, plants, configs, options).map_err(|e| vec_error(py, e))?;
        Ok(VectorCore { batch: Box::new(batch), net: None, randomize, seed })
    }

    /// Reset the sub-envs `mask` selects (all by default); returns every sub-env's observation.
    /// `seeds[i]` reseeds sub-env i first (None: continue its streams); `states` (n, 4) starts
    /// there instead of drawing.
    #[pyo3(signature = (seeds=None, states=None, mask=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seeds: Option<Vec<Option<u64>>>,
        states: Option<PyReadonlyArray2<'py, f64>>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.batch.len();
        let states: Option<Vec<State>> = match states {
            None => None,
            Some(s) => {
                let s = s.as_array();
                if s.shape() != [n, 4] {
                    return Err(PyValueError::new_err(format!(
                        "states must have shape ({n}, 4) [x m, x_dot m/s, theta rad, theta_dot rad/s], got {:?}",
                        s.shape()
                    )));
                }
                Some(s.rows().into_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect())
            }
        };
        let mask: Option<Vec<bool>> = mask.map(|m| m.as_array().to_vec());
        let request = Reset { mask: mask.as_deref(), seeds: seeds.as_deref(), states: states.as_deref() };
        let mut obs = vec![0.0f32; 4 * n];
        self.batch.reset(&request, &mut obs).map_err(|e| vec_error(py, e))?;
        Ok(Array2::from_shape_vec((n, 4), obs).expect("n * 4 values").into_pyarray(py))
    }

    /// Step every sub-env with its action; see the class docstring for what comes back.
    fn step<'py>(&mut self, py: Python<'py>, actions: &Bound<'py, PyAny>) -> PyResult<StepResult<'py>> {
        let n = self.batch.len();
        let actions = parse_actions(actions, n)?;
        let same_step = self.batch.autoreset() == Autoreset::SameStep;
        let obs = PyArray2::<f32>::zeros(py, [n, 4], false);
        let reward = PyArray1::<f64>::zeros(py, n, false);
        let terminated = PyArray1::<bool>::zeros(py, n, false);
        let truncated = PyArray1::<bool>::zeros(py, n, false);
        let voltage = PyArray1::<f64>::zeros(py, n, false);
        let time = PyArray1::<f64>::zeros(py, n, false);
        let finals = same_step.then(|| {
            (
                PyArray2::<f32>::zeros(py, [n, 4], false),
                PyArray1::<f64>::zeros(py, n, false),
                PyArray1::<f64>::zeros(py, n, false),
            )
        });
        {
            // SAFETY: every array was created above, is C-contiguous, and nothing else refers to
            // it yet, so these are the only views of their memory until `step` returns. (Skips
            // rust-numpy's dynamic borrow bookkeeping, a measurable part of a small step.)
            let fresh = |e| PyValueError::new_err(format!("internal: fresh array not contiguous ({e})"));
            let mut empty = ([0f32; 0], [0f64; 0], [0f64; 0]);
            let (final_obs, final_voltage, final_time): (&mut [f32], &mut [f64], &mut [f64]) = match &finals {
                Some((fo, fv, ft)) => unsafe {
                    (
                        fo.as_slice_mut().map_err(fresh)?,
                        fv.as_slice_mut().map_err(fresh)?,
                        ft.as_slice_mut().map_err(fresh)?,
                    )
                },
                None => (&mut empty.0, &mut empty.1, &mut empty.2),
            };
            let out = unsafe {
                StepOut {
                    obs: obs.as_slice_mut().map_err(fresh)?,
                    reward: reward.as_slice_mut().map_err(fresh)?,
                    terminated: terminated.as_slice_mut().map_err(fresh)?,
                    truncated: truncated.as_slice_mut().map_err(fresh)?,
                    voltage: voltage.as_slice_mut().map_err(fresh)?,
                    time: time.as_slice_mut().map_err(fresh)?,
                    final_obs,
                    final_voltage,
                    final_time,
                }
            };
            let batch = &mut self.batch;
            py.detach(|| batch.step(&actions, out)).map_err(|e| vec_error(py, e))?;
        }
        let (fo, fv, ft) = match finals {
            Some((fo, fv, ft)) => (Some(fo), Some(fv), Some(ft)),
            None => (None, None, None),
        };
        Ok((obs, reward, terminated, truncated, voltage, time, fo, fv, ft))
    }

    /// Every sub-env's observation (float32 (n, 4), fresh).
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.batch.len();
        let mut obs = vec![0.0f32; 4 * n];
        self.batch.observe(&mut obs).map_err(|e| vec_error(py, e))?;
        Ok(Array2::from_shape_vec((n, 4), obs).expect("n * 4 values").into_pyarray(py))
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.batch.len()
    }

    /// The exact states (float64 (n, 4), a copy).
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let (n, l) = (self.batch.len(), self.batch.state_len());
        Array2::from_shape_vec((n, l), self.batch.states().to_vec()).expect("n * state_len").into_pyarray(py)
    }

    /// Physical parameters in use, (n, 14) in `param_info()` order (randomised ones as drawn);
    /// None for a learned model.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.param_table(py, |i| self.batch.params(i))
    }

    /// Parameters as constructed (what randomisation draws around), (n, 14); None for a learned model.
    #[getter]
    fn nominal_params<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.param_table(py, |i| self.batch.nominal_params(i))
    }

    /// The last step's refusals (a learned model leaving its domain; those sub-envs were
    /// truncated): `[(index, why), ...]`, or None when there were none.
    fn out_of_domain(&self) -> Option<Vec<(usize, String)>> {
        self.batch
            .any_refused()
            .then(|| (0..self.batch.len()).filter_map(|i| self.batch.refusal(i).map(|w| (i, w))).collect())
    }

    /// The batch of a trained NARX surrogate (`ServoPendulumSurrogate-v0`'s vector form): one
    /// network, limits, LSVF gain (4,) or None, reward and domain margin for all sub-envs.
    #[staticmethod]
    #[pyo3(signature = (
        net, num_envs, domain_margin, config=None, max_episode_steps=BatchOptions::default().max_episode_steps,
        autoreset=None, seed=0, threads=0
    ))]
    #[allow(clippy::too_many_arguments)]
    fn surrogate(
        py: Python<'_>,
        net: Bound<'_, NarxNet>,
        num_envs: usize,
        domain_margin: f64,
        config: Option<PyRef<'_, PyEnvConfig>>,
        max_episode_steps: Option<u64>,
        autoreset: Option<&str>,
        seed: u64,
        threads: usize,
    ) -> PyResult<Self> {
        let surrogate = servo_surrogate::Surrogate::new(net.get().model.clone(), domain_margin)
            .map_err(|e| PyValueError::new_err(e.0))?;
        // The model steps once per period: `substeps` is not used.
        let config = EnvConfig { substeps: 1, ..env_config(config) };
        let options = BatchOptions {
            max_episode_steps,
            autoreset: parse_autoreset(autoreset)?,
            randomization: Randomization::new(),
            seed,
            threads,
        };
        let batch =
            Batch::learned(std::sync::Arc::new(surrogate), num_envs, config, options).map_err(|e| vec_error(py, e))?;
        Ok(VectorCore { batch: Box::new(batch), net: Some((net.unbind(), domain_margin)), randomize: Vec::new(), seed })
    }

    /// True for a learned model's batch (made by `VectorCore.surrogate`).
    #[getter]
    fn is_surrogate(&self) -> bool {
        self.net.is_some()
    }

    /// Simulated time since each sub-env's reset [s], (n,).
    #[getter]
    fn times<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        Array1::from_iter((0..self.batch.len()).map(|i| self.batch.time(i))).into_pyarray(py)
    }

    /// Steps since each sub-env's reset, (n,).
    #[getter]
    fn steps<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u64>> {
        Array1::from_iter((0..self.batch.len()).map(|i| self.batch.steps(i))).into_pyarray(py)
    }

    /// Voltage applied over each sub-env's last step [V] (0 after a reset), (n,).
    #[getter]
    fn last_voltages<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        Array1::from_iter((0..self.batch.len()).map(|i| self.batch.last_voltage(i))).into_pyarray(py)
    }

    /// Sub-envs whose last step ended their episode (autoreset pending, or refused when disabled), (n,).
    #[getter]
    fn ended<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        Array1::from_iter((0..self.batch.len()).map(|i| self.batch.phase(i) == Phase::Ended)).into_pyarray(py)
    }

    /// Sub-envs never reset, (n,).
    #[getter]
    fn needs_reset<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        Array1::from_iter((0..self.batch.len()).map(|i| self.batch.phase(i) == Phase::NeedsReset)).into_pyarray(py)
    }

    #[getter]
    fn dt(&self) -> f64 {
        self.batch.config(0).dt
    }

    #[getter]
    fn substeps(&self) -> u32 {
        self.batch.config(0).substeps
    }

    #[getter]
    fn max_voltage(&self) -> f64 {
        self.batch.config(0).max_voltage
    }

    #[getter]
    fn x_limit(&self) -> f64 {
        self.batch.config(0).x_limit
    }

    #[getter]
    fn theta_limit(&self) -> f64 {
        self.batch.config(0).theta_limit
    }

    #[getter]
    fn reward(&self) -> &'static str {
        self.batch.config(0).reward.name()
    }

    /// LSVF gains (n, 4), or None without the inner loop.
    #[getter]
    fn gains<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        let n = self.batch.len();
        self.batch.config(0).controller?;
        let flat: Vec<f64> =
            (0..n).flat_map(|i| self.batch.config(i).controller.expect("all sub-envs share the loop")).collect();
        Some(Array2::from_shape_vec((n, 4), flat).expect("n * 4").into_pyarray(py))
    }

    #[getter]
    fn autoreset(&self) -> &'static str {
        self.batch.autoreset().name()
    }

    #[getter]
    fn max_episode_steps(&self) -> Option<u64> {
        self.batch.max_episode_steps()
    }

    #[getter]
    fn randomize(&self) -> Vec<(String, String, f64, f64)> {
        self.randomize.clone()
    }

    /// Worker threads for batches of at least `parallel_min` sub-envs (settable; 0 = one per core).
    #[getter]
    fn threads(&self) -> usize {
        self.batch.threads()
    }

    #[setter]
    fn set_threads(&mut self, threads: usize) {
        self.batch.set_threads(threads);
    }

    /// Smallest batch stepped on several threads (settable; default `PARALLEL_MIN_ENVS`).
    #[getter]
    fn parallel_min(&self) -> usize {
        self.batch.parallel_min()
    }

    #[setter]
    fn set_parallel_min(&mut self, n: usize) {
        self.batch.set_parallel_min(n);
    }

    /// Pickling: rebuild from the configuration, then restore states, counters and generators.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>, Bound<'py, PyDict>)> {
        let py = slf.py();
        let this = slf.borrow();
        let b = &this.batch;
        // The rules all sub-envs share; a true plant's gains travel per sub-env beside them.
        let shared = PyEnvConfig { inner: EnvConfig { controller: None, ..*b.config(0) } };
        let options = (b.max_episode_steps(), b.autoreset().name(), this.seed, b.threads());
        if let Some((net, margin)) = &this.net {
            let config = PyEnvConfig { inner: *b.config(0) };
            let (steps, autoreset, seed, threads) = options;
            let args = (net.bind(py).clone(), b.len(), *margin, config, steps, autoreset, seed, threads);
            let rebuild = slf.get_type().getattr(intern!(py, "surrogate"))?;
            return Ok((rebuild, args.into_pyobject(py)?, this.snapshot_dict(py)?));
        }
        let (steps, autoreset, seed, threads) = options;
        let args =
            (this.nominal_params(py), shared, this.gains(py), steps, autoreset, this.randomize.clone(), seed, threads)
                .into_pyobject(py)?;
        Ok((slf.get_type().into_any(), args, this.snapshot_dict(py)?))
    }

    fn __setstate__(&mut self, py: Python<'_>, state: &Bound<'_, PyDict>) -> PyResult<()> {
        let snap = self.snapshot_from(state)?;
        self.batch.restore(&snap).map_err(|e| vec_error(py, e))?;
        if let Some(p) = state.get_item("parallel_min")? {
            self.batch.set_parallel_min(p.extract()?);
        }
        Ok(())
    }

    fn __repr__(&self) -> String {
        let c = self.batch.config(0);
        format!(
            "VectorCore(num_envs={}, dt={}, substeps={}, max_voltage={}, reward={:?}, lsvf={}, autoreset={:?}, randomized={})",
            self.batch.len(),
            c.dt,
            c.substeps,
            c.max_voltage,
            c.reward.name(),
            c.controller.is_some(),
            self.batch.autoreset().name(),
            self.randomize.iter().map(|r| r.0.as_str()).collect::<Vec<_>>().join(",")
        )
    }
}

impl VectorCore {
    fn param_table<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(usize) -> Option<Params>,
    ) -> Option<Bound<'py, PyArray2<f64>>> {
        let n = self.batch.len();
        let rows: Option<Vec<[f64; 14]>> = (0..n).map(|i| f(i).map(|p| params_row(&p))).collect();
        let flat: Vec<f64> = rows?.concat();
        Some(Array2::from_shape_vec((n, PARAM_INFO.len()), flat).expect("n * 14").into_pyarray(py))
    }

    fn snapshot_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.batch.snapshot();
        let n = self.batch.len();
        let d = PyDict::new(py);
        d.set_item("states", s.states.into_pyarray(py))?;
        d.set_item("times", s.times.into_pyarray(py))?;
        d.set_item("steps", s.steps.into_pyarray(py))?;
        d.set_item("phases", s.phases.iter().map(|&p| phase_code(p)).collect::<Vec<u8>>().into_pyarray(py))?;
        d.set_item("last_voltages", s.last_voltages.into_pyarray(py))?;
        // A learned model has no parameters: then the snapshot has none.
        if let Some(rows) = s.params.iter().map(|p| p.map(|p| params_row(&p))).collect::<Option<Vec<_>>>() {
            d.set_item("params", Array2::from_shape_vec((n, 14), rows.concat()).expect("n * 14").into_pyarray(py))?;
        }
        let split = |v: u128| [(v >> 64) as u64, v as u64];
        let pcg: Vec<u64> = s.start_rngs.iter().flat_map(|&(st, inc)| [split(st), split(inc)].concat()).collect();
        d.set_item("start_rngs", Array2::from_shape_vec((n, 4), pcg).expect("n * 4").into_pyarray(py))?;
        // Every sub-env has a parameter generator when randomising, none otherwise.
        let pos: Vec<ChaChaPosition> = s.param_rngs.into_iter().flatten().collect();
        if pos.len() == n {
            let seeds: Vec<u8> = pos.iter().flat_map(|p| p.seed).collect();
            d.set_item("param_rng_seeds", Array2::from_shape_vec((n, 32), seeds).expect("n * 32").into_pyarray(py))?;
            d.set_item("param_rng_streams", pos.iter().map(|p| p.stream).collect::<Vec<u64>>().into_pyarray(py))?;
            let words: Vec<u64> = pos.iter().flat_map(|p| split(p.word_pos)).collect();
            d.set_item("param_rng_words", Array2::from_shape_vec((n, 2), words).expect("n * 2").into_pyarray(py))?;
        }
        d.set_item("parallel_min", self.batch.parallel_min())?;
        Ok(d)
    }

    fn snapshot_from(&self, d: &Bound<'_, PyDict>) -> PyResult<Snapshot> {
        let get = |k: &str| -> PyResult<Bound<'_, PyAny>> {
            d.get_item(k)?.ok_or_else(|| PyValueError::new_err(format!("VectorCore state lacks {k:?}")))
        };
        let join = |hi: u64, lo: u64| ((hi as u128) << 64) | lo as u128;
        let params = match d.get_item("params")? {
            None => vec![None; self.batch.len()],
            Some(table) => {
                let table: PyReadonlyArray2<'_, f64> = table.extract()?;
                table
                    .as_array()
                    .rows()
                    .into_iter()
                    .map(|r| params_from_row(&r.to_vec()).map(Some))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(errors::param)?
            }
        };
        let pcg: PyReadonlyArray2<'_, u64> = get("start_rngs")?.extract()?;
        let start_rngs = pcg.as_array().rows().into_iter().map(|r| (join(r[0], r[1]), join(r[2], r[3]))).collect();
        let n = self.batch.len();
        let param_rngs = match d.get_item("param_rng_seeds")? {
            None => vec![None; n],
            Some(seeds) => {
                let seeds: PyReadonlyArray2<'_, u8> = seeds.extract()?;
                let streams: Vec<u64> = get("param_rng_streams")?.extract()?;
                let words: PyReadonlyArray2<'_, u64> = get("param_rng_words")?.extract()?;
                let (seeds, words) = (seeds.as_array(), words.as_array());
                if seeds.shape() != [n, 32] || words.shape() != [n, 2] || streams.len() != n {
                    return Err(PyValueError::new_err("VectorCore state: parameter generators do not match num_envs"));
                }
                (0..n)
                    .map(|i| {
                        Some(ChaChaPosition {
                            seed: std::array::from_fn(|j| seeds[[i, j]]),
                            stream: streams[i],
                            word_pos: join(words[[i, 0]], words[[i, 1]]),
                        })
                    })
                    .collect()
            }
        };
        let phases: Vec<u8> = get("phases")?.extract()?;
        Ok(Snapshot {
            states: get("states")?.extract()?,
            times: get("times")?.extract()?,
            steps: get("steps")?.extract()?,
            phases: phases.into_iter().map(phase_from).collect::<PyResult<_>>()?,
            last_voltages: get("last_voltages")?.extract()?,
            params,
            start_rngs,
            param_rngs,
        })
    }
}
