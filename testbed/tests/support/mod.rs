//! Test support shared by the testbed's integration tests: the repository's configs, scratch
//! run directories, and a reader for the run directory's trace CSVs (the nodes write no
//! quoting, so splitting on commas is the format).
#![allow(dead_code)] // each test file uses its own part of it

use std::path::{Path, PathBuf};

/// `configs/NAME` of the repository.
pub fn config_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("configs")
        .join(name)
}

/// A fresh run directory named after `prefix`, removed when the returned `TempDir` drops (also
/// when a test fails).
pub fn out_dir(prefix: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("{prefix}-"))
        .tempdir()
        .unwrap()
}

/// Every file of a run directory, by name, with its bytes, in name order.
pub fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.file_type().unwrap().is_file())
        .map(|e| {
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    out.sort();
    out
}

/// A trace CSV as rows of text cells under named columns.
pub struct Csv {
    /// The column names.
    pub header: Vec<String>,
    /// The rows' cells.
    pub rows: Vec<Vec<String>>,
}

impl Csv {
    /// Reads `path` (a missing or empty file fails the test, naming it).
    pub fn read(path: &Path) -> Csv {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut lines = text.lines();
        let header = lines
            .next()
            .unwrap_or_else(|| panic!("{}: empty", path.display()))
            .split(',')
            // A labelled column (`y_true0:x-position[mm]`) goes by its name (`y_true0`).
            .map(|h| h.split(':').next().unwrap_or(h).to_owned())
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(str::to_owned).collect())
            .collect();
        Csv { header, rows }
    }

    /// The index of column `name` (fails the test if there is none).
    pub fn index(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.header))
    }

    /// The cell of column `name` in `row`.
    pub fn get<'a>(&self, row: &'a [String], name: &str) -> &'a str {
        &row[self.index(name)]
    }

    /// The column as text.
    pub fn text(&self, name: &str) -> Vec<String> {
        let i = self.index(name);
        self.rows
            .iter()
            .map(|r| r.get(i).cloned().unwrap_or_default())
            .collect()
    }

    /// The column as numbers (`None` for empty cells).
    pub fn column(&self, name: &str) -> Vec<Option<f64>> {
        let i = self.index(name);
        self.rows
            .iter()
            .map(|r| r.get(i).and_then(|v| v.parse().ok()))
            .collect()
    }
}
