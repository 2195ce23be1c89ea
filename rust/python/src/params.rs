use crate::errors;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use servo_plant::{Bound as ParamBound, Params, Plant, PARAM_INFO, PRESETS};

/// `{preset name: {"params": {...}, "max_voltage": V, "x_limit": m}}`.
#[pyfunction]
pub fn presets(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let out = PyDict::new(py);
    for p in PRESETS.iter() {
        let entry = PyDict::new(py);
        entry.set_item("params", params_dict(py, &p.params)?)?;
        entry.set_item("max_voltage", p.max_voltage)?;
        entry.set_item("x_limit", p.x_limit)?;
        out.set_item(p.name, entry)?;
    }
    Ok(out)
}

/// `[(name, description, unit, "positive" | "non-negative"), ...]` in table order.
#[pyfunction]
pub fn param_info() -> Vec<(&'static str, &'static str, &'static str, &'static str)> {
    PARAM_INFO
        .iter()
        .map(|p| {
            let bound = match p.bound {
                ParamBound::Positive => "positive",
                ParamBound::NonNegative => "non-negative",
            };
            (p.name, p.description, p.unit, bound)
        })
        .collect()
}

/// The preset's parameters with `overrides` applied, validated; raises `ParameterError`.
#[pyfunction]
#[pyo3(signature = (preset, overrides=None))]
pub fn resolve_params<'py>(
    py: Python<'py>,
    preset: &str,
    overrides: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let params = build(preset, overrides)?;
    params_dict(py, &params)
}

/// Derived coefficients: `alpha` [N/V], `beta` [N s/m], `Jr` [kg].
#[pyfunction]
pub fn derived<'py>(py: Python<'py>, params: &Bound<'py, PyDict>) -> PyResult<Bound<'py, PyDict>> {
    let plant = plant_from(params)?;
    let out = PyDict::new(py);
    out.set_item("alpha", plant.alpha)?;
    out.set_item("beta", plant.beta)?;
    out.set_item("Jr", plant.reflected_inertia)?;
    Ok(out)
}

pub fn params_dict<'py>(py: Python<'py>, params: &Params) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, value) in params.to_vec() {
        d.set_item(name, value)?;
    }
    Ok(d)
}

/// Start from the named preset and apply `overrides`.
pub fn build(preset: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Params> {
    let base = servo_plant::preset(preset).ok_or_else(|| {
        let names: Vec<&str> = PRESETS.iter().map(|p| p.name).collect();
        errors::parameter("preset", format!("unknown preset `{preset}`; known presets: {}", names.join(", ")))
    })?;
    let mut params = base.params;
    if let Some(overrides) = overrides {
        apply(&mut params, overrides)?;
    }
    Ok(params)
}

/// A full parameter dict (as `params_dict` writes it) back into `Params`; missing names keep the
/// paper's values, unknown ones are errors.
pub fn plant_from(params: &Bound<'_, PyDict>) -> PyResult<Plant> {
    let mut p = Params::PAPER;
    apply(&mut p, params)?;
    Plant::new(p).map_err(errors::param)
}

fn apply(params: &mut Params, overrides: &Bound<'_, PyDict>) -> PyResult<()> {
    for (key, value) in overrides.iter() {
        let name: String = key.extract()?;
        let value: f64 = value
            .extract()
            .map_err(|_| errors::parameter(&name, format!("parameter `{name}` must be a number, got {value}")))?;
        params.set(&name, value).map_err(errors::param)?;
    }
    Ok(())
}
