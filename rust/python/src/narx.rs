use crate::config::{PyFitOptions, PyRefineOptions};
use crate::errors;
use crate::exit::LongCall;
use crate::lm::history_dict;
use numpy::{
    ndarray::{Array2, Array3},
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyKeyboardInterrupt;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use servo_lm::EpochRecord;
use servo_narx::{
    BatchOptions, ClosedLoop, Episode, Lags, MapMinMax, NarxModel, Network, RefineEpisode, Rollouts, Signal, Tanh,
};
use std::borrow::Cow;

fn signal(a: &PyReadonlyArray2<'_, f64>) -> Signal {
    let cols = a.shape()[1].max(1);
    Signal::new(a.as_array().iter().copied().collect(), cols)
}

fn to_py<'py>(py: Python<'py>, s: Signal) -> Bound<'py, PyArray2<f64>> {
    let rows = s.rows();
    Array2::from_shape_vec((rows, s.cols), s.data).expect("rows x cols").into_pyarray(py)
}

/// The LSVF of a closed-loop run: `gain` (n_u, n_y) checked against the model.
fn closed_loop(m: &NarxModel, gain: &PyReadonlyArray2<'_, f64>, max_input: f64) -> PyResult<ClosedLoop> {
    if gain.shape() != [m.n_inputs, m.n_outputs] {
        let (rows, cols) = (m.n_inputs, m.n_outputs);
        return Err(errors::data("gain", format!("gain must have shape ({rows}, {cols}), got {:?}", gain.shape())));
    }
    if gain.as_array().iter().any(|v| !v.is_finite()) {
        return Err(errors::data("gain", "gain contains NaN or infinite values".into()));
    }
    // The saturation clamps to [-max_input, max_input]: NaN or a negative limit would panic there.
    if max_input.is_nan() || max_input < 0.0 {
        return Err(errors::config("max_input", format!("max_input must be >= 0 [V] (may be inf), got {max_input}")));
    }
    Ok(ClosedLoop { gain: gain.as_array().iter().copied().collect(), max_input })
}

/// `a` (the argument `field`, `what` in messages) has `cols` columns and is finite.
fn check_cols(field: &str, what: &str, a: &PyReadonlyArray2<'_, f64>, cols: usize) -> PyResult<()> {
    if a.shape()[1] != cols {
        return Err(errors::data(field, format!("{what} must have {cols} columns, got shape {:?}", a.shape())));
    }
    if a.as_array().iter().any(|v| !v.is_finite()) {
        return Err(errors::data(field, format!("{what} contains NaN or infinite values")));
    }
    Ok(())
}

/// A `(B, T, n)` array's values in C order: borrowed when contiguous, else copied.
fn values<'a>(a: &'a PyReadonlyArray3<'_, f64>) -> Cow<'a, [f64]> {
    match a.as_slice() {
        Ok(s) => Cow::Borrowed(s),
        Err(_) => Cow::Owned(a.as_array().iter().copied().collect()),
    }
}

fn rollouts_to_py<'py>(py: Python<'py>, r: Rollouts) -> Bound<'py, PyArray3<f64>> {
    Array3::from_shape_vec((r.batch, r.steps, r.cols), r.data).expect("batch x steps x cols").into_pyarray(py)
}

/// `a` is `(batch, >= min_rows, cols)` and finite.
fn check_batch(what: &str, a: &PyReadonlyArray3<'_, f64>, batch: usize, cols: usize, min_rows: usize) -> PyResult<()> {
    let shape = a.shape();
    if shape[0] != batch || shape[2] != cols || shape[1] < min_rows {
        return Err(errors::data(
            what,
            format!("{what} must have shape ({batch}, T, {cols}) with T >= {min_rows}, got {shape:?}"),
        ));
    }
    if a.as_array().iter().any(|v| !v.is_finite()) {
        return Err(errors::data(what, format!("{what} contains NaN or infinite values")));
    }
    Ok(())
}

