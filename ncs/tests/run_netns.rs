//! `scripts/run-netns.sh` end to end on a 3 s experiment (`configs/netns-smoke.toml`): every
//! node in its own network namespace, packets crossing veth pairs and a bridge; the run leaves
//! one run directory with every node's trace, the relays' stats and a summary, and neither a
//! namespace with the script's prefix nor a process behind, also when it is interrupted. And
//! `scripts/run-hosts.sh --dry-run` prints the commands of a run on separate hosts: the
//! nodes over ssh on their hosts, the clock server and `ncs start` on the reference node's.
//!
//! The namespace tests need root and iproute2; where `run-netns.sh --check` says namespaces
//! cannot be made, they print why and pass without running (the dry run needs neither).
//! The script runs this build's own binaries (`NCS_BIN_DIR`), with `clocksync` built into the
//! same directory first. Bounds are generous: this VM stalls for up to 100 ms at times.
// Test helpers outside #[test] functions: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

mod support;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use support::{Script, bin_dir, repo, scratch_dir};

/// Each namespace run starts nine processes; one at a time keeps the 2-core VM usable.
static ONE_RUN_AT_A_TIME: Mutex<()> = Mutex::new(());

/// `None` if namespaces can be made here; otherwise why not (the script's own message).
fn namespaces_unavailable() -> Option<String> {
    let output = Command::new("bash")
        .arg(repo().join("scripts/run-netns.sh"))
        .arg("--check")
        .output()
        .unwrap();
    if output.status.success() {
        None
    } else {
        Some(String::from_utf8_lossy(&output.stderr).trim().to_owned())
    }
}

fn netns_script(runs: &Path) -> Command {
    let mut command = Command::new("bash");
    command
        .arg(repo().join("scripts/run-netns.sh"))
        .arg(repo().join("configs/netns-smoke.toml"))
        .env("NCS_BIN_DIR", bin_dir())
        .env("NCS_RUN_ROOT", runs)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    command
}

