//! The design run with the SDP solver: Theorems 1 and 2, the report and the gains file.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use ncs_design::hinf::analysis::Certificate;
use ncs_design::hinf::{DesignReport, HinfDesignConfig, design};

use super::{EX_CANTCREAT, EX_CONFIG, HinfArgs};

/// Designs, writes `hinf-report.json` and `hinf-gains.toml`, prints the summary.
pub(super) fn design_and_write(
    args: &HinfArgs,
    cfg: &HinfDesignConfig,
) -> Result<ExitCode, (u8, String)> {
    let report = design(cfg).map_err(|e| (EX_CONFIG, format!("{}: {e}", args.file.display())))?;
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
        ncs_shell::outln!("{json}");
    } else {
        ncs_shell::out!("{}", summary(&report));
        ncs_shell::outln!("  report: {}", report_path.display());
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
        ncs_shell::outln!("  gains:  {}", gains_path.display());
    }
    Ok(ExitCode::SUCCESS)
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