fn parse_tanh(tanh: &str) -> PyResult<Tanh> {
    errors::parse(tanh, errors::narx)
}

/// A trained NARX network (the Rust `servo_narx::NarxModel`). Immutable; pickles by state.
#[pyclass(module = "servo_pendulum._native", name = "NarxNet", frozen)]
pub struct NarxNet {
    pub(crate) model: NarxModel,
}

#[pymethods]
impl NarxNet {
    /// Train on episodes `[(u (T, n_u), y (T, n_y)), ...]` with `options` (a `FitOptions`).
    /// Returns `(net, training dict)`. Runs with the GIL released; `progress(epoch, perf, vperf,
    /// mu, gradient, val_fail)` is called after each epoch (return False to stop); Ctrl-C stops
    /// with the best weights so far.
    #[staticmethod]
    #[pyo3(signature = (episodes, options, progress=None))]
    fn fit<'py>(
        py: Python<'py>,
        episodes: Vec<(PyReadonlyArray2<'py, f64>, PyReadonlyArray2<'py, f64>)>,
        options: PyRef<'py, PyFitOptions>,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<(NarxNet, Bound<'py, PyDict>)> {
        let call = LongCall::start(py)?; // until the result is built (see `exit`)
        let eps: Vec<Episode> = episodes.iter().map(|(u, y)| Episode { u: signal(u), y: signal(y) }).collect();
        let options = options.inner.clone();
        let (result, interrupted) =
            run_observed(py, &call, progress, |observer| NarxModel::fit(&eps, &options, observer))?;
        let fitted = result.map_err(errors::narx)?;
        let info = training_dict(py, &fitted.training, interrupted)?;
        info.set_item("counts", fitted.counts.to_vec())?;
        info.set_item(
            "validation_indices",
            PyArray1::from_slice(py, &fitted.validation_indices.iter().map(|&i| i as i64).collect::<Vec<_>>()),
        )?;
        info.set_item(
            "test_indices",
            PyArray1::from_slice(py, &fitted.test_indices.iter().map(|&i| i as i64).collect::<Vec<_>>()),
        )?;
        Ok((NarxNet { model: fitted.model }, info))
    }

    /// Refine by trainlm on the windowed free-run error (see `servo_narx::refine`) with
    /// `options` (a `RefineOptions`). `episodes`: `[(u, y, control), ...]` with `control` None
    /// (open loop) or `(gain (n_u, n_y), max_input, w (T, n_u))`. Returns `(refined net,
    /// training dict)`; progress and Ctrl-C as in `fit`.
    #[pyo3(signature = (episodes, options, progress=None))]
    fn refine<'py>(
        &self,
        py: Python<'py>,
        episodes: Vec<(
            PyReadonlyArray2<'py, f64>,
            PyReadonlyArray2<'py, f64>,
            Option<(PyReadonlyArray2<'py, f64>, f64, PyReadonlyArray2<'py, f64>)>,
        )>,
        options: PyRef<'py, PyRefineOptions>,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<(NarxNet, Bound<'py, PyDict>)> {
        let call = LongCall::start(py)?; // until the result is built (see `exit`)
        let m = &self.model;
        let mut eps = Vec::with_capacity(episodes.len());
        for (i, (u, y, control)) in episodes.iter().enumerate() {
            check_cols("episodes", &format!("episode {i}: u"), u, m.n_inputs)?;
            check_cols("episodes", &format!("episode {i}: y"), y, m.n_outputs)?;
            let control = match control {
                None => None,
                Some((gain, max_input, w)) => {
                    if gain.shape() != [m.n_inputs, m.n_outputs] {
                        let (rows, cols) = (m.n_inputs, m.n_outputs);
                        let why = format!("episode {i}: gain must have shape ({rows}, {cols}), got {:?}", gain.shape());
                        return Err(errors::data("gain", why));
                    }
                    check_cols("w", &format!("episode {i}: w"), w, m.n_inputs)?;
                    let gain = gain.as_array().iter().copied().collect();
                    Some((ClosedLoop { gain, max_input: *max_input }, signal(w)))
                }
            };
            eps.push(RefineEpisode { u: signal(u), y: signal(y), control });
        }
        let options = options.inner.clone();
        let (result, interrupted) = run_observed(py, &call, progress, |observer| m.refine(&eps, &options, observer))?;
        let refined = result.map_err(errors::narx)?;
        let info = training_dict(py, &refined.training, interrupted)?;
        info.set_item("windows", refined.windows.to_vec())?;
        info.set_item("holdout", refined.holdout.map(crate::config::holdout_name))?;
        Ok((NarxNet { model: refined.model }, info))
    }

    /// `dy(k)/dx(k)` of the one-step map in physical units at the regressor `x` (physical,
    /// regressor order): an `(n_outputs, n_regressors)` array.
    fn regressor_jacobian<'py>(&self, py: Python<'py>, x: Vec<f64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let r = self.model.network.n_in;
        if x.len() != r || x.iter().any(|v| !v.is_finite()) {
            return Err(errors::data("x", format!("x must be {r} finite numbers (one per regressor)")));
        }
        let jac = self.model.regressor_jacobian(&x);
        Ok(to_py(py, Signal::new(jac, r)))
    }

    /// Rebuild from the parts `state()` returns; raises ModelFormatError naming any inconsistency.
    #[staticmethod]
    #[pyo3(signature = (input_lags, output_lags, n_inputs, hidden, weights, input_min, input_max, output_min, output_max, linear=false, increment=false))]
    #[allow(clippy::too_many_arguments)]
    fn from_parts(
        input_lags: usize,
        output_lags: Vec<usize>,
        n_inputs: usize,
        hidden: usize,
        weights: PyReadonlyArray1<'_, f64>,
        input_min: Vec<f64>,
        input_max: Vec<f64>,
        output_min: Vec<f64>,
        output_max: Vec<f64>,
        linear: bool,
        increment: bool,
    ) -> PyResult<NarxNet> {
        let lags = Lags { input: input_lags, output: output_lags };
        let n_outputs = lags.output.len();
        let n_in = lags
            .checked_n_regressors(n_inputs)
            .ok_or_else(|| errors::model("output_lags", "the lags' regressor count overflows".into()))?;
        let weights = nalgebra::DVector::from_iterator(weights.len(), weights.as_array().iter().copied());
        let model = NarxModel {
            n_inputs,
            n_outputs,
            input_map: MapMinMax { xmin: input_min, xmax: input_max },
            output_map: MapMinMax { xmin: output_min, xmax: output_max },
            network: Network { n_in, hidden, n_out: n_outputs, linear, weights },
            lags,
            increment,
        };
        model.validate().map_err(errors::narx)?;
        Ok(NarxNet { model })
    }

    /// Everything needed to rebuild the network (see `from_parts`).
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = &self.model;
        let d = PyDict::new(py);
        d.set_item("input_lags", m.lags.input)?;
        d.set_item("output_lags", m.lags.output.clone())?;
        d.set_item("n_inputs", m.n_inputs)?;
        d.set_item("hidden", m.network.hidden)?;
        d.set_item("weights", PyArray1::from_slice(py, m.network.weights.as_slice()))?;
        d.set_item("input_min", m.input_map.xmin.clone())?;
        d.set_item("input_max", m.input_map.xmax.clone())?;
        d.set_item("output_min", m.output_map.xmin.clone())?;
        d.set_item("output_max", m.output_map.xmax.clone())?;
        d.set_item("linear", m.network.linear)?;
        d.set_item("increment", m.increment)?;
        Ok(d)
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let rebuild = py.import("servo_pendulum._native")?.getattr("_narx_from_state")?;
        Ok((rebuild, (slf.get().state(py)?,)))
    }

    /// One-step predictions of `y[L:]`.
    fn predict<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray2<'py, f64>,
        y: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        check_cols("u", "u", &u, self.model.n_inputs)?;
        check_cols("y", "y", &y, self.model.n_outputs)?;
        let (u, y) = (signal(&u), signal(&y));
        Ok(to_py(py, errors::detach(py, || self.model.predict(&u, &y))?))
    }

    /// Free run of `y[L:]` driven by `u`, from the first L rows of `y_init`; with `bound`
    /// `(lo, hi)` (one value per output, lo < hi), every prediction clamped before it is fed back.
    #[pyo3(signature = (u, y_init, bound=None))]
    fn simulate<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray2<'py, f64>,
        y_init: PyReadonlyArray2<'py, f64>,
        bound: Option<(Vec<f64>, Vec<f64>)>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        check_cols("u", "u", &u, self.model.n_inputs)?;
        check_cols("y_init", "y_init", &y_init, self.model.n_outputs)?;
        let (u, y) = (signal(&u), signal(&y_init));
        match bound {
            None => Ok(to_py(py, errors::detach(py, || self.model.simulate(&u, &y))?)),
            Some((lo, hi)) => {
                let n = self.model.n_outputs;
                let ok = lo.len() == n && hi.len() == n && lo.iter().zip(&hi).all(|(a, b)| a < b);
                if !ok {
                    return Err(errors::data("bound", format!("bound must be (lo, hi), {n} numbers each, lo < hi")));
                }
                Ok(to_py(py, errors::detach(py, || self.model.simulate_bounded(&u, &y, &lo, &hi))?))
            }
        }
    }

    /// k-step-ahead predictions of `y[L + k - 1:]`.
    fn k_step<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray2<'py, f64>,
        y: PyReadonlyArray2<'py, f64>,
        k: usize,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        check_cols("u", "u", &u, self.model.n_inputs)?;
        check_cols("y", "y", &y, self.model.n_outputs)?;
        let (u, y) = (signal(&u), signal(&y));
        Ok(to_py(py, errors::detach(py, || self.model.k_step(&u, &y, k))?))
    }

    /// Closed-loop free run `u = sat(-K y_hat + w)`; returns `(y_hat[L:], u[L:])`.
    #[pyo3(signature = (w, y_init, u_init, gain, max_input, teacher=None))]
    #[allow(clippy::too_many_arguments)]
    fn simulate_closed_loop<'py>(
        &self,
        py: Python<'py>,
        w: PyReadonlyArray2<'py, f64>,
        y_init: PyReadonlyArray2<'py, f64>,
        u_init: PyReadonlyArray2<'py, f64>,
        gain: PyReadonlyArray2<'py, f64>,
        max_input: f64,
        teacher: Option<PyReadonlyArray2<'py, f64>>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
        let m = &self.model;
        check_cols("w", "w", &w, m.n_inputs)?;
        check_cols("y_init", "y_init", &y_init, m.n_outputs)?;
        check_cols("u_init", "u_init", &u_init, m.n_inputs)?;
        let control = closed_loop(m, &gain, max_input)?;
        let (w, yi, ui) = (signal(&w), signal(&y_init), signal(&u_init));
        let teacher = match &teacher {
            Some(t) => {
                check_cols("teacher", "teacher", t, m.n_outputs)?;
                Some(signal(t))
            }
            None => None,
        };
        let (y, u) = errors::detach(py, || m.simulate_closed_loop(&control, &w, &yi, &ui, teacher.as_ref()))?;
        Ok((to_py(py, y), to_py(py, u)))
    }

    /// Free runs of B rollouts at once (`servo_narx::NarxModel::simulate_many`): `u` (B, T, n_u),
    /// `y_init` (B, >= L, n_y); returns `y_hat[:, L:]`, (B, T - L, n_y). `tanh`: "portable" (bit
    /// for bit `simulate` with the portable tanh) or "libm" (bit for bit `simulate`).
    #[pyo3(signature = (u, y_init, tanh="portable"))]
    fn simulate_many<'py>(
        &self,
        py: Python<'py>,
        u: PyReadonlyArray3<'py, f64>,
        y_init: PyReadonlyArray3<'py, f64>,
        tanh: &str,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let m = &self.model;
        let batch = u.shape()[0];
        check_batch("u", &u, batch, m.n_inputs, 0)?;
        check_batch("y_init", &y_init, batch, m.n_outputs, m.max_lag())?;
        let options = BatchOptions { tanh: parse_tanh(tanh)?, ..BatchOptions::default() };
        let (u, y_init) = (values(&u), values(&y_init));
        let out = errors::detach(py, || m.simulate_many_with(&options, &u, &y_init, batch))?;
        Ok(rollouts_to_py(py, out.map_err(errors::narx)?))
    }

    /// Closed-loop free runs of B rollouts at once (`servo_narx::NarxModel::
    /// simulate_closed_loop_many`), `u = sat(-K y_hat + w)`: `w` (B, T, n_u), `y_init`
    /// (B, >= L, n_y), `u_init` (B, >= L, n_u), `gain` (n_u, n_y); returns `(y_hat[:, L:],
    /// u[:, L:])`. `tanh` as in `simulate_many`.
    #[pyo3(signature = (w, y_init, u_init, gain, max_input, tanh="portable"))]
    #[allow(clippy::too_many_arguments)]
    fn simulate_closed_loop_many<'py>(
        &self,
        py: Python<'py>,
        w: PyReadonlyArray3<'py, f64>,
        y_init: PyReadonlyArray3<'py, f64>,
        u_init: PyReadonlyArray3<'py, f64>,
        gain: PyReadonlyArray2<'py, f64>,
        max_input: f64,
        tanh: &str,
    ) -> PyResult<(Bound<'py, PyArray3<f64>>, Bound<'py, PyArray3<f64>>)> {
        let m = &self.model;
        let batch = w.shape()[0];
        check_batch("w", &w, batch, m.n_inputs, 0)?;
        check_batch("y_init", &y_init, batch, m.n_outputs, m.max_lag())?;
        check_batch("u_init", &u_init, batch, m.n_inputs, m.max_lag())?;
        let control = closed_loop(m, &gain, max_input)?;
        let options = BatchOptions { tanh: parse_tanh(tanh)?, ..BatchOptions::default() };
        let (w, y_init, u_init) = (values(&w), values(&y_init), values(&u_init));
        let out =
            errors::detach(py, || m.simulate_closed_loop_many_with(&options, &control, &w, &y_init, &u_init, batch))?;
        let (y, u) = out.map_err(errors::narx)?;
        Ok((rollouts_to_py(py, y), rollouts_to_py(py, u)))
    }

    #[getter]
    fn n_params(&self) -> usize {
        self.model.n_params()
    }

    #[getter]
    fn hidden(&self) -> usize {
        self.model.network.hidden
    }

    /// The network has a linear term in parallel with the tansig layer.
    #[getter]
    fn linear(&self) -> bool {
        self.model.network.linear
    }

    /// The network predicts the increment `y(k) - y(k-1)`.
    #[getter]
    fn increment(&self) -> bool {
        self.model.increment
    }

    #[getter]
    fn input_lags(&self) -> usize {
        self.model.lags.input
    }

    #[getter]
    fn output_lags(&self) -> Vec<usize> {
        self.model.lags.output.clone()
    }

    #[getter]
    fn max_lag(&self) -> usize {
        self.model.max_lag()
    }

    #[getter]
    fn n_inputs(&self) -> usize {
        self.model.n_inputs
    }

    #[getter]
    fn n_outputs(&self) -> usize {
        self.model.n_outputs
    }
}

