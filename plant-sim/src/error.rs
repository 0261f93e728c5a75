//! Errors found while building a model from its parameters.

use crate::discretise::DiscretisationError;
use crate::state_space::StateSpaceError;

/// A model could not be built from its configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// A parameter is outside its meaningful range.
    #[error("{name} must be {expected}, got {value}")]
    InvalidParameter {
        /// Kebab-case name of the parameter, as in the experiment file.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What is expected, e.g. "a positive number".
        expected: &'static str,
    },
    /// Speed scaling of a pole on the negative real axis (or at 0) has no meaning.
    #[error("pole-scale {scale} is undefined for the pole at {pole}")]
    PoleScaling {
        /// The scale asked for.
        scale: f64,
        /// The pole, formatted.
        pole: String,
    },
    /// A per-output list has the wrong length.
    #[error("{what} has {got} entries but the model has {expected}")]
    LengthMismatch {
        /// Which list.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The model's count.
        expected: usize,
    },
    /// An option that this model cannot honour.
    #[error("{what} is not supported by {model}")]
    NotSupported {
        /// The option, as in the experiment file.
        what: &'static str,
        /// The model that refuses it.
        model: &'static str,
    },
    /// A state-space model is malformed.
    #[error(transparent)]
    StateSpace(#[from] StateSpaceError),
    /// A continuous model could not be discretised.
    #[error(transparent)]
    Discretisation(#[from] DiscretisationError),
}

/// Check that `value` is finite and `> 0`.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64, ModelError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ModelError::InvalidParameter {
            name,
            value,
            expected: "a positive number",
        })
    }
}

/// Check that `value` is finite and `>= 0`.
pub(crate) fn non_negative(name: &'static str, value: f64) -> Result<f64, ModelError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(ModelError::InvalidParameter {
            name,
            value,
            expected: "a non-negative number",
        })
    }
}

/// Check that `value` is finite.
pub(crate) fn finite(name: &'static str, value: f64) -> Result<f64, ModelError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ModelError::InvalidParameter {
            name,
            value,
            expected: "a finite number",
        })
    }
}
