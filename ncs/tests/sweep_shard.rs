//! `ncs sweep --shard I/N` and `ncs sweep --merge` as a cluster runs them: a sweep run as 3
//! shards, two into one shared directory and one on "another machine", merges into the same
//! bytes as the sweep run whole (CSV, figure, every run's summary); a missing shard is named
//! run by run; a shard run again resumes its complete runs; bad `--shard` values are refused.
#![allow(clippy::unwrap_used)]

mod support;

use std::path::Path;
use std::process::{Command, Output};

fn ncs(dir: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ncs"));
    c.current_dir(dir);
    c
}

fn run(command: &mut Command) -> Output {
    command.output().unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn ok(out: Output) -> Output {
    assert!(out.status.success(), "{:?}: {}", out.status, stderr(&out));
    out
}

/// 2 juggles x 2 strategies x 3 seeds = 12 runs of 2 s in virtual time, 3 baselines.
fn sweep_file(dir: &Path) -> &'static str {
    let base = support::repo().join("configs/default.toml");
    std::fs::write(
        dir.join("sw.toml"),
        format!(
            r#"[sweep]
experiment = "{}"
seeds = 3
set = ["run.duration=2s"]

[[sweep.grid]]
key = "network.uplink.juggle+network.downlink.juggle"
values = [0, 3]

[[sweep.grid]]
key = "controller.strategy"
values = ["gpc-ncs", "gpc-local"]

[sweep.baseline]
set = ["controller.strategy=gpc-ncs"]
"#,
            base.display()
        ),
    )
    .unwrap();
    "sw.toml"
}

/// The runs of shard `i` of 3, from `--dry-run`.
fn runs_of_shard(dir: &Path, file: &str, i: usize) -> Vec<String> {
    let out = ok(run(ncs(dir).args([
        "sweep",
        file,
        "--dry-run",
        "--shard",
        &format!("{i}/3"),
    ])));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| !l.contains(" baseline (local"))
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect()
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn three_shards_merge_into_the_whole_sweep_byte_for_byte_and_a_missing_shard_is_named() {
    let scratch = support::scratch_dir("ncs-sweep-shard-");
    let dir = scratch.path();
    let file = sweep_file(dir);
    ok(run(
        ncs(dir).args(["sweep", file, "--out", "whole", "--jobs", "2"])
    ));

    let shards: Vec<Vec<String>> = (0..3).map(|i| runs_of_shard(dir, file, i)).collect();
    let mut all: Vec<String> = shards.concat();
    all.sort();
    assert_eq!(all.len(), 12, "{shards:?}");
    all.dedup();
    assert_eq!(all.len(), 12, "a run in two shards: {shards:?}");
    assert!(shards.iter().all(|s| !s.is_empty()), "{shards:?}");

    // Shards 0 and 1 into one shared directory, shard 2 on another machine.
    for (i, out) in [(0, "shared"), (1, "shared"), (2, "host-2")] {
        let shard = format!("{i}/3");
        let o = ok(run(ncs(dir).args([
            "sweep", file, "--shard", &shard, "--out", out, "--jobs", "1",
        ])));
        let text = stderr(&o);
        assert!(
            text.contains(&format!("shard {shard}: {} of 12 runs", shards[i].len())),
            "{text}"
        );
        assert!(
            dir.join(out)
                .join(format!("sweep-shard-{i}-of-3.json"))
                .is_file()
        );
        assert!(
            !dir.join(out).join("sweep.csv").exists(),
            "a shard writes no CSV"
        );
    }

    // Shard 2 missing: refused, every run of it named.
    let o = run(ncs(dir).args(["sweep", "--merge", "shared"]));
    assert_eq!(o.status.code(), Some(66), "{}", stderr(&o));
    let text = stderr(&o);
    assert!(
        text.contains("shard 2/3 not among the partial results"),
        "{text}"
    );
    assert!(
        text.contains(&format!("{} of 12 runs are missing", shards[2].len())),
        "{text}"
    );
    for name in &shards[2] {
        assert!(text.contains(name.as_str()), "{name} not named: {text}");
    }
    assert!(!dir.join("shared/sweep.csv").exists());

    ok(run(ncs(dir).args([
        "sweep", "--merge", "shared", "host-2", "--out", "merged",
    ])));
    for f in ["sweep.csv", "sweep-figure.svg", "sweep-figure.png"] {
        assert!(
            read(&dir.join("whole").join(f)) == read(&dir.join("merged").join(f)),
            "{f} differs"
        );
    }
    for (i, runs) in shards.iter().enumerate() {
        let out = if i == 2 { "host-2" } else { "shared" };
        for name in runs {
            for f in ["summary.json", "experiment.toml", "sweep-run.json"] {
                let (a, b) = (
                    dir.join("whole").join(name).join(f),
                    dir.join(out).join(name).join(f),
                );
                assert!(
                    read(&a) == read(&b),
                    "{} and {} differ",
                    a.display(),
                    b.display()
                );
            }
        }
    }

    // Shard 2 run again (a pre-empted job resubmitted): nothing is made again; with one
    // run's summary lost, that run only.
    let partial = dir.join("host-2/sweep-shard-2-of-3.json");
    let before = read(&partial);
    let again = |expect_made: &[&String]| {
        let o =
            ok(run(ncs(dir).args([
                "sweep", file, "--shard", "2/3", "--out", "host-2",
            ])));
        let text = stderr(&o);
        for name in &shards[2] {
            let line = text
                .lines()
                .find(|l| l.contains(&format!("] {name} (")))
                .unwrap_or_else(|| panic!("no line for {name}: {text}"));
            let made = expect_made.contains(&name);
            assert_eq!(line.contains(" ok in "), made, "{line}");
            assert_eq!(
                line.contains("complete from an earlier run"),
                !made,
                "{line}"
            );
        }
        assert!(read(&partial) == before, "the partial results changed");
    };
    again(&[]);
    let lost = &shards[2][0];
    std::fs::remove_file(dir.join("host-2").join(lost).join("summary.json")).unwrap();
    again(&[lost]);
    assert!(
        read(&dir.join("host-2").join(lost).join("summary.json"))
            == read(&dir.join("whole").join(lost).join("summary.json"))
    );
}

#[test]
fn bad_shard_arguments_name_the_option_the_value_and_what_is_expected() {
    let scratch = support::scratch_dir("ncs-sweep-shard-args-");
    let dir = scratch.path();
    let file = sweep_file(dir);
    for (value, expected) in [
        ("3/3", "I must be in 0..N (0..3"),
        ("1", "expected I/N"),
        ("1/0", "N must be at least 1"),
        ("-1/3", "expected I/N"),
    ] {
        let o = run(ncs(dir)
            .args(["sweep", file, "--dry-run"])
            .arg(format!("--shard={value}")));
        assert_eq!(o.status.code(), Some(64), "{value}: {}", stderr(&o));
        let text = stderr(&o);
        assert!(text.contains(&format!("'{value}'")), "{text}");
        assert!(text.contains("--shard"), "{text}");
        assert!(text.contains(expected), "{text}");
    }
    let o = run(ncs(dir).args(["sweep", "--merge", "shared", "--grid", "a=1"]));
    assert_eq!(o.status.code(), Some(64), "{}", stderr(&o));
    let o = run(ncs(dir).args(["sweep", "--merge", "no-such-dir"]));
    assert_eq!(o.status.code(), Some(66), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no-such-dir: cannot read"),
        "{}",
        stderr(&o)
    );
}