/// Unpickling entry point for `NarxNet`.
#[pyfunction]
pub fn _narx_from_state(state: &Bound<'_, PyDict>) -> PyResult<NarxNet> {
    let get = |k: &str| -> PyResult<Bound<'_, PyAny>> {
        state.get_item(k)?.ok_or_else(|| errors::model(k, format!("NarxNet state lacks {k:?}")))
    };
    NarxNet::from_parts(
        get("input_lags")?.extract()?,
        get("output_lags")?.extract()?,
        get("n_inputs")?.extract()?,
        get("hidden")?.extract()?,
        get("weights")?.extract()?,
        get("input_min")?.extract()?,
        get("input_max")?.extract()?,
        get("output_min")?.extract()?,
        get("output_max")?.extract()?,
        state.get_item("linear")?.map_or(Ok(false), |v| v.extract())?,
        state.get_item("increment")?.map_or(Ok(false), |v| v.extract())?,
    )
}

/// What `run_observed` checks after each epoch and before each retry of trainlm's inner loop:
/// Ctrl-C, interpreter exit and (after an epoch) the progress callback.
struct Watch<'a> {
    call: &'a LongCall,
    progress: &'a Option<Py<PyAny>>,
    interrupted: &'a mut bool,
    callback_error: &'a mut Option<PyErr>,
}

