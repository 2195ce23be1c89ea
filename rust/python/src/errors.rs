use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use servo_control::ControlError;
use servo_env::EnvError;
use servo_plant::ParamError;

pyo3::create_exception!(
    servo_pendulum._native,
    ParameterError,
    PyValueError,
    "A physical parameter is unknown or out of range; the message names it."
);
pyo3::create_exception!(
    servo_pendulum._native,
    ControlDesignError,
    PyValueError,
    "An LSVF gain could not be designed (bad poles or weights, uncontrollable plant)."
);

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("ParameterError", m.py().get_type::<ParameterError>())?;
    m.add("ControlDesignError", m.py().get_type::<ControlDesignError>())?;
    Ok(())
}

pub fn param(e: ParamError) -> PyErr {
    ParameterError::new_err(e.to_string())
}

pub fn control(e: ControlError) -> PyErr {
    ControlDesignError::new_err(e.to_string())
}

pub fn env(e: EnvError) -> PyErr {
    PyValueError::new_err(e.to_string())
}
