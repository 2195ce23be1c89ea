use crate::{errors, params::plant_from};
use nalgebra::Matrix4;
use num_complex::Complex64;
use numpy::{ndarray::Array2, IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn matrix_to_py<'py>(py: Python<'py>, m: &Matrix4<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((4, 4), |(i, j)| m[(i, j)]).into_pyarray(py)
}

/// `(A (4, 4), B (4, 1))` of the plant linearised at upright.
#[pyfunction]
pub fn linearize<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyDict>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
    let (a, b) = servo_control::linearize(&plant_from(params)?);
    let b = Array2::from_shape_fn((4, 1), |(i, _)| b[i]).into_pyarray(py);
    Ok((matrix_to_py(py, &a), b))
}

/// Pole-placement LSVF gain `K` (4,) for `V = -K s`.
#[pyfunction]
pub fn place_poles<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyDict>,
    poles: Vec<Complex64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (a, b) = servo_control::linearize(&plant_from(params)?);
    let k = servo_control::place_poles(&a, &b, &poles).map_err(errors::control)?;
    Ok(PyArray1::from_slice(py, k.as_slice()))
}

/// LQR LSVF gain `K` (4,) for weights `Q` (4, 4) on the state and `R` on the voltage.
#[pyfunction]
pub fn lqr_gain<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyDict>,
    q: PyReadonlyArray2<'py, f64>,
    r: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let q = q.as_array();
    if q.shape() != [4, 4] {
        return Err(errors::control_design("Q", format!("Q must have shape (4, 4), got {:?}", q.shape())));
    }
    let q = Matrix4::from_fn(|i, j| q[(i, j)]);
    let (a, b) = servo_control::linearize(&plant_from(params)?);
    let k = servo_control::lqr(&a, &b, &q, r).map_err(errors::control)?;
    Ok(PyArray1::from_slice(py, k.as_slice()))
}

/// Time derivative of the state (4,) under `voltage` [V].
#[pyfunction]
pub fn derivative<'py>(
    py: Python<'py>,
    params: &Bound<'py, PyDict>,
    state: [f64; 4],
    voltage: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let d = plant_from(params)?.derivative(&state, voltage);
    Ok(PyArray1::from_slice(py, &d))
}

/// Total mechanical energy [J] of a state.
#[pyfunction]
pub fn energy(params: &Bound<'_, PyDict>, state: [f64; 4]) -> PyResult<f64> {
    Ok(plant_from(params)?.energy(&state))
}