impl Watch<'_> {
    /// Whether to go on after `outcome` (a signal check or the callback's answer).
    fn settle(&mut self, py: Python<'_>, outcome: PyResult<bool>) -> bool {
        match outcome {
            Ok(go_on) => go_on,
            Err(e) => {
                if e.is_instance_of::<PyKeyboardInterrupt>(py) {
                    *self.interrupted = true;
                } else {
                    *self.callback_error = Some(e);
                }
                false
            }
        }
    }
}

impl servo_lm::Observer for Watch<'_> {
    fn epoch(&mut self, rec: &EpochRecord) -> bool {
        // At exit, stop without attaching: the exit hook waits for this call to leave Rust.
        if self.call.should_stop() {
            *self.interrupted = true;
            return false;
        }
        Python::attach(|py| {
            let outcome = py.check_signals().and_then(|()| {
                let Some(cb) = self.progress else { return Ok(true) };
                let r = cb.call1(py, (rec.epoch, rec.perf, rec.vperf, rec.mu, rec.gradient, rec.val_fail))?;
                Ok(!matches!(r.extract::<bool>(py), Ok(false)))
            });
            self.settle(py, outcome)
        })
    }

    fn retry(&mut self, _mu: f64) -> bool {
        if self.call.should_stop() {
            *self.interrupted = true;
            return false;
        }
        Python::attach(|py| {
            let outcome = py.check_signals().map(|()| true);
            self.settle(py, outcome)
        })
    }
}

