//! Why a report could not be built: every error names the file, and the line when the problem
//! is inside one, so a user can open the trace at the right place.

use std::path::PathBuf;

/// Why [`super::build`] (or a sweep) failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// A file the report cannot do without is not in the run directory.
    #[error("{}: missing (needed for {needed_for})", file.display())]
    Missing {
        /// The file that should be there.
        file: PathBuf,
        /// What it is needed for.
        needed_for: &'static str,
    },
    /// A file exists but cannot be read.
    #[error("{}: cannot read: {source}", file.display())]
    Read {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A CSV or JSON file has a bad header, row or value.
    #[error("{}:{line}: {message}", file.display())]
    Malformed {
        /// The file.
        file: PathBuf,
        /// 1-based line (the header is line 1).
        line: usize,
        /// What is wrong there.
        message: String,
    },
    /// A sweep's grid, seeds, overrides or figure are not valid (they may come from the
    /// command line, so no line is cited).
    #[error("{}: {message}", file.display())]
    Sweep {
        /// The sweep (or experiment) file.
        file: PathBuf,
        /// What is wrong and what was expected.
        message: String,
    },
    /// The run's `experiment.toml` is not a valid experiment.
    #[error("{}", .0)]
    Experiment(#[from] ncs_experiment::ConfigError),
    /// The traces do not overlap: nothing to evaluate.
    #[error("{}: {message}", dir.display())]
    NoData {
        /// The run directory.
        dir: PathBuf,
        /// What is missing.
        message: String,
    },
    /// An output file could not be written.
    #[error("{}: cannot write: {message}", file.display())]
    Write {
        /// The file.
        file: PathBuf,
        /// Why.
        message: String,
    },
}

impl ReportError {
    pub(crate) fn malformed(
        file: &std::path::Path,
        line: usize,
        message: impl Into<String>,
    ) -> Self {
        ReportError::Malformed {
            file: file.to_owned(),
            line,
            message: message.into(),
        }
    }

    pub(crate) fn write(file: &std::path::Path, message: impl std::fmt::Display) -> Self {
        ReportError::Write {
            file: file.to_owned(),
            message: message.to_string(),
        }
    }
}
