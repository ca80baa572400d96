//! The one place where core errors become Python exceptions.
//!
//! The exception classes live in `eal.errors` (pure Python, so that `InputError` can subclass
//! both `EalError` and `ValueError`); they are imported once and cached.

use eal_core::EalError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyType;

static INPUT_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static PLANNING_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();
static EAL_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

fn class<'py>(
    py: Python<'py>,
    cell: &'static PyOnceLock<Py<PyType>>,
    name: &str,
) -> PyResult<Bound<'py, PyType>> {
    cell.import(py, "eal.errors", name).cloned()
}

fn raise(
    py: Python<'_>,
    cell: &'static PyOnceLock<Py<PyType>>,
    name: &str,
    message: String,
) -> PyErr {
    match class(py, cell, name) {
        Ok(t) => PyErr::from_type(t, message),
        Err(e) => e,
    }
}

/// `eal.InputError(message, argument)`: the argument's name is the exception's `argument`.
fn raise_input(py: Python<'_>, message: String, argument: Option<String>) -> PyErr {
    match class(py, &INPUT_ERROR, "InputError") {
        Ok(t) => PyErr::from_type(t, (message, argument)),
        Err(e) => e,
    }
}

/// `eal.InputError` (an `eal.EalError` and a `ValueError`) with `message`, which the binding
/// writes as `"argument: what is wrong"`: the part before the first `": "` (when it is one
/// word, such as `values[0]`) is the exception's `argument`.
pub fn input_error(py: Python<'_>, message: impl Into<String>) -> PyErr {
    let message = message.into();
    let argument = message
        .split_once(": ")
        .map(|(head, _)| head)
        .filter(|head| !head.is_empty() && !head.contains(' '))
        .map(str::to_string);
    raise_input(py, message, argument)
}

/// Maps a core error to its Python exception.
pub fn to_py(py: Python<'_>, err: EalError) -> PyErr {
    match err {
        EalError::InvalidInput { ref argument, .. } => {
            let argument = Some(argument.clone()).filter(|a| !a.is_empty());
            raise_input(py, err.to_string(), argument)
        }
        EalError::Planning(_) => raise(py, &PLANNING_ERROR, "PlanningError", err.to_string()),
    }
}

/// Runs a kernel without the GIL; a panic becomes `eal.EalError` instead of crossing into Python.
pub fn run_detached<T: Send>(
    py: Python<'_>,
    kernel: impl FnOnce() -> eal_core::Result<T> + Send,
) -> PyResult<T> {
    let outcome = py.detach(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(kernel)));
    match outcome {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(err)) => Err(to_py(py, err)),
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(raise(
                py,
                &EAL_ERROR,
                "EalError",
                format!("internal error in eal's Rust core (please report it): {what}"),
            ))
        }
    }
}
