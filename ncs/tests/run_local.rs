//! `scripts/run-local.sh` end to end on a 3 s experiment (`configs/smoke.toml`): the clock
//! server, plant, four relay hops and the three nodes come up, synchronise, run, stop, and
//! leave one run directory with every node's trace and a summary, and no process behind; an
//! interrupted run stops everything it started; a node killed during the run fails it, the
//! others stop cleanly and the report says which node died and when; and a launcher killed
//! with SIGKILL leaves nothing running.
//!
//! The script runs this build's own binaries (`NCS_BIN_DIR`: the directory of
//! `CARGO_BIN_EXE_ncs`), with `clocksync` built into the same directory first (a nested
//! `cargo build` is fine: cargo releases its lock before running tests). Bounds are generous:
//! this VM stalls for up to 100 ms at times, and debug binaries are slow.
// Test helpers outside #[test] functions: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

mod support;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use support::{Script, bin_dir, repo, scratch_dir};

/// The two tests each start nine processes; one at a time keeps the 2-core VM usable.
static ONE_RUN_AT_A_TIME: Mutex<()> = Mutex::new(());

fn script(runs: &Path) -> Command {
    script_with(runs, &[])
}

/// The script with `flags` before the experiment file.
fn script_with(runs: &Path, flags: &[&str]) -> Command {
    script_for(runs, "configs/smoke.toml", flags)
}

