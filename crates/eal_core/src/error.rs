//! The one error type of the core. `eal_py::error` maps each variant to a Python exception.

use thiserror::Error;

/// Everything that can go wrong in a kernel.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EalError {
    /// The caller passed a bad value: wrong shape, out of range, NaN, ...
    /// `argument` names the parameter, `message` says what is wrong with it.
    #[error("invalid {argument}: {message}")]
    InvalidInput { argument: String, message: String },
    /// The input was valid but no plan exists (no candidate is reachable from the start).
    #[error("planning failed: {0}")]
    Planning(String),
}

impl EalError {
    /// Shorthand for [`EalError::InvalidInput`].
    pub fn invalid(argument: impl Into<String>, message: impl Into<String>) -> Self {
        EalError::InvalidInput {
            argument: argument.into(),
            message: message.into(),
        }
    }
}

/// `Result` with [`EalError`].
pub type Result<T> = std::result::Result<T, EalError>;
