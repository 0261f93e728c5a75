//! Errors found while building a model from its parameters, and the row-matrix reader that
//! reports them: below every model module, which all use them.

use nalgebra::DMatrix;
use ncs_protocol::time::TimeDelta;

use crate::discretise::DiscretisationError;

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

/// Why a state-space model is malformed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StateSpaceError {
    /// `A` has no rows.
    #[error("the model has no states")]
    NoStates,
    /// `B` has no columns or `C` no rows.
    #[error("the model has no {0}")]
    NoSignals(&'static str),
    /// The rows of a matrix differ in length.
    #[error("matrix {matrix}: row {row} has {got} entries, row 0 has {expected}")]
    RaggedRows {
        /// Which matrix.
        matrix: &'static str,
        /// The row.
        row: usize,
        /// Its length.
        got: usize,
        /// The first row's length.
        expected: usize,
    },
    /// A matrix has the wrong shape for the others.
    #[error("matrix {matrix} is {rows}x{cols}, expected {expected_rows}x{expected_cols}")]
    DimensionMismatch {
        /// Which matrix.
        matrix: &'static str,
        /// Its rows.
        rows: usize,
        /// Its columns.
        cols: usize,
        /// Rows expected.
        expected_rows: usize,
        /// Columns expected.
        expected_cols: usize,
    },
    /// A matrix entry is NaN or infinite.
    #[error("matrix {matrix} entry ({row}, {col}) is not finite")]
    NonFinite {
        /// Which matrix.
        matrix: &'static str,
        /// Row.
        row: usize,
        /// Column.
        col: usize,
    },
    /// The discrete sample period is not positive.
    #[error("sample period must be positive, got {0:?}")]
    InvalidPeriod(TimeDelta),
}

/// Build a matrix from rows, checking they are all the same length.
pub fn matrix_from_rows(
    name: &'static str,
    rows: &[Vec<f64>],
) -> Result<DMatrix<f64>, StateSpaceError> {
    let cols = rows.first().map_or(0, Vec::len);
    for (row, r) in rows.iter().enumerate() {
        if r.len() != cols {
            return Err(StateSpaceError::RaggedRows {
                matrix: name,
                row,
                got: r.len(),
                expected: cols,
            });
        }
    }
    Ok(DMatrix::from_fn(rows.len(), cols, |i, j| rows[i][j]))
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