/// The script on `file` (relative to the repository) with `flags` before it.
fn script_for(runs: &Path, file: &str, flags: &[&str]) -> Command {
    let mut command = Command::new("bash");
    command
        .arg(repo().join("scripts/run-local.sh"))
        .args(flags)
        .arg(repo().join(file))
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
            signal(child.id(), "TERM");
            std::thread::sleep(Duration::from_secs(8));
            let _ = child.kill();
            panic!("run-local.sh did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn signal(pid: u32, name: &str) {
    let _ = Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .status();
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

/// Every recorded process is gone (a pid reused by an unrelated process does not count: its
/// command line would not name our binaries' directory or the run directory).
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
        // A zombie is gone in all but name; ours would have been reaped by the script.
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

/// Every non-zero counter whose key says "refused", with its path.
fn find_refused(value: &serde_json::Value, path: &str, out: &mut Vec<String>) {
    if let Some(object) = value.as_object() {
        for (key, v) in object {
            let here = format!("{path}.{key}");
            if key.contains("refused") && v.as_u64().is_some_and(|n| n > 0) {
                out.push(format!("{here} = {v}"));
            }
            find_refused(v, &here, out);
        }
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
fn a_short_run_leaves_every_trace_a_summary_and_no_process() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = scratch_dir("ncs-run-local-ok-");
    let runs = scratch.path().to_path_buf();
    let bins = bin_dir();
    let started_at = Instant::now();
    // A key overridden on the command line, as `ncs sim --set` takes it.
    let mut script = Script::spawn(&mut script_with(
        &runs,
        &["--set", "run.name=\"smoke-set\""],
    ));
    let status = wait_bounded(script.child(), Duration::from_secs(240));
    let output = script.output();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("{stdout}\n{stderr}\n(took {:?})", started_at.elapsed());
    assert!(status.success(), "run-local.sh failed: {status}\n{stderr}");
    let run = only_run_dir(&runs);
    assert!(stdout.contains(&format!("run directory: {}", run.display())));
    let run_name = run.file_name().unwrap().to_string_lossy().into_owned();
    assert!(run_name.starts_with("smoke-set-"), "{run_name}");
    let resolved = std::fs::read_to_string(run.join("experiment.toml")).unwrap();
    assert!(resolved.contains("name = \"smoke-set\""), "{resolved}");
    // The progress line: stderr is not a terminal, so plain lines, with the elapsed time and,
    // once the controller's trace has rows, the live tracking error.
    assert!(stderr.contains("run-local:   0."), "{stderr}");
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("run-local:") && l.contains("tracking error (y - r) e0 ")),
        "{stderr}"
    );

    for file in [
        "experiment.toml",
        "start.json",
        "plant-trace.csv",
        "plant-stats.json",
        "sensor-trace.csv",
        "sensor-stats.json",
        "controller-trace.csv",
        "controller-stats.json",
        "actuator-trace.csv",
        "actuator-stats.json",
        "summary.json",
    ] {
        assert!(
            run.join(file).is_file(),
            "{file} missing in {}",
            run.display()
        );
    }
    // Two juggling hops per direction, each with its stats.
    for hop in ["uplink-a", "uplink-b", "downlink-a", "downlink-b"] {
        assert!(
            run.join("relays")
                .join(hop)
                .join("relay-stats.json")
                .is_file(),
            "no stats of relay hop {hop}"
        );
    }
    // The run's key: the file names none, so the script made one, private, random, never
    // printed, and gave it to every process through the run's experiment file.
    let key_file = run.join("run.key");
    let mode = std::os::unix::fs::PermissionsExt::mode(
        &std::fs::metadata(&key_file).unwrap().permissions(),
    );
    assert_eq!(mode & 0o777, 0o600, "{}", key_file.display());
    let key = std::fs::read_to_string(&key_file).unwrap();
    assert!(key.len() == 64 && key.bytes().all(|b| b.is_ascii_hexdigit()));
    assert!(!stdout.contains(&key) && !stderr.contains(&key));
    let experiment = std::fs::read_to_string(run.join("experiment.toml")).unwrap();
    assert!(
        experiment.contains(&format!("key-file = \"{}\"", key_file.display())),
        "{experiment}"
    );
    assert!(!stdout.contains("unauthenticated"), "{stdout}");
    // The relays' control token: private, random, never printed, and every relay took it
    // (no hop refused a juggling datagram of its peer).
    let token_file = run.join("relay-control.token");
    let mode = std::os::unix::fs::PermissionsExt::mode(
        &std::fs::metadata(&token_file).unwrap().permissions(),
    );
    assert_eq!(mode & 0o777, 0o600, "{}", token_file.display());
    let token = std::fs::read_to_string(&token_file).unwrap();
    assert!(
        token.len() == 64 && token.bytes().all(|b| b.is_ascii_hexdigit()),
        "{} characters",
        token.len()
    );
    assert!(!stdout.contains(&token) && !stderr.contains(&token));
    for hop in ["uplink-a", "uplink-b", "downlink-a", "downlink-b"] {
        let stats: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run.join("relays").join(hop).join("relay-stats.json"))
                .unwrap(),
        )
        .unwrap();
        assert_eq!(stats["control"]["access"], "token", "{hop}");
        let juggle = &stats["juggle"];
        for cause in ["not-from-peer", "too-many-bounces", "unknown-end"] {
            assert_eq!(juggle[cause], 0, "{hop}: {juggle}");
        }
    }
    // Every trace has rows for most of the 300 steps.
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
    // The non-reference nodes synchronised to the clock server, and their stats say so.
    for role in ["sensor", "controller", "plant"] {
        let clock: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run.join(format!("{role}-clock.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(clock["source"], "clocksync", "{role}: {clock}");
        assert!(clock["estimates"].as_u64().unwrap() >= 1);
        assert!(clock["uncertainty-ns"].as_f64().unwrap() > 0.0);
        let stats: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run.join(format!("{role}-stats.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(stats["clock-sync"]["source"], "clocksync");
    }
    // `ncs start` sent each node the Start three times: the copies are harmless repeats, not
    // refusals (nothing anywhere in the stats counts a refused command or start).
    for role in ["plant", "sensor", "controller", "actuator"] {
        let stats: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run.join(format!("{role}-stats.json"))).unwrap(),
        )
        .unwrap();
        let mut refused = Vec::new();
        find_refused(&stats, role, &mut refused);
        assert!(refused.is_empty(), "refusals: {refused:?}");
    }
    let actuator: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("actuator-clock.json")).unwrap())
            .unwrap();
    assert_eq!(actuator["source"], "reference");
    // The summary covers the run and the printed summary names the plots.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert!(
        summary["tracking"]
            .as_array()
            .is_some_and(|t| !t.is_empty())
    );
    assert!(stdout.contains("plots"), "{stdout}");
    assert_none_left(&run, &bins);
}

