//! The one place Rust errors become Python exceptions: every core crate's error enum onto the
//! classes of `servo_pendulum.errors` (all `ServoPendulumError`s, hence `ValueError`s), raised
//! as `cls(message, field)` so that `err.field` names what was wrong. A step before the first
//! reset is Gymnasium's `ResetNeeded`, its own contract.

use pyo3::exceptions::{PySystemExit, PyValueError};
use pyo3::intern;
use pyo3::prelude::*;
use servo_control::ControlError;
use servo_env::EnvError;
use servo_lm::LmError;
use servo_narx::NarxError;
use servo_plant::ParamError;
use servo_surrogate::SurrogateError;
use servo_vector::VecError;

pyo3::import_exception!(servo_pendulum.errors, ParameterError);
pyo3::import_exception!(servo_pendulum.errors, ControlDesignError);
pyo3::import_exception!(servo_pendulum.errors, ConfigError);
pyo3::import_exception!(servo_pendulum.errors, DataError);
pyo3::import_exception!(servo_pendulum.errors, ModelFormatError);
pyo3::import_exception!(servo_pendulum.errors, TrainingError);
pyo3::import_exception!(servo_pendulum.errors, EnvStateError);
pyo3::import_exception!(servo_pendulum.errors, InternalError);

/// Which Python class an error becomes.
#[derive(Clone, Copy)]
enum Class {
    Parameter,
    ControlDesign,
    Config,
    Data,
    ModelFormat,
    Training,
    EnvState,
    ResetNeeded,
}

fn raise(class: Class, field: &str, message: String) -> PyErr {
    let args = (message, field.to_owned());
    match class {
        Class::Parameter => ParameterError::new_err(args),
        Class::ControlDesign => ControlDesignError::new_err(args),
        Class::Config => ConfigError::new_err(args),
        Class::Data => DataError::new_err(args),
        Class::ModelFormat => ModelFormatError::new_err(args),
        Class::Training => TrainingError::new_err(args),
        Class::EnvState => EnvStateError::new_err(args),
        Class::ResetNeeded => reset_needed(args.0),
    }
}

/// Gymnasium's `ResetNeeded` (a `ValueError` naming the reset if Gymnasium cannot be imported).
fn reset_needed(message: String) -> PyErr {
    Python::attach(|py| {
        let class = py.import(intern!(py, "gymnasium.error")).and_then(|m| m.getattr(intern!(py, "ResetNeeded")));
        match class.and_then(|cls| cls.call1((message.as_str(),))) {
            Ok(err) => PyErr::from_value(err),
            Err(_) => PyValueError::new_err(message),
        }
    })
}

fn env_class(e: &EnvError) -> Class {
    match e {
        EnvError::OutOfRange { .. }
        | EnvError::StateSetting { .. }
        | EnvError::NonFiniteGain(_)
        | EnvError::Stiff { .. }
        | EnvError::Unknown { .. } => Class::Config,
        // A restored rig state is episode state; every other rig error is a setting.
        EnvError::Rig(servo_env::RigError::SnapshotLength { .. } | servo_env::RigError::SnapshotNotFinite) => {
            Class::EnvState
        }
        EnvError::Rig(servo_env::RigError::Param { .. }) => Class::Parameter,
        EnvError::Rig(_) => Class::Config,
        EnvError::NonFiniteAction(_)
        | EnvError::NonFiniteState(_)
        | EnvError::StateLength { .. }
        | EnvError::NonFiniteTime(_) => Class::EnvState,
        EnvError::NeedsReset => Class::ResetNeeded,
    }
}

fn lm_class(e: &LmError) -> Class {
    match e {
        LmError::Option { .. } | LmError::Unknown { .. } | LmError::SlowDamping { .. } => Class::Config,
        LmError::StartLength { .. } | LmError::NoErrors | LmError::NonFiniteStart { .. } => Class::Training,
    }
}

fn narx_class(e: &NarxError) -> Class {
    match e {
        NarxError::Data { .. } => Class::Data,
        NarxError::Option { .. } | NarxError::Unknown { .. } => Class::Config,
        NarxError::Inconsistent { .. } => Class::ModelFormat,
        NarxError::Training(e) => lm_class(e),
    }
}

fn surrogate_class(e: &SurrogateError) -> Class {
    match e {
        SurrogateError::Inconsistent(_) | SurrogateError::NotThePlant { .. } | SurrogateError::StartBox { .. } => {
            Class::ModelFormat
        }
        SurrogateError::Margin(_) | SurrogateError::UncertaintyLimit(_) => Class::Config,
        SurrogateError::History { .. } => Class::Data,
        SurrogateError::StartOutside(_) => Class::EnvState,
        SurrogateError::Env(e) => env_class(e),
    }
}

