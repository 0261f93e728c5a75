//! `ncs design hinf FILE`: the H∞ design tool of the paper (robust output tracking over a
//! network with delays and dropouts, reference `paper-hinf-tracking.md`).
//!
//! FILE is any TOML file with a `[hinf]` table (an experiment file or a design file of its
//! own, e.g. `configs/hinf-dc-motor.toml`). The command analyses the configured gain with
//! Theorem 1, designs one with Theorem 2 and the CCL iteration (certified by Theorem 1), and
//! writes `hinf-gains.toml` (the best certified gain, read by the `hinf` strategy) and
//! `hinf-report.json` (everything: solver statuses, every CCL iteration, the certificates)
//! into `--out` (default `runs/design-<file stem>/`).
//!
//! A γ is printed only when a point that satisfies every LMI in f64 was found; solver
//! statuses are reported as they are.
//!
//! Exit codes (sysexits): 0 when a certified gain was written, 1 when nothing could be
//! certified (the report is still written), 66 (`EX_NOINPUT`) when FILE cannot be read, 78
//! (`EX_CONFIG`) when the `[hinf]` table is missing or invalid, 73 (`EX_CANTCREAT`) when an
//! output cannot be written.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use ncs_control::hinf::analysis::Certificate;
use ncs_control::hinf::{DesignReport, HinfDesignConfig, design};

/// Arguments of `ncs design`.
#[derive(clap::Args, Debug)]
pub struct DesignArgs {
    /// What to design.
    #[command(subcommand)]
    pub what: DesignCommand,
}

/// The design tools.
#[derive(clap::Subcommand, Debug)]
pub enum DesignCommand {
    /// Robust H∞ output tracking: Theorem 1 (analysis of a given gain) and Theorem 2 with CCL
    /// (synthesis), from the `[hinf]` table of FILE.
    Hinf(HinfArgs),
}

/// Arguments of `ncs design hinf`.
#[derive(clap::Args, Debug)]
pub struct HinfArgs {
    /// A TOML file with a `[hinf]` table.
    pub file: PathBuf,
    /// Output directory (default: `runs/design-<file stem>/`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print the JSON report instead of the summary.
    #[arg(long)]
    pub json: bool,
}

const EX_NOINPUT: u8 = 66;
const EX_CONFIG: u8 = 78;
const EX_CANTCREAT: u8 = 73;

/// Run `ncs design`.
pub fn run(args: DesignArgs) -> ExitCode {
    match args.what {
        DesignCommand::Hinf(a) => run_hinf(&a),
    }
}

fn load(file: &Path) -> Result<HinfDesignConfig, (u8, String)> {
    let text = std::fs::read_to_string(file)
        .map_err(|e| (EX_NOINPUT, format!("{}: {e}", file.display())))?;
    let mut table: toml::Table =
        toml::from_str(&text).map_err(|e| (EX_CONFIG, format!("{}: {e}", file.display())))?;
    let hinf = table.remove("hinf").ok_or_else(|| {
        (
            EX_CONFIG,
            format!(
                "{}: no [hinf] table (expected the H-infinity design problem)",
                file.display()
            ),
        )
    })?;
    let cfg: HinfDesignConfig = hinf
        .try_into()
        .map_err(|e| (EX_CONFIG, format!("{}: in [hinf]: {e}", file.display())))?;
    cfg.check()
        .map_err(|e| (EX_CONFIG, format!("{}: {e}", file.display())))?;
    Ok(cfg)
}