/// A relay hop's stats.
fn relay_stats(run: &Path, hop: &str) -> serde_json::Value {
    let path = run.join("relays").join(hop).join("relay-stats.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// The supervisor node on the far side of the network (thesis Fig. 7.3): the servo's state
/// reaches it, and its MRAFC decisions reach the controller and are acknowledged, each way
/// through two juggling relay hops applying `[network.supervisor]`.
#[test]
fn the_remote_supervisor_talks_to_the_controller_through_its_relays() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = scratch_dir("ncs-run-local-supervisor-");
    let runs = scratch.path().to_path_buf();
    let bins = bin_dir();
    // Six seconds of steps every second: MRAFC decides a gain set after each full response.
    let mut script = Script::spawn(&mut script_for(
        &runs,
        "configs/thesis-ch7-remote-mrafc.toml",
        &[
            "--set",
            "run.duration=\"6s\"",
            "--set",
            "controller.reference.period=\"2s\"",
        ],
    ));
    let status = wait_bounded(script.child(), Duration::from_secs(240));
    let output = script.output();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("{stdout}\n{stderr}");
    assert!(status.success(), "run-local.sh failed: {status}\n{stderr}");
    let run = only_run_dir(&runs);
    let supervisor = json(&run.join("supervisor-stats.json"));
    let core = &supervisor["core"];
    // Most of the 1,200 ticks arrive (3 % loss, each tick in four windows).
    assert!(core["reports"].as_u64().unwrap() >= 1000, "{supervisor}");
    assert!(core["decisions"].as_u64().unwrap() >= 3, "{supervisor}");
    assert!(core["acked"].as_u64().unwrap() >= 3, "{supervisor}");
    assert_eq!(core["refused"], 0, "{supervisor}");
    assert_eq!(
        supervisor["socket"]["commands-sent"], core["commands"],
        "{supervisor}"
    );
    // Every datagram went through the hops: the state's entry hop received what the
    // controller sent, its exit hop delivered to the supervisor node; the commands' entry hop
    // took every command, and their acknowledgements came back through it.
    let state_in = &relay_stats(&run, "supervisor-state-a")["flows"][0]["forward-path"];
    let state_out = &relay_stats(&run, "supervisor-state-b")["flows"][0]["forward-path"];
    let commands_in = &relay_stats(&run, "supervisor-commands-a")["flows"][0];
    let acks = commands_in["reverse-path"]["delivered"].as_u64().unwrap();
    assert!(state_in["received"].as_u64().unwrap() >= 500, "{state_in}");
    assert_eq!(
        state_out["delivered"].as_u64().unwrap() + acks,
        supervisor["socket"]["datagrams"].as_u64().unwrap(),
        "{state_out}"
    );
    assert_eq!(
        commands_in["forward-path"]["received"], core["commands"],
        "{commands_in}"
    );
    assert!(acks >= core["acked"].as_u64().unwrap(), "{commands_in}");
    // The controller applied what the supervisor says it acknowledged.
    let controller = json(&run.join("controller-stats.json"));
    assert_eq!(
        controller["node"]["node"]["supervisory-applied"], core["acked"],
        "{controller}"
    );
    assert_none_left(&run, &bins);
}

#[test]
fn an_interrupted_run_stops_everything_it_started() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = scratch_dir("ncs-run-local-int-");
    let runs = scratch.path().to_path_buf();
    let bins = bin_dir();
    // Also: `--insecure` runs without a key, and says so.
    let mut script = Script::spawn(&mut script_with(&runs, &["--insecure"]));
    // Interrupt once the plant and the relays are up (the nodes may still be synchronising).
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
    std::thread::sleep(Duration::from_millis(300));
    signal(script.child().id(), "INT");
    let status = wait_bounded(script.child(), Duration::from_secs(60));
    let output = script.output();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert!(stderr.contains("WARNING: --insecure: no key"), "{stderr}");
    let run = only_run_dir(&runs);
    assert!(!run.join("run.key").exists());
    assert_none_left(&run, &bins);
}

/// Kills, when dropped, every recorded process of `run` still running (one a failed test left
/// behind): SIGKILL, by pid, only if its command line is ours.
struct Survivors<'a> {
    run: &'a Path,
    bins: &'a Path,
}