fn vector_class(e: &VecError) -> Class {
    match e {
        VecError::Param(_) | VecError::Randomization { .. } => Class::Parameter,
        VecError::Config { error, .. } => env_class(error),
        VecError::Length { .. } => Class::Data,
        VecError::Empty | VecError::SeedOverflow { .. } | VecError::Unsupported(_) | VecError::Unknown { .. } => {
            Class::Config
        }
        VecError::NonFiniteAction { .. }
        | VecError::NonFiniteState { .. }
        | VecError::Ended { .. }
        | VecError::BadStart { .. }
        | VecError::Snapshot(_) => Class::EnvState,
        VecError::NeedsReset { .. } => Class::ResetNeeded,
        VecError::Surrogate(e) => surrogate_class(e),
        VecError::Rig(e) => env_class(&EnvError::Rig(e.clone())),
        _ => Class::Config,
    }
}

pub fn param(e: ParamError) -> PyErr {
    raise(Class::Parameter, e.field(), e.to_string())
}

pub fn control(e: ControlError) -> PyErr {
    raise(Class::ControlDesign, e.field(), e.to_string())
}

pub fn env(e: EnvError) -> PyErr {
    raise(env_class(&e), e.field(), e.to_string())
}

pub fn lm(e: LmError) -> PyErr {
    raise(lm_class(&e), e.field(), e.to_string())
}

pub fn narx(e: NarxError) -> PyErr {
    raise(narx_class(&e), e.field(), e.to_string())
}

pub fn surrogate(e: SurrogateError) -> PyErr {
    raise(surrogate_class(&e), e.field(), e.to_string())
}

pub fn vector(e: VecError) -> PyErr {
    raise(vector_class(&e), e.field(), e.to_string())
}

/// A physical parameter the binding could not convert (not a number, an unknown preset).
pub fn parameter(field: &str, message: String) -> PyErr {
    raise(Class::Parameter, field, message)
}

/// A design argument the binding checks itself (the shape of `Q`).
pub fn control_design(field: &str, message: String) -> PyErr {
    raise(Class::ControlDesign, field, message)
}

/// An argument array of the wrong shape or dtype, or with non-finite values.
pub fn data(field: &str, message: String) -> PyErr {
    raise(Class::Data, field, message)
}

/// A pickled state the binding cannot read back.
pub fn state(field: &str, message: String) -> PyErr {
    raise(Class::EnvState, field, message)
}

/// A saved model the binding cannot read back.
pub fn model(field: &str, message: String) -> PyErr {
    raise(Class::ModelFormat, field, message)
}

/// An option the binding converts itself (a duration to a whole number of steps).
pub fn config(field: &str, message: String) -> PyErr {
    raise(Class::Config, field, message)
}

/// A caught Rust panic as `InternalError` (a `ServoPendulumError` and a `RuntimeError`), not
/// pyo3's `PanicException`, which derives from `BaseException` and so escapes `except
/// Exception`. `catch_unwind` at the entry points rather than a panic hook: a hook runs before
/// the unwinding and cannot choose the exception pyo3 raises; the default hook still prints
/// where the panic happened, for a bug report.
fn panicked(payload: Box<dyn std::any::Any + Send>) -> PyErr {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".to_owned());
    InternalError::new_err((
        format!("internal error in the Rust core (please report it): {what}; the object called may be inconsistent"),
        "panic".to_owned(),
    ))
}

/// `work()` with a panic inside it turned into `InternalError` (the GIL held).
pub fn catch<T>(work: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(work)).unwrap_or_else(|p| Err(panicked(p)))
}

/// `work()` with the GIL released and a panic inside it turned into `InternalError`.
pub fn detach<T: Send>(py: Python<'_>, work: impl FnOnce() -> T + Send) -> PyResult<T> {
    py.detach(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(work))).map_err(panicked)
}

/// Panic with `message` inside [`detach`], for the test that a panic reaches Python as
/// `InternalError` (no other entry point panics on purpose).
#[pyfunction]
pub fn _panic_for_tests(py: Python<'_>, message: String) -> PyResult<()> {
    detach::<()>(py, move || panic!("{message}"))
}

/// The interpreter is exiting and a long call (in a daemon thread) stops: `SystemExit`, which
/// a thread's excepthook passes over in silence.
pub fn shutting_down() -> PyErr {
    PySystemExit::new_err("servo_pendulum: the interpreter is exiting; the call was stopped")
}

/// An option enum from its name, by the core crate's `FromStr` (`"alive".parse::<Reward>()`).
pub fn parse<T: std::str::FromStr>(name: &str, to_py: fn(T::Err) -> PyErr) -> PyResult<T> {
    name.parse().map_err(to_py)
}