fn fmt_gain(k: &[Vec<f64>]) -> String {
    let rows: Vec<String> = k
        .iter()
        .map(|r| {
            r.iter()
                .map(|v| format!("{v:.4}"))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect();
    format!("[{}]", rows.join("; "))
}

fn summary(report: &DesignReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "delay interval [{:.3}, {:.3}] ms, n = {}, q = {}, {}",
        report.tau1_ms,
        report.tau2_ms,
        report.n,
        report.q,
        if report.robust { "robust" } else { "nominal" }
    );
    if let Some(g) = &report.given {
        let a = &g.analysis;
        match (a.certificate, a.gamma) {
            (Certificate::Certified, Some(gamma)) => {
                let _ = writeln!(
                    s,
                    "given K = {}: Theorem 1 certifies gamma = {gamma:.5} ({:?}, {} SDPs)",
                    fmt_gain(&g.gain),
                    a.method,
                    a.solves
                );
            }
            (c, _) => {
                let _ = writeln!(
                    s,
                    "given K = {}: not certified ({c:?}; direct solve {:?})",
                    fmt_gain(&g.gain),
                    a.direct_status
                );
            }
        }
    }
    if let Some(syn) = &report.synthesis {
        for t in &syn.targets {
            let _ = writeln!(
                s,
                "  CCL target {:.5}: {:?} after {} iterations, best certified {}",
                t.target,
                t.end,
                t.iterations,
                t.best_certified
                    .map_or_else(|| "none".to_string(), |g| format!("{g:.5}"))
            );
        }
        match &syn.best {
            Some(b) => {
                let _ = writeln!(
                    s,
                    "designed K = {}: Theorem 1 certifies gamma = {:.5} ({} CCL iterations in all)",
                    fmt_gain(&b.gain),
                    b.gamma,
                    syn.iterations.len()
                );
            }
            None => {
                let _ = writeln!(
                    s,
                    "synthesis: no certified gain ({} CCL iterations)",
                    syn.iterations.len()
                );
            }
        }
    }
    if let Some(b) = &report.best {
        let _ = writeln!(
            s,
            "best: {:?} K = {}, gamma = {:.5} (delay-free closed-loop H-inf norm {})",
            b.source,
            fmt_gain(&b.gain),
            b.gamma,
            b.delay_free_norm
                .map_or_else(|| "n/a".to_string(), |g| format!("{g:.5}"))
        );
    }
    s
}

fn write(path: &Path, text: &str) -> Result<(), (u8, String)> {
    std::fs::write(path, text).map_err(|e| (EX_CANTCREAT, format!("{}: {e}", path.display())))
}

fn run_hinf(args: &HinfArgs) -> ExitCode {
    match try_run_hinf(args) {
        Ok(code) => code,
        Err((code, message)) => {
            eprintln!("ncs design hinf: {message}");
            ExitCode::from(code)
        }
    }
}

fn try_run_hinf(args: &HinfArgs) -> Result<ExitCode, (u8, String)> {
    let cfg = load(&args.file)?;
    let report = design(&cfg).map_err(|e| (EX_CONFIG, format!("{}: {e}", args.file.display())))?;
    let out = args.out.clone().unwrap_or_else(|| {
        let stem = args
            .file
            .file_stem()
            .map_or_else(|| "hinf".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from("runs").join(format!("design-{stem}"))
    });
    std::fs::create_dir_all(&out).map_err(|e| (EX_CANTCREAT, format!("{}: {e}", out.display())))?;
    let json = serde_json::to_string_pretty(&report)
        .map_err(|e| (70, format!("serialising the report: {e}")))?;
    let report_path = out.join("hinf-report.json");
    write(&report_path, &json)?;
    if args.json {
        println!("{json}");
    } else {
        print!("{}", summary(&report));
        println!("  report: {}", report_path.display());
    }
    let Some(gains) = report.gains() else {
        eprintln!("ncs design hinf: no certified gain; no gains file written");
        return Ok(ExitCode::from(1));
    };
    let body = toml::to_string(&gains).map_err(|e| (70, format!("serialising the gains: {e}")))?;
    let text = format!(
        "# H-infinity tracking gains from `ncs design hinf {}`.\n\
         # u = K1 x_p(i_k h) + K2 x_r(i_k h); gamma certified by Theorem 1 for tau in [tau1, tau2].\n{body}",
        args.file.display()
    );
    let gains_path = out.join("hinf-gains.toml");
    write(&gains_path, &text)?;
    if !args.json {
        println!("  gains:  {}", gains_path.display());
    }
    Ok(ExitCode::SUCCESS)
}