impl Survivors<'_> {
    /// The recorded processes of the run still running (not zombies), with their command lines.
    fn alive(&self) -> Vec<(String, u32, String)> {
        started(self.run)
            .into_iter()
            .filter_map(|(name, pid)| {
                let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
                let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
                let ours = cmdline.contains(&*self.bins.to_string_lossy())
                    || cmdline.contains(&*self.run.to_string_lossy());
                let state = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
                let zombie = state
                    .rsplit_once(") ")
                    .is_some_and(|(_, rest)| rest.starts_with('Z'));
                (ours && !zombie).then_some((name, pid, cmdline))
            })
            .collect()
    }
}

impl Drop for Survivors<'_> {
    fn drop(&mut self) {
        for (_, pid, _) in self.alive() {
            signal(pid, "KILL");
        }
    }
}

/// Waits for the run directory and for `ncs start` to have sent the Start (start.json
/// written); fails if the script ends first.
fn wait_for_start(script: &mut Script, runs: &Path) -> PathBuf {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let run = std::fs::read_dir(runs)
            .ok()
            .and_then(|mut d| d.next())
            .map(|e| e.unwrap().path());
        if let Some(run) = run
            && std::fs::read_to_string(run.join("start.json")).is_ok_and(|s| !s.is_empty())
        {
            return run;
        }
        assert!(
            script.child().try_wait().unwrap().is_none(),
            "the script ended early"
        );
        assert!(Instant::now() < deadline, "the run did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn a_node_that_dies_fails_the_run_the_others_stop_cleanly_and_the_report_says_so() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = scratch_dir("ncs-run-local-death-");
    let runs = scratch.path().to_path_buf();
    let bins = bin_dir();
    let mut script = Script::spawn(&mut script(&runs));
    let run = wait_for_start(&mut script, &runs);
    let _survivors = Survivors {
        run: &run,
        bins: &bins,
    };
    // The Start's epoch is 2 s away (NCS_START_LEAD): kill the actuator about 1 s into the
    // 3 s run. The controller goes on sending it plans until the launcher stops it.
    std::thread::sleep(Duration::from_millis(3000));
    let actuator = started(&run)
        .into_iter()
        .find(|(n, _)| n == "actuator")
        .map(|(_, pid)| pid)
        .unwrap();
    signal(actuator, "KILL");
    let status = wait_bounded(script.child(), Duration::from_secs(90));
    let output = script.output();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("{stdout}\n{stderr}");
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("actuator (pid") && stderr.contains("exited with code 137 (SIGKILL)"),
        "{stderr}"
    );
    assert!(stderr.contains("last lines of"), "{stderr}");
    assert!(stderr.contains("the run FAILED"), "{stderr}");
    assert_eq!(only_run_dir(&runs), run);

    // The launcher's record: the actuator died of SIGKILL, every other process was stopped
    // and ended cleanly (code 0), none had to be killed.
    let record = json(&run.join("processes.json"));
    assert_eq!(record["failed"], true, "{record}");
    assert_eq!(record["monotonic-is-reference-time"], true);
    let processes = record["processes"].as_array().unwrap();
    assert_eq!(processes.len(), 9, "{record}");
    for p in processes {
        if p["name"] == "actuator" {
            assert_eq!(
                (&p["ended"], &p["exit-code"], &p["signal"]),
                (&"died".into(), &137.into(), &"SIGKILL".into()),
                "{p}"
            );
        } else {
            assert_eq!(p["exit-code"], 0, "{p}");
            assert!(p["ended"] == "stopped" || p["ended"] == "exited", "{p}");
        }
    }
    // The others ended their runs through their handlers: whole stats, the relays' too.
    for role in ["plant", "sensor", "controller"] {
        let stats = json(&run.join(format!("{role}-stats.json")));
        assert_eq!(stats["ended-by"], "signal", "{role}");
    }
    assert!(!run.join("actuator-stats.json").exists());
    for hop in ["uplink-a", "uplink-b", "downlink-a", "downlink-b"] {
        json(&run.join("relays").join(hop).join("relay-stats.json"));
    }
    // The report ran: FAILED, the actuator, when.
    let summary = json(&run.join("summary.json"));
    let failure = &summary["failure"];
    assert_eq!(failure["processes"][0]["name"], "actuator", "{failure}");
    assert_eq!(failure["processes"][0]["signal"], "SIGKILL", "{failure}");
    let seen = failure["processes"][0]["seen-gone-at-s"].as_f64().unwrap();
    assert!((0.3..3.0).contains(&seen), "seen gone at {seen} s");
    let until = failure["all-alive-until-s"].as_f64().unwrap();
    assert!(until <= seen, "{failure}");
    let report = std::fs::read_to_string(run.join("report.txt")).unwrap();
    assert!(
        report.contains("FAILED: actuator died (killed by SIGKILL; seen gone at"),
        "{report}"
    );
    assert!(stdout.contains("FAILED: actuator died"), "{stdout}");
    // The plans sent to the dead actuator are not counted: only those of the ticks before
    // its death. The same run reported without the launcher's record counts them all.
    let last_tick = failure["losses-until-tick"].as_u64().unwrap();
    let windowed = &summary["packets"]["controller-to-actuator"];
    assert_eq!(windowed["source"], "sequence-gaps", "{windowed}");
    assert!(
        windowed["sent"].as_u64().unwrap() <= last_tick + 1,
        "{windowed}"
    );
    std::fs::remove_file(run.join("processes.json")).unwrap();
    let unknowing = Command::new(bins.join("ncs"))
        .args(["report", "--no-plots", "--json"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(unknowing.status.success());
    let unknowing: serde_json::Value = serde_json::from_slice(&unknowing.stdout).unwrap();
    assert!(unknowing["failure"].is_null());
    let whole_run = &unknowing["packets"]["controller-to-actuator"];
    println!(
        "controller-to-actuator: {windowed} while every process was alive, {whole_run} over the whole run"
    );
    // Every plan sent after the death is lost; before it, sequence gaps overstate the loss
    // (a plan that arrived but whose slot was never applied is not seen) by the same measure
    // in both figures.
    let number = |d: &serde_json::Value, key: &str| d[key].as_f64().unwrap();
    assert!(
        number(whole_run, "sent") >= number(windowed, "sent") + 5.0,
        "{windowed} vs {whole_run}"
    );
    assert!(
        number(windowed, "loss-percent") < number(whole_run, "loss-percent"),
        "{windowed} vs {whole_run}"
    );
    // The samples and reports keep the counters (nothing on their way died, or their sender
    // did): the same figures either way.
    assert_eq!(
        summary["packets"]["sensor-to-controller"],
        unknowing["packets"]["sensor-to-controller"]
    );
    assert_none_left(&run, &bins);
}

#[test]
fn a_launcher_killed_with_sigkill_leaves_nothing_running() {
    let _one = ONE_RUN_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scratch = scratch_dir("ncs-run-local-sigkill-");
    let runs = scratch.path().to_path_buf();
    let bins = bin_dir();
    let mut script = Script::spawn(&mut script(&runs));
    let run = wait_for_start(&mut script, &runs);
    let survivors = Survivors {
        run: &run,
        bins: &bins,
    };
    assert_eq!(survivors.alive().len(), 9, "{:?}", survivors.alive());
    // Into the run (epoch 2 s after the Start), then SIGKILL to the launcher alone: no trap
    // runs, nobody forwards anything.
    std::thread::sleep(Duration::from_millis(2500));
    let killed_at = Instant::now();
    signal(script.child().id(), "KILL");
    let status = wait_bounded(script.child(), Duration::from_secs(10));
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&status),
        Some(9)
    );
    // Every process it started ends by itself: each got SIGTERM from the kernel when its
    // parent died. Bounded retries: this VM stalls for 100 ms at times.
    let deadline = killed_at + Duration::from_secs(5);
    let left = loop {
        let left = survivors.alive();
        if left.is_empty() || Instant::now() > deadline {
            break left;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let gone_after = killed_at.elapsed();
    println!("every process gone {gone_after:?} after the launcher's SIGKILL");
    assert!(left.is_empty(), "still running 5 s later: {left:?}");
    // And they ended their runs as on any SIGTERM: the nodes' stats written.
    for role in ["plant", "sensor", "controller", "actuator"] {
        let stats = json(&run.join(format!("{role}-stats.json")));
        assert_eq!(stats["ended-by"], "signal", "{role}");
    }
    drop(script);
}
