//! A daemon whose stderr fails keeps working: a log line that cannot be written is dropped
//! (and counted), never a panic. With `panic = "abort"` a panicking `eprintln!` would end the
//! process with SIGABRT; here each daemon meets a missing experiment file with its stderr a
//! pipe nobody reads (writes fail with EPIPE) and must still exit with its configuration
//! error's code.

use std::os::unix::process::ExitStatusExt;
use std::process::{Command, Stdio};

/// The sysexits code for a configuration error.
const EXIT_CONFIG: i32 = 78;

#[test]
fn every_daemon_exits_with_its_code_when_stderr_is_closed() {
    let scratch = tempfile::Builder::new()
        .prefix("ncs-closed-stderr-")
        .tempdir()
        .expect("scratch directory");
    let missing = scratch.path().join("missing.toml");
    let out = scratch.path().join("out");
    for bin in [
        env!("CARGO_BIN_EXE_sensor-node"),
        env!("CARGO_BIN_EXE_controller-node"),
        env!("CARGO_BIN_EXE_actuator-node"),
        env!("CARGO_BIN_EXE_plant-sim"),
    ] {
        let (reader, writer) = std::io::pipe().expect("pipe");
        drop(reader);
        let status = Command::new(bin)
            .arg("--config")
            .arg(&missing)
            .arg("--out")
            .arg(&out)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(writer)
            .status()
            .expect("the daemon starts");
        assert_eq!(
            (status.code(), status.signal()),
            (Some(EXIT_CONFIG), None),
            "{bin}"
        );
    }
}