/// Waits for `child` until `limit`; on timeout asks it to stop (its trap cleans up), then
/// fails.
fn wait_bounded(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            std::thread::sleep(Duration::from_secs(8));
            let _ = child.kill();
            panic!("run-netns.sh did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The processes the script recorded, as (name, pid).
fn started(run: &Path) -> Vec<(String, u32)> {
    std::fs::read_to_string(run.join("processes.txt"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| {
            let (name, pid) = l.split_once(' ')?;
            Some((name.to_owned(), pid.parse().ok()?))
        })
        .collect()
}

/// The namespaces named by the script for the run started as process `script_pid`.
fn namespaces_of(script_pid: u32) -> Vec<String> {
    let list = Command::new("ip").args(["netns", "list"]).output().unwrap();
    let prefix = format!("ncsnet-{script_pid}-");
    String::from_utf8_lossy(&list.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|name| name.starts_with(&prefix))
        .map(str::to_owned)
        .collect()
}

/// Every recorded process is gone (a zombie is gone in all but name; a pid reused by an
/// unrelated process does not count: its command line would not name our binaries or run).
fn assert_none_left(run: &Path, bins: &Path) {
    let processes = started(run);
    assert!(!processes.is_empty(), "no processes recorded");
    for (name, pid) in processes {
        let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
            continue;
        };
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        let ours =
            cmdline.contains(&*bins.to_string_lossy()) || cmdline.contains(&*run.to_string_lossy());
        let state = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let zombie = state
            .rsplit_once(") ")
            .is_some_and(|(_, rest)| rest.starts_with('Z'));
        assert!(
            !ours || zombie,
            "{name} (pid {pid}) is still running: {cmdline}"
        );
    }
}

fn only_run_dir(runs: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(runs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(dirs.len(), 1, "expected one run directory, found {dirs:?}");
    dirs[0].clone()
}

#[test]
fn a_run_across_namespaces_leaves_every_trace_a_summary_and_nothing_behind() {
    if let Some(why) = namespaces_unavailable() {
        println!("skipped: {why}");
        return;
    }
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = scratch_dir("ncs-run-netns-ok-");
    let runs = scratch.path().to_path_buf();
    let bins = bin_dir();
    let mut script = Script::spawn(&mut netns_script(&runs));
    let script_pid = script.child().id();
    let status = wait_bounded(script.child(), Duration::from_secs(240));
    let output = script.output();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("{stdout}\n{stderr}");
    assert!(status.success(), "run-netns.sh failed: {status}\n{stderr}");
    let run = only_run_dir(&runs);
    assert!(stdout.contains(&format!("run directory: {}", run.display())));
    for file in [
        "experiment.toml",
        "start.json",
        "plant-trace.csv",
        "sensor-trace.csv",
        "controller-trace.csv",
        "actuator-trace.csv",
        "summary.json",
    ] {
        assert!(
            run.join(file).is_file(),
            "{file} missing in {}",
            run.display()
        );
    }
    for hop in ["uplink-a", "uplink-b", "downlink-a", "downlink-b"] {
        let stats = run.join("relays").join(hop).join("relay-stats.json");
        assert!(stats.is_file(), "no stats of relay hop {hop}");
    }
    // Most of the 300 steps ran: the packets did cross the namespaces.
    for trace in [
        "sensor-trace.csv",
        "controller-trace.csv",
        "actuator-trace.csv",
    ] {
        let rows = std::fs::read_to_string(run.join(trace))
            .unwrap()
            .lines()
            .count();
        assert!(rows > 150, "{trace}: only {rows} lines");
    }
    // The nodes synchronised to the server in the actuator's namespace, over the bridge.
    for role in ["sensor", "controller", "plant"] {
        let clock: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run.join(format!("{role}-clock.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(clock["source"], "clocksync", "{role}: {clock}");
        assert!(
            clock["server"]
                .as_str()
                .is_some_and(|s| s.starts_with("10.77.0.13:")),
            "{role}: {clock}"
        );
    }
    // Each node listened on its own namespace's address, not on loopback.
    for (role, address) in [
        ("controller", "10.77.0.12:7001"),
        ("actuator", "10.77.0.13:7002"),
    ] {
        let announce = std::fs::read_to_string(run.join(format!("logs/{role}.out"))).unwrap();
        assert!(announce.contains(address), "{role}: {announce}");
    }
    assert!(
        namespaces_of(script_pid).is_empty(),
        "namespaces left behind"
    );
    assert_none_left(&run, &bins);
}

#[test]
fn an_interrupted_run_across_namespaces_removes_them_and_its_processes() {
    if let Some(why) = namespaces_unavailable() {
        println!("skipped: {why}");
        return;
    }
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = scratch_dir("ncs-run-netns-int-");
    let runs = scratch.path().to_path_buf();
    let bins = bin_dir();
    let mut script = Script::spawn(&mut netns_script(&runs));
    let script_pid = script.child().id();
    // Interrupt once the plant and the relays are up.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let run = std::fs::read_dir(&runs)
            .ok()
            .and_then(|mut d| d.next())
            .map(|e| e.unwrap().path());
        if let Some(run) = &run
            && started(run).len() >= 6
        {
            break;
        }
        assert!(
            script.child().try_wait().unwrap().is_none(),
            "the script ended early"
        );
        assert!(Instant::now() < deadline, "the processes did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(!namespaces_of(script_pid).is_empty(), "no namespaces made");
    std::thread::sleep(Duration::from_millis(300));
    let _ = Command::new("kill")
        .args(["-INT", &script_pid.to_string()])
        .status();
    let status = wait_bounded(script.child(), Duration::from_secs(60));
    let output = script.output();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(status.code(), Some(130), "{stderr}");
    let run = only_run_dir(&runs);
    assert!(
        namespaces_of(script_pid).is_empty(),
        "namespaces left behind"
    );
    assert_none_left(&run, &bins);
}

#[test]
fn the_hosts_dry_run_starts_each_node_on_its_host_and_the_start_on_the_reference_host() {
    let scratch = scratch_dir("ncs-run-netns-hosts-");
    let dir = scratch.path().to_path_buf();
    let mut file = std::fs::read_to_string(repo().join("configs/netns-smoke.toml")).unwrap();
    file.push_str(
        r#"
[nodes.plant]
id = 1
address = "192.0.2.10:0"
host = "rig-plant"

[nodes.sensor]
id = 2
address = "192.0.2.10:47102"
host = "rig-plant"

[nodes.controller]
id = 3
address = "192.0.2.20:0"
host = "ctl@rig-controller"

[nodes.actuator]
id = 4
address = "192.0.2.10:0"
host = "rig-plant"
"#,
    );
    let config = dir.join("hosts.toml");
    std::fs::write(&config, file).unwrap();
    let ncs = Path::new(env!("CARGO_BIN_EXE_ncs")).parent().unwrap();
    let output = Command::new("bash")
        .arg(repo().join("scripts/run-hosts.sh"))
        .arg("--dry-run")
        .arg(&config)
        .env("NCS_BIN_DIR", "/opt/ncs/bin")
        .env("NCS_LOCAL_BIN_DIR", ncs)
        .env("NCS_RUN_ROOT", dir.join("runs"))
        .env("NCS_REMOTE_DIR", "/srv/ncs-run")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stdout}\n{stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    let line_of = |needle: &str| -> &str {
        lines
            .iter()
            .find(|l| l.contains(needle))
            .unwrap_or_else(|| panic!("no line with {needle:?} in\n{stdout}"))
    };
    // The config goes to both hosts; nothing ran (no run directory was made).
    for host in ["rig-plant:", "ctl@rig-controller:"] {
        assert!(line_of(&format!("{host}/srv/ncs-run/experiment.toml")).starts_with("scp "));
    }
    assert!(!dir.join("runs").exists(), "a dry run made a run directory");
    // Each daemon on its host, from the remote binary directory, with the fixed default
    // ports for port 0 and the clock server on the reference (actuator) host's address.
    let controller = line_of("[background controller]");
    assert!(
        controller.contains("ssh -o BatchMode=yes ctl@rig-controller "),
        "{controller}"
    );
    assert!(
        controller.contains("/opt/ncs/bin/controller-node"),
        "{controller}"
    );
    assert!(controller.contains("192.0.2.20:47003"), "{controller}");
    assert!(controller.contains("192.0.2.10:47000"), "{controller}");
    let clock = line_of("[background clocksync]");
    assert!(clock.contains(" rig-plant "), "{clock}");
    let sensor = line_of("[background sensor]");
    assert!(sensor.contains("192.0.2.10:47102"), "{sensor}");
    // `ncs start` runs on the reference node's host, sending to every node and the DAQ.
    let start = line_of("ncs\\ start");
    assert!(
        start.starts_with("ssh -o BatchMode=yes rig-plant "),
        "{start}"
    );
    for to in [
        "192.0.2.10:47001",
        "192.0.2.10:47102",
        "192.0.2.20:47003",
        "192.0.2.10:47004",
    ] {
        assert!(start.contains(to), "{start} lacks {to}");
    }
    // The outputs come back from both hosts, then the report runs here.
    assert!(line_of("scp -q -o BatchMode=yes -r rig-plant:/srv/ncs-run/.").starts_with("scp"));
    assert!(line_of(" report ").contains(&*ncs.to_string_lossy()));
}

/// Writes an executable script.
fn write_script(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
    let status = Command::new("chmod").arg("+x").arg(path).status().unwrap();
    assert!(status.success());
}

/// A free UDP port on loopback (released again: the daemon binds it a moment later).
fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_hosts_run_through_a_stand_in_ssh_runs_every_remote_command_and_collects_the_outputs() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = scratch_dir("ncs-run-netns-shim-");
    let dir = scratch.path().to_path_buf();
    // ssh and scp stand-ins that run here whatever the host: what runs is exactly the remote
    // command line run-hosts.sh builds (cd, pid file, exec of the daemon).
    let ssh = dir.join("ssh");
    write_script(&ssh, "#!/bin/bash\nshift\nexec bash -c \"$*\"\n");
    let scp = dir.join("scp");
    write_script(
        &scp,
        "#!/bin/bash\nargs=()\nfor a in \"$@\"; do\n  case $a in -q) ;; -*) args+=(\"$a\") ;; \
         *:*) args+=(\"${a#*:}\") ;; *) args+=(\"$a\") ;; esac\ndone\nexec cp \"${args[@]}\"\n",
    );
    let mut file = std::fs::read_to_string(repo().join("configs/netns-smoke.toml")).unwrap();
    for (id, role) in ["plant", "sensor", "controller", "actuator"]
        .into_iter()
        .enumerate()
    {
        file.push_str(&format!(
            "\n[nodes.{role}]\nid = {}\naddress = \"127.0.0.1:{}\"\nhost = \"box-{role}\"\n",
            id + 1,
            free_port()
        ));
    }
    let config = dir.join("hosts.toml");
    std::fs::write(&config, file).unwrap();
    let bins = bin_dir();
    let runs = dir.join("runs");
    let remote = dir.join("remote");
    let mut script = Script::spawn(
        Command::new("bash")
            .arg(repo().join("scripts/run-hosts.sh"))
            .arg(&config)
            .env("NCS_SSH", &ssh)
            .env("NCS_SCP", &scp)
            .env("NCS_BIN_DIR", &bins)
            .env("NCS_LOCAL_BIN_DIR", &bins)
            .env("NCS_REMOTE_DIR", &remote)
            .env("NCS_CLOCK_PORT", free_port().to_string())
            .env("NCS_RUN_ROOT", &runs)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let status = wait_bounded(script.child(), Duration::from_secs(240));
    let output = script.output();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("{stdout}\n{stderr}");
    assert!(status.success(), "run-hosts.sh failed: {status}\n{stderr}");
    // Every daemon wrote its pid on its "host" and its outputs there, and they came back.
    for role in ["clocksync", "plant", "sensor", "controller", "actuator"] {
        assert!(
            remote.join(format!("{role}.pid")).is_file(),
            "no pid file of {role}"
        );
    }
    let run = only_run_dir(&runs);
    for file in [
        "plant-trace.csv",
        "sensor-trace.csv",
        "controller-trace.csv",
        "actuator-trace.csv",
        "summary.json",
        "start.json",
    ] {
        assert!(
            run.join(file).is_file(),
            "{file} missing in {}",
            run.display()
        );
    }
    assert!(
        !run.join("plant.pid").exists(),
        "pid files copied into the run"
    );
    // Nothing is left running (with this stand-in the ssh client is the daemon itself, so this
    // does not tell the pid-file stop from the local one; a real ssh needs the former).
    for role in ["clocksync", "plant", "sensor", "controller", "actuator"] {
        let pid = std::fs::read_to_string(remote.join(format!("{role}.pid"))).unwrap();
        let cmdline = std::fs::read(format!("/proc/{}/cmdline", pid.trim())).unwrap_or_default();
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        let state =
            std::fs::read_to_string(format!("/proc/{}/stat", pid.trim())).unwrap_or_default();
        let zombie = state
            .rsplit_once(") ")
            .is_some_and(|(_, rest)| rest.starts_with('Z'));
        assert!(
            zombie || !cmdline.contains(&*bins.to_string_lossy()),
            "{role} still running: {cmdline}"
        );
    }
}
