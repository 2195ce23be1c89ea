use crate::config::{env_config, PyEnvConfig};
use crate::env::{observation, parse_action, pcg64, replay};
use crate::errors;
use crate::narx::NarxNet;
use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use pyo3::{intern, IntoPyObjectExt};
use servo_plant::State;
use servo_surrogate::{Ensemble, Surrogate, SurrogateEnvCore};
use std::sync::Arc;

/// The native core of `ServoPendulumSurrogate-v0`: a NARX model in free run with the true env's
/// saturation, LSVF option, termination and rewards.
///
/// `step` returns the Gymnasium tuple `(obs float32 (4,), reward float, terminated bool,
/// truncated bool, info)`; `truncated` is True only when the step left the model's domain, which
/// `info["out_of_domain"]` then explains (the step is refused: state and time unchanged, reward 0).
/// Given several networks (an ensemble), the state is their consensus, `info["uncertainty"]`
/// their disagreement, and a step above `uncertainty_limit` also truncates
/// (`info["too_uncertain"]` says so; the step did happen).
#[pyclass(module = "servo_pendulum._native", name = "SurrogateCore")]
pub struct SurrogateCore {
    core: SurrogateEnvCore,
    nets: Vec<Py<NarxNet>>,
    /// `nets` came as a list (pickled back as one).
    listed: bool,
}

#[pymethods]
impl SurrogateCore {
    /// `net`: one network, or a list of them (an ensemble's members). `config`'s `substeps` is
    /// not used (the model steps once per period); `domain_margin` is the fraction of each
    /// training span trusted beyond it; `portable_tanh` selects the vector env's `tanh` for the
    /// hidden layer (else `libm`'s); `uncertainty_limit` (a fraction of the training span) the
    /// ensemble disagreement that truncates an episode.
    #[new]
    #[pyo3(signature = (net, config, domain_margin, portable_tanh=false, uncertainty_limit=f64::INFINITY))]
    fn new(
        net: &Bound<'_, PyAny>,
        config: Option<PyRef<'_, PyEnvConfig>>,
        domain_margin: f64,
        portable_tanh: bool,
        uncertainty_limit: f64,
    ) -> PyResult<Self> {
        let (nets, listed): (Vec<Bound<'_, NarxNet>>, bool) = match net.cast::<NarxNet>() {
            Ok(one) => (vec![one.clone()], false),
            Err(_) => (
                net.extract().map_err(|_| errors::config("net", "net must be a NarxNet or a list of them".into()))?,
                true,
            ),
        };
        let members = nets
            .iter()
            .map(|n| Ok(Surrogate::new(n.get().model.clone(), domain_margin)?.with_portable_tanh(portable_tanh)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(errors::surrogate)?;
        let ensemble = Ensemble::new(members).map_err(errors::surrogate)?;
        let config = servo_env::EnvConfig { substeps: 1, ..env_config(config) };
        let core = SurrogateEnvCore::with_ensemble(Arc::new(ensemble), config, uncertainty_limit)
            .map_err(errors::surrogate)?;
        Ok(SurrogateCore { core, nets: nets.into_iter().map(Bound::unbind).collect(), listed })
    }

    /// Start an episode at `state` [x m, x_dot m/s, theta rad, theta_dot rad/s] (delay lines
    /// extrapolated back at its velocities); returns the observation. EnvStateError if it is not
    /// finite or outside the model's domain (the episode unchanged).
    fn reset<'py>(&mut self, py: Python<'py>, state: [f64; 4]) -> PyResult<Bound<'py, PyArray1<f32>>> {
        self.core.reset(state).map_err(errors::surrogate)?;
        Ok(observation(py, &state))
    }

