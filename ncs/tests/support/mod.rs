//! Test support shared by the integration tests that run the daemons and the launch scripts:
//! where the repository and this build's binaries are, scratch directories that go away with
//! the test, a guard for a running script, and a reader for the nodes' trace CSVs.
//!
//! A launch script stops every daemon it started when it gets SIGTERM (its trap), but a test
//! that fails half-way must still send that signal: [`Script`] does it on drop, then kills the
//! script if its trap has not ended it within 10 s, so that no process outlives the test.
#![allow(dead_code)] // each test file uses its own part of it

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use tempfile::TempDir;

/// The repository's root (the workspace).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_owned()
}

/// The directory of this build's binaries (`ncs`, the daemons and `clocksync`: cargo builds
/// every binary of the package before its integration tests).
pub fn bin_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_BIN_EXE_ncs"))
        .parent()
        .unwrap()
        .to_owned();
    assert_eq!(
        Path::new(env!("CARGO_BIN_EXE_clocksync")).parent(),
        Some(dir.as_path()),
        "clocksync is built beside ncs"
    );
    dir
}

/// A fresh directory named `prefix`…, removed when the returned `TempDir` drops (also when
/// the test fails), unless `NCS_KEEP_TEST_DIRS` is set: then it stays for a look at the run.
pub fn scratch_dir(prefix: &str) -> TempDir {
    let mut dir = tempfile::Builder::new().prefix(prefix).tempdir().unwrap();
    if std::env::var_os("NCS_KEEP_TEST_DIRS").is_some() {
        dir.disable_cleanup(true);
        eprintln!("NCS_KEEP_TEST_DIRS: keeping {}", dir.path().display());
    }
    dir
}

/// A running launch script, stopped when dropped.
pub struct Script(Option<Child>);

impl Script {
    /// Starts `command`.
    pub fn spawn(command: &mut Command) -> Self {
        Self(Some(command.spawn().unwrap()))
    }

    /// The child process (while the guard holds it).
    pub fn child(&mut self) -> &mut Child {
        self.0.as_mut().unwrap()
    }

    /// Its output, once it has ended; the guard has nothing left to stop.
    pub fn output(mut self) -> Output {
        self.0.take().unwrap().wait_with_output().unwrap()
    }
}

impl Drop for Script {
    fn drop(&mut self) {
        let Some(child) = self.0.as_mut() else { return };
        if matches!(child.try_wait(), Ok(None)) {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            let deadline = Instant::now() + Duration::from_secs(10);
            while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = child.kill();
        }
        let _ = child.wait();
    }
}

/// A trace CSV as rows of text cells under named columns. The nodes write no quoting; empty
/// lines and `#` comment lines are skipped.
pub struct Csv {
    /// The column names.
    pub header: Vec<String>,
    /// The rows' cells.
    pub rows: Vec<Vec<String>>,
}

impl Csv {
    /// Reads `path`; a missing or empty file fails the test, naming it.
    pub fn read(path: &Path) -> Csv {
        Self::try_read(path).unwrap_or_else(|| panic!("{}: missing or empty", path.display()))
    }

    /// Reads `path`, `None` if it is missing or has no header.
    pub fn try_read(path: &Path) -> Option<Csv> {
        let text = std::fs::read_to_string(path).ok()?;
        let mut lines = text
            .lines()
            .filter(|l| !l.is_empty() && !l.starts_with('#'));
        // A labelled column (`y_true0:x-position[mm]`) goes by its name (`y_true0`).
        let header = lines
            .next()?
            .split(',')
            .map(|h| h.split(':').next().unwrap_or(h).to_owned())
            .collect();
        let rows = lines
            .map(|l| l.split(',').map(str::to_owned).collect())
            .collect();
        Some(Csv { header, rows })
    }

    /// The index of column `name` (fails the test if there is none).
    pub fn column(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.header))
    }

    /// The cell of column `name` in `row`.
    pub fn get<'a>(&self, row: &'a [String], name: &str) -> &'a str {
        &row[self.column(name)]
    }
}