/// Run `work` with the GIL released, re-attaching after each epoch (and before each retry of
/// trainlm's inner loop) to check for Ctrl-C and, after an epoch, call `progress`. Returns the
/// result and whether Ctrl-C (or a KeyboardInterrupt from the callback, or interpreter exit)
/// stopped it; any other exception from the callback is returned as the error.
fn run_observed<T: Send>(
    py: Python<'_>,
    call: &LongCall,
    progress: Option<Py<PyAny>>,
    work: impl FnOnce(&mut dyn servo_lm::Observer) -> T + Send,
) -> PyResult<(T, bool)> {
    let mut interrupted = false;
    let mut callback_error: Option<PyErr> = None;
    let result = errors::detach(py, || {
        let mut observer =
            Watch { call, progress: &progress, interrupted: &mut interrupted, callback_error: &mut callback_error };
        work(&mut observer)
    })?;
    match callback_error {
        Some(e) => Err(e),
        None => Ok((result, interrupted)),
    }
}

fn training_dict<'py>(py: Python<'py>, t: &servo_lm::Training, interrupted: bool) -> PyResult<Bound<'py, PyDict>> {
    let info = PyDict::new(py);
    info.set_item("stop_reason", t.stop_reason.code())?;
    info.set_item("message", t.stop_reason.to_string())?;
    info.set_item("interrupted", interrupted)?;
    info.set_item("best_epoch", t.best_epoch)?;
    info.set_item("best_perf", t.best_perf)?;
    info.set_item("best_vperf", t.best_vperf)?;
    info.set_item("history", history_dict(py, &t.history)?)?;
    Ok(info)
}
