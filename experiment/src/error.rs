//! Configuration errors that say where and what.
//!
//! A user with a bad experiment file needs three things: which file, which key, and what was
//! expected there. Parse errors (syntax, unknown keys, wrong types or units) stop at the first
//! one, as serde does; semantic problems found by [`crate::Experiment::check`] are collected so
//! that one run of `ncs validate` lists them all.

use std::fmt;
use std::path::PathBuf;

/// The sysexits code for a configuration error (`EX_CONFIG`), used by every binary that reads
/// an experiment file, as ntpd-rs does.
pub const EXIT_CONFIG: i32 = 78;

/// One semantic problem in an otherwise well-formed file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Dotted key path, e.g. `clock.reference`.
    pub key: String,
    /// What the key must hold.
    pub expected: String,
    /// What it holds (empty when `expected` already says it all, as a parse message does).
    pub found: String,
    /// The 1-based line of the key in the file, when known.
    pub line: Option<usize>,
}

impl Problem {
    /// A problem at `key`: expected `expected`, found `found`.
    pub fn new(
        key: impl Into<String>,
        expected: impl Into<String>,
        found: impl fmt::Display,
    ) -> Self {
        Problem {
            key: key.into(),
            expected: expected.into(),
            found: found.to_string(),
            line: None,
        }
    }

    /// A problem at `key` said in one sentence (`message` names the value and what was
    /// expected).
    pub fn message(key: impl Into<String>, message: impl Into<String>) -> Self {
        Problem {
            key: key.into(),
            expected: message.into(),
            found: String::new(),
            line: None,
        }
    }

    /// The same problem at `line` of the file.
    pub fn at_line(mut self, line: Option<usize>) -> Self {
        self.line = line;
        self
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(line) = self.line {
            write!(f, "line {line}: ")?;
        }
        if self.key.is_empty() {
            write!(f, "{}", self.expected)?;
        } else {
            if self.found.is_empty() && self.expected.starts_with(&self.key) {
                // The message names its key itself.
                return write!(f, "{}", self.expected);
            }
            write!(f, "key `{}`: ", self.key)?;
            if self.found.is_empty() {
                write!(f, "{}", self.expected)?;
            } else {
                write!(f, "expected {}, found {}", self.expected, self.found)?;
            }
        }
        Ok(())
    }
}

/// Why an experiment file was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{}: cannot read the experiment file: {source}", file.display())]
    Read {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or a value does not fit its key (type, unit, unknown key).
    #[error("{}{}: {}{message}", file.display(), position(*line, *column), key_prefix(key))]
    Parse {
        /// The file.
        file: PathBuf,
        /// Dotted path of the offending key, when known.
        key: Option<String>,
        /// What went wrong and what was expected.
        message: String,
        /// 1-based line, when known.
        line: Option<usize>,
        /// 1-based column, when known.
        column: Option<usize>,
    },
    /// The file parsed, but some values are inconsistent or out of range.
    #[error("{}: {} problem(s):\n{}", file.display(), problems.len(), list(problems))]
    Invalid {
        /// The file.
        file: PathBuf,
        /// Every problem found.
        problems: Vec<Problem>,
    },
}

impl ConfigError {
    /// The same error without line and column: for a file rewritten by overrides, whose
    /// positions would point into text the user never wrote.
    pub fn without_positions(self) -> Self {
        match self {
            ConfigError::Parse {
                file, key, message, ..
            } => ConfigError::Parse {
                file,
                key,
                message,
                line: None,
                column: None,
            },
            ConfigError::Invalid { file, problems } => ConfigError::Invalid {
                file,
                problems: problems.into_iter().map(|p| p.at_line(None)).collect(),
            },
            other => other,
        }
    }

    /// The process exit code for this error (always [`EXIT_CONFIG`]).
    pub fn exit_code(&self) -> i32 {
        EXIT_CONFIG
    }
}

fn position(line: Option<usize>, column: Option<usize>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!(":{l}:{c}"),
        (Some(l), None) => format!(":{l}"),
        _ => String::new(),
    }
}

fn key_prefix(key: &Option<String>) -> String {
    match key {
        Some(k) if !k.is_empty() && k != "." => format!("key `{k}`: "),
        _ => String::new(),
    }
}

fn list(problems: &[Problem]) -> String {
    problems
        .iter()
        .map(|p| format!("  - {p}"))
        .collect::<Vec<_>>()
        .join("\n")
}
