//! Test support shared by the integration tests that run the launch scripts.
//!
//! A launch script stops every daemon it started when it gets SIGTERM (its trap), but a test
//! that fails half-way must still send that signal: [`Script`] does it on drop, then kills the
//! script if its trap has not ended it within 10 s, so that no process outlives the test.
#![allow(dead_code)] // each test file uses its own part of it

use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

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