    /// Start at a random state drawn in Rust from the PCG64 generator `(state, inc)` (the env's
    /// `np_random`), as `EnvCore.reset_random`; returns the observation and the new state.
    fn reset_random<'py>(
        &mut self,
        py: Python<'py>,
        rng_state: u128,
        rng_inc: u128,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, u128)> {
        let mut rng = pcg64(rng_state, rng_inc)?;
        let state = self.core.reset_random(&mut rng).map_err(errors::surrogate)?;
        Ok((observation(py, &state), rng.to_parts().0))
    }

    /// 64-bit outputs `reset_draws` takes (one per state).
    #[getter]
    fn start_draws(&self) -> usize {
        self.core.start_draws()
    }

    /// Start at a random state made from `draws`, the env's `np_random` outputs
    /// (`bit_generator.random_raw(start_draws)`), as `EnvCore.reset_draws`; returns the observation.
    fn reset_draws<'py>(
        &mut self,
        py: Python<'py>,
        draws: PyReadonlyArray1<'py, u64>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let mut rng = replay(&draws, self.core.start_draws())?;
        let state = self.core.reset_random(&mut rng).map_err(errors::surrogate)?;
        Ok(observation(py, &state))
    }

    /// Start from recorded data: `y` (history_len, 4) states, oldest first, the current one
    /// last; `u` (history_len - 1,) the voltages [V] applied between them.
    fn reset_history<'py>(
        &mut self,
        py: Python<'py>,
        y: PyReadonlyArray2<'py, f64>,
        u: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        if y.shape()[1] != 4 {
            return Err(errors::data("y", format!("history y must have 4 columns, got shape {:?}", y.shape())));
        }
        let rows: Vec<State> = y.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect();
        let volts: Vec<f64> = u.as_array().iter().copied().collect();
        self.core.reset_from_history(&rows, &volts).map_err(errors::surrogate)?;
        Ok(observation(py, &self.core.state()))
    }

    /// Apply `action` (voltage [V], or excitation added to the LSVF output) for one period.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, f64, bool, bool, Bound<'py, PyDict>)> {
        let voltage = parse_action(action)?;
        let t = errors::catch(|| self.core.step(voltage).map_err(errors::env))?;
        let info = PyDict::new(py);
        info.set_item(intern!(py, "voltage"), t.voltage)?;
        info.set_item(intern!(py, "time"), t.time)?;
        let mut truncated = match &t.out_of_domain {
            Some(exit) => {
                info.set_item(intern!(py, "out_of_domain"), exit.to_string())?;
                true
            }
            None => false,
        };
        if self.nets.len() > 1 {
            info.set_item(intern!(py, "uncertainty"), t.uncertainty)?;
        }
        if t.too_uncertain {
            let why = format!(
                "the ensemble's disagreement {:.4} is above the limit {} (fractions of the training span)",
                t.uncertainty,
                self.core.uncertainty_limit()
            );
            info.set_item(intern!(py, "too_uncertain"), why)?;
            truncated = true;
        }
        Ok((observation(py, &t.state), t.reward, t.terminated, truncated, info))
    }

    /// The observed state (float64, a fresh array).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.core.state())
    }

    /// The whole episode state: the observed state, then the normalised delay lines.
    #[getter]
    fn delay_lines<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.core.delay_lines())
    }

    /// Simulated time since reset [s].
    #[getter]
    fn time(&self) -> f64 {
        self.core.time()
    }

    #[getter]
    fn dt(&self) -> f64 {
        self.core.config().dt
    }

    #[getter]
    fn needs_reset(&self) -> bool {
        self.core.needs_reset()
    }

    /// States and voltages [V] `reset_history` needs.
    #[getter]
    fn history_len(&self) -> usize {
        self.core.surrogate().history_len()
    }

    /// The domain: `state_low`, `state_high` [m, m/s, rad, rad/s], `voltage_low`,
    /// `voltage_high` [V], `margin` (fraction of each training span added on both sides).
    #[getter]
    fn domain<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = self.core.surrogate().domain();
        let out = PyDict::new(py);
        out.set_item("state_low", PyArray1::from_slice(py, &d.state_low))?;
        out.set_item("state_high", PyArray1::from_slice(py, &d.state_high))?;
        out.set_item("voltage_low", d.voltage_low)?;
        out.set_item("voltage_high", d.voltage_high)?;
        out.set_item("margin", d.margin)?;
        Ok(out)
    }

    /// Networks stepped together (1 for a single model).
    #[getter]
    fn n_members(&self) -> usize {
        self.nets.len()
    }

    /// The disagreement that truncates an episode (a fraction of the training span; inf: never).
    #[getter]
    fn uncertainty_limit(&self) -> f64 {
        self.core.uncertainty_limit()
    }

    /// The hidden layer's `tanh` is the vector env's portable one (else `libm`'s).
    #[getter]
    fn portable_tanh(&self) -> bool {
        self.core.surrogate().portable_tanh()
    }

    /// `portable_tanh` under its earlier name (kept: the surrogate env's keyword contract).
    #[getter]
    fn portable_trig(&self) -> bool {
        self.portable_tanh()
    }

    /// The episode rules (a copy).
    #[getter]
    fn config(&self) -> PyEnvConfig {
        PyEnvConfig { inner: *self.core.config() }
    }

    /// The voltage [V] the amplifier would apply for `action` in the current state.
    fn applied_voltage(&self, action: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self.core.config().applied_voltage(&self.core.state(), parse_action(action)?))
    }

    /// Pickling: the network travels with the env; then the delay lines, time and reset flag.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let this = slf.borrow();
        let nets: Vec<Bound<'py, NarxNet>> = this.nets.iter().map(|n| n.bind(py).clone()).collect();
        let net = if this.listed { nets.into_bound_py_any(py)? } else { nets[0].clone().into_any() };
        let args = PyTuple::new(
            py,
            [
                net,
                this.config().into_bound_py_any(py)?,
                this.core.surrogate().domain().margin.into_bound_py_any(py)?,
                this.core.surrogate().portable_tanh().into_bound_py_any(py)?,
                this.core.uncertainty_limit().into_bound_py_any(py)?,
            ],
        )?;
        let state = (this.core.delay_lines().to_vec(), this.core.time(), this.core.needs_reset()).into_pyobject(py)?;
        Ok((slf.get_type().into_any(), args, state))
    }

    fn __setstate__(&mut self, state: (Vec<f64>, f64, bool)) -> PyResult<()> {
        let (lines, time, needs_reset) = state;
        self.core.restore(&lines, time, needs_reset).map_err(errors::surrogate)
    }

    fn __repr__(&self) -> String {
        let c = self.core.config();
        let net = &self.core.surrogate().model().network;
        format!(
            "SurrogateCore(members={}, hidden={}, dt={}, max_voltage={}, reward={:?}, lsvf={})",
            self.nets.len(),
            net.hidden,
            c.dt,
            c.max_voltage,
            c.reward.name(),
            c.controller.is_some()
        )
    }
}
