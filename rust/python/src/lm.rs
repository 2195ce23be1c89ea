use crate::config::PyTrainlmOptions;
use crate::errors;
use crate::exit::LongCall;
use nalgebra::{DMatrix, DVector};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use servo_lm::{ClosureProblem, EpochRecord, Observer, Options, TrainError};

/// The records of a training run as a dict of lists (epoch, perf, vperf, tperf, mu, gradient, val_fail).
pub fn history_dict<'py>(py: Python<'py>, history: &[servo_lm::EpochRecord]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("epoch", history.iter().map(|r| r.epoch).collect::<Vec<_>>())?;
    d.set_item("perf", history.iter().map(|r| r.perf).collect::<Vec<_>>())?;
    d.set_item("vperf", history.iter().map(|r| r.vperf).collect::<Vec<_>>())?;
    d.set_item("tperf", history.iter().map(|r| r.tperf).collect::<Vec<_>>())?;
    d.set_item("mu", history.iter().map(|r| r.mu).collect::<Vec<_>>())?;
    d.set_item("gradient", history.iter().map(|r| r.gradient).collect::<Vec<_>>())?;
    d.set_item("val_fail", history.iter().map(|r| r.val_fail).collect::<Vec<_>>())?;
    Ok(d)
}

/// `fun`'s residuals (`what`: "fun(x0)" or "fun(x)", for messages) as a vector.
fn vector_from(py: Python<'_>, value: &Bound<'_, PyAny>, what: &str) -> PyResult<DVector<f64>> {
    let numpy = py.import(intern!(py, "numpy"))?;
    let arr = numpy.call_method1(intern!(py, "asarray"), (value, intern!(py, "float64")))?;
    let arr = arr
        .cast::<numpy::PyArrayDyn<f64>>()
        .map_err(|_| errors::data("fun", format!("{what} must be an array of floats")))?;
    if arr.ndim() != 1 {
        return Err(errors::data("fun", format!("{what} must be 1-D, got shape {:?}", arr.shape())));
    }
    Ok(DVector::from_iterator(arr.len(), arr.readonly().as_array().iter().copied()))
}

fn matrix_from(py: Python<'_>, value: &Bound<'_, PyAny>, rows: usize, cols: usize) -> PyResult<DMatrix<f64>> {
    let numpy = py.import(intern!(py, "numpy"))?;
    let arr = numpy.call_method1(intern!(py, "asarray"), (value, intern!(py, "float64")))?;
    let arr = arr
        .cast::<numpy::PyArrayDyn<f64>>()
        .map_err(|_| errors::data("jac", "jac must return an array of floats".into()))?;
    if arr.shape() != [rows, cols] {
        return Err(errors::data("jac", format!("jac must return shape ({rows}, {cols}), got {:?}", arr.shape())));
    }
    let view = arr.readonly();
    let a = view.as_array();
    Ok(DMatrix::from_fn(rows, cols, |i, j| a[[i, j]]))
}

/// Checks for Ctrl-C (and interpreter exit) after each epoch and before each retry of the inner
/// loop, which can run long without calling `fun` (a singular step is rejected unevaluated).
struct Signals<'a, 'py> {
    py: Python<'py>,
    call: &'a LongCall,
    error: Option<PyErr>,
}

impl Signals<'_, '_> {
    fn go_on(&mut self) -> bool {
        match self.call.check().and_then(|()| self.py.check_signals()) {
            Ok(()) => true,
            Err(e) => {
                self.error = Some(e);
                false
            }
        }
    }
}

impl Observer for Signals<'_, '_> {
    fn epoch(&mut self, _: &EpochRecord) -> bool {
        self.go_on()
    }

    fn retry(&mut self, _: f64) -> bool {
        self.go_on()
    }
}

/// trainlm on `min ||fun(x)||^2` with `options` (a `TrainlmOptions`; its `epochs` bounds the
/// iterations, its `time` the wall clock [s], its `max_fail` is not used). Returns a dict: x, sse, stop_reason,
/// message, n_iter, history. The GIL stays held (`fun` is Python); Ctrl-C raises
/// `KeyboardInterrupt`, checked between trials as well as inside `fun`.
#[pyfunction]
#[pyo3(signature = (fun, x0, jac=None, options=None))]
pub fn least_squares<'py>(
    py: Python<'py>,
    fun: Bound<'py, PyAny>,
    x0: Vec<f64>,
    jac: Option<Bound<'py, PyAny>>,
    options: Option<PyRef<'py, PyTrainlmOptions>>,
) -> PyResult<Bound<'py, PyDict>> {
    // No validation data: the damping schedule, the goal, the epochs and the clock apply.
    let given = options.map_or_else(Options::default, |o| o.inner);
    let options = Options { max_fail: Options::default().max_fail, ..given };
    options.validate().map_err(errors::lm)?;
    if x0.iter().any(|v| !v.is_finite()) {
        return Err(errors::data("x0", "x0 must be finite".into()));
    }
    let call = LongCall::start(py)?;
    let n = x0.len();
    let r0 = vector_from(py, &fun.call1((PyArray1::from_slice(py, &x0),))?, "fun(x0)")?;
    let m = r0.len();
    if m == 0 {
        return Err(errors::data("fun", "fun(x0) returned no residuals".into()));
    }
    let residuals = |x: &DVector<f64>| -> PyResult<DVector<f64>> {
        call.check()?;
        let r = vector_from(py, &fun.call1((PyArray1::from_slice(py, x.as_slice()),))?, "fun(x)")?;
        if r.len() != m {
            return Err(errors::data("fun", format!("fun returned {} residuals, {m} at x0", r.len())));
        }
        Ok(r)
    };
    let mut problem = ClosureProblem::new(n, m, residuals);
    if let Some(jac) = &jac {
        problem = problem.with_jacobian(move |x: &DVector<f64>| -> PyResult<DMatrix<f64>> {
            matrix_from(py, &jac.call1((PyArray1::from_slice(py, x.as_slice()),))?, m, n)
        });
    }
    let mut signals = Signals { py, call: &call, error: None };
    let trained = errors::catch(|| Ok(servo_lm::train(&mut problem, DVector::from_vec(x0), &options, &mut signals)))?;
    if let Some(e) = signals.error {
        return Err(e);
    }
    let training = trained.map_err(|e| match e {
        TrainError::Problem(err) => err,
        TrainError::Invalid(e) => errors::lm(e),
    })?;
    let out = PyDict::new(py);
    out.set_item("x", PyArray1::from_slice(py, training.x.as_slice()))?;
    out.set_item("sse", training.best_perf * m as f64)?;
    out.set_item("m", m)?;
    out.set_item("stop_reason", training.stop_reason.code())?;
    out.set_item("message", training.stop_reason.to_string())?;
    out.set_item("n_iter", training.history.len() - 1)?;
    out.set_item("history", history_dict(py, &training.history)?)?;
    Ok(out)
}
