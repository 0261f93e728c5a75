//! `ncs analyze`: offline analysis of an experiment's controller.
//!
//! `ncs analyze stability FILE [--out CSV] [--plot DIR]` runs the thesis's stability
//! computation (Theorem 4.3, Riccati bounds, the constrained LMI bounds and the recursion of
//! Definition 4.6) for the file's `[controller.mpc]` over the grid of its `[stability]` section
//! (defaults when absent), in the modes it selects, writes the CSV (stdout without `--out`),
//! prints a per-mode summary on stderr and optionally draws the stability surfaces. See
//! `docs/mpc-stability.md`. The constrained modes solve SDPs: a build without the `sdp`
//! feature exits 69 (`EX_UNAVAILABLE`) with what to install, and runs the Riccati modes
//! (`constrained = false` in `[stability]`) as usual.

use std::path::PathBuf;
use std::process::ExitCode;

use ncs_experiment::{EXIT_CONFIG, Experiment};

mod estimation_bound;
mod explicit;

/// Arguments of `ncs analyze`.
#[derive(clap::Args, Debug)]
pub struct AnalyzeArgs {
    #[command(subcommand)]
    what: Analysis,
}

#[derive(clap::Subcommand, Debug)]
enum Analysis {
    /// Explicit MPC (thesis App. B): mpQP exploration of the box, binary search tree, tree file.
    Explicit {
        /// Experiment file with `[controller.mpc]`.
        file: PathBuf,
        /// Write the tree file here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Most regions per leaf (the thesis's N_min).
        #[arg(long, default_value_t = 100)]
        leaf_regions: usize,
        /// Explore only where the soft state bounds hold without slack (the hard problem).
        #[arg(long)]
        feasible_only: bool,
    },
    /// Chapter 5's bound on the tolerable state-estimation error (thesis Table 5.1) over a
    /// grid of horizons and terminal-weight fractions.
    EstimationBound {
        /// Experiment file with `[controller.mpc]` and optionally `[estimation-bound]`.
        file: PathBuf,
        /// Write the CSV here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also write the K_z / K_B surfaces (Figs. 5.1-5.2) as CSV here.
        #[arg(long)]
        surface: Option<PathBuf>,
    },
    /// Stability bounds of the buffered MPC (thesis Theorem 4.3) over a grid of horizons and
    /// terminal-weight fractions.
    Stability {
        /// Experiment file with `[controller.mpc]` and optionally `[stability]`.
        file: PathBuf,
        /// Write the CSV here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also draw the stability surfaces (PNG and SVG) into this directory.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
}

/// Run `ncs analyze`.
pub fn run(args: AnalyzeArgs) -> ExitCode {
    match args.what {
        Analysis::Explicit {
            file,
            out,
            leaf_regions,
            feasible_only,
        } => explicit::run(&file, out.as_deref(), leaf_regions, feasible_only),
        Analysis::EstimationBound { file, out, surface } => {
            estimation_bound::run(&file, out.as_deref(), surface.as_deref())
        }
        Analysis::Stability { file, out, plot } => {
            stability(&file, out.as_deref(), plot.as_deref())
        }
    }
}

fn stability(
    file: &std::path::Path,
    out: Option<&std::path::Path>,
    plot: Option<&std::path::Path>,
) -> ExitCode {
    use ncs_design::stability::stability_csv;
    let exp = match Experiment::load(file) {
        Ok(exp) => exp,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    let grid = exp.stability.clone().unwrap_or_default();
    // The shell owns the clock: the library only reads the stopwatch it is handed.
    let start = std::time::Instant::now();
    let stopwatch = move || start.elapsed().as_secs_f64();
    let points = match grid.evaluate(&exp.controller.mpc, Some(&stopwatch)) {
        Ok(points) => points,
        Err(e @ ncs_design::stability::StabilityError::SdpUnavailable) => {
            eprintln!(
                "ncs analyze stability: the constrained modes of [stability] (constrained, \
                 constrained-corrected): {e}"
            );
            return ExitCode::from(crate::EX_UNAVAILABLE);
        }
        Err(e) => {
            eprintln!("{}: [stability]: {e}", file.display());
            return ExitCode::from(EXIT_CONFIG as u8);
        }
    };
    eprint!("{}", stability_plot::summary(&points));
    let csv = stability_csv(&points);
    match out {
        Some(path) => {
            if let Err(e) = std::fs::write(path, csv) {
                eprintln!("ncs analyze: cannot write {}: {e}", path.display());
                return ExitCode::from(73);
            }
            ncs_shell::outln!("wrote {}", path.display());
        }
        None => ncs_shell::out!("{csv}"),
    }
    if let Some(dir) = plot {
        match stability_plot::write(&points, dir) {
            Ok(files) => ncs_shell::outln!("wrote {} in {}", files.join(", "), dir.display()),
            Err(e) => {
                eprintln!("ncs analyze: cannot plot into {}: {e}", dir.display());
                return ExitCode::from(73);
            }
        }
    }
    ExitCode::SUCCESS
}

/// The stability surfaces of the thesis's Figs. 4.3–4.4 as line families (relative degree of
/// stability against the worst-case delay `τ`, one line per horizon), its two slices (H = 25 and
/// τ = 8, one line per terminal fraction) and the boundary of the stable region (largest
/// stable `τ` against `H`), plus the text summary printed with every run.
mod stability_plot {
    use std::fmt::Write;
    use std::path::Path;

    use ncs_design::stability::{BoundSource, StabilityMode, StabilityPoint};
    use ncs_testbed::report::plot::{Figure, Line, LineStyle, Panel};

    /// Horizons drawn as the lines of a surface panel (the palette has six colours).
    const SURFACE_HORIZONS: [usize; 6] = [5, 10, 15, 20, 30, 40];
    /// The horizon of the thesis's Fig. 4.3(c) and the delay of Fig. 4.3(d).
    const SLICE_HORIZON: usize = 25;
    const SLICE_TAU: usize = 8;

    fn modes(points: &[StabilityPoint]) -> Vec<StabilityMode> {
        let mut out: Vec<StabilityMode> = Vec::new();
        for p in points {
            if !out.contains(&p.mode) {
                out.push(p.mode);
            }
        }
        out
    }

    fn fractions(points: &[StabilityPoint]) -> Vec<f64> {
        let mut out: Vec<f64> = Vec::new();
        for p in points {
            if !out.contains(&p.fraction) {
                out.push(p.fraction);
            }
        }
        out
    }

    /// The relative degree, NaN (a gap in the plot) where there is no verdict.
    fn relative(p: &StabilityPoint) -> f64 {
        p.verdict.map_or(f64::NAN, |v| v.relative)
    }

    fn line(label: String, color: usize, points: Vec<(f64, f64)>) -> Line {
        Line {
            label,
            points,
            color,
            style: LineStyle::Markers,
        }
    }

    fn mode_figure(points: &[StabilityPoint], mode: StabilityMode) -> Figure {
        let of_mode: Vec<&StabilityPoint> = points.iter().filter(|p| p.mode == mode).collect();
        let fr = fractions(points);
        let mut panels = Vec::new();
        for (i, &c) in fr.iter().enumerate() {
            let lines = SURFACE_HORIZONS
                .iter()
                .enumerate()
                .filter_map(|(k, &h)| {
                    let pts: Vec<(f64, f64)> = of_mode
                        .iter()
                        .filter(|p| p.fraction == c && p.horizon == h)
                        .map(|p| (p.tau as f64, relative(p)))
                        .collect();
                    (!pts.is_empty()).then(|| line(format!("H = {h}"), k, pts))
                })
                .collect();
            panels.push(Panel {
                title: format!("({}) P0 = {c}·U∞", (b'a' + i as u8) as char),
                x_label: "worst-case delay τ (steps)".into(),
                y_label: "relative degree of stability".into(),
                lines,
                y_from_zero: true,
                ..Default::default()
            });
        }
        let slice = |pick: &dyn Fn(&StabilityPoint) -> Option<f64>| -> Vec<Line> {
            fr.iter()
                .enumerate()
                .map(|(k, &c)| {
                    let pts = of_mode
                        .iter()
                        .filter(|p| p.fraction == c)
                        .filter_map(|p| pick(p).map(|x| (x, relative(p))))
                        .collect();
                    line(format!("P0 = {c}·U∞"), k, pts)
                })
                .collect()
        };
        let n = panels.len();
        panels.push(Panel {
            title: format!("({}) H = {SLICE_HORIZON}", (b'a' + n as u8) as char),
            x_label: "worst-case delay τ (steps)".into(),
            y_label: "relative degree of stability".into(),
            lines: slice(&|p| (p.horizon == SLICE_HORIZON).then_some(p.tau as f64)),
            y_from_zero: true,
            ..Default::default()
        });
        panels.push(Panel {
            title: format!("({}) τ = {SLICE_TAU}", (b'a' + n as u8 + 1) as char),
            x_label: "prediction horizon H (steps)".into(),
            y_label: "relative degree of stability".into(),
            lines: slice(&|p| (p.tau == SLICE_TAU).then_some(p.horizon as f64)),
            y_from_zero: true,
            ..Default::default()
        });
        let rows = panels.len().div_ceil(2);
        Figure {
            title: format!("Theorem 4.3, {} mode (thesis Figs. 4.3–4.4)", mode.name()),
            panels,
            rows,
            columns: 2,
            size: (1400, 500 * rows as u32),
        }
    }

    /// The stable delays per horizon and fraction: the largest stable `τ` (0 when none is
    /// stable) and, dashed, the smallest (a gap when none is); NaN without any verdict.
    fn boundary_figure(points: &[StabilityPoint]) -> Figure {
        let fr = fractions(points);
        let panels: Vec<Panel> = modes(points)
            .into_iter()
            .map(|mode| {
                let mut lines = Vec::new();
                for (k, &c) in fr.iter().enumerate() {
                    let mut horizons: Vec<usize> = points
                        .iter()
                        .filter(|p| p.mode == mode && p.fraction == c)
                        .map(|p| p.horizon)
                        .collect();
                    horizons.dedup();
                    let (mut largest, mut smallest) = (Vec::new(), Vec::new());
                    for h in horizons {
                        let at_h = points
                            .iter()
                            .filter(|p| p.mode == mode && p.fraction == c && p.horizon == h);
                        let mut any = false;
                        let stable: Vec<usize> = at_h
                            .filter_map(|p| {
                                any |= p.verdict.is_some();
                                p.verdict.filter(|v| v.stable).map(|_| p.tau)
                            })
                            .collect();
                        let x = h as f64;
                        let (hi, lo) = match (any, stable.iter().max(), stable.iter().min()) {
                            (false, _, _) => (f64::NAN, f64::NAN),
                            (true, Some(hi), Some(lo)) => (*hi as f64, *lo as f64),
                            _ => (0.0, f64::NAN),
                        };
                        largest.push((x, hi));
                        smallest.push((x, lo));
                    }
                    lines.push(line(format!("P0 = {c}·U∞, largest"), k, largest));
                    lines.push(Line {
                        label: format!("P0 = {c}·U∞, smallest"),
                        points: smallest,
                        color: k,
                        style: LineStyle::Dashed,
                    });
                }
                Panel {
                    title: format!("{} mode", mode.name()),
                    x_label: "prediction horizon H (steps)".into(),
                    y_label: "stable worst-case delay τ (steps)".into(),
                    lines,
                    y_from_zero: true,
                    ..Default::default()
                }
            })
            .collect();
        let rows = panels.len().div_ceil(2).max(1);
        Figure {
            title: "Delays for which Theorem 4.3 holds (largest: 0 when none)".into(),
            columns: if panels.len() > 1 { 2 } else { 1 },
            panels,
            rows,
            size: (1400, 560 * rows as u32),
        }
    }

    /// Writes `stability-<mode>.{png,svg}` and `stability-boundary.{png,svg}` into `dir`.
    pub fn write(points: &[StabilityPoint], dir: &Path) -> Result<Vec<String>, String> {
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
        let mut files = Vec::new();
        for mode in modes(points) {
            let stem = format!("stability-{}", mode.name());
            files.extend(
                mode_figure(points, mode)
                    .write(dir, &stem)
                    .map_err(|e| e.to_string())?,
            );
        }
        files.extend(
            boundary_figure(points)
                .write(dir, "stability-boundary")
                .map_err(|e| e.to_string())?,
        );
        Ok(files)
    }

    /// Per mode and fraction: stable points, the bound SDPs' outcomes and solve times.
    pub fn summary(points: &[StabilityPoint]) -> String {
        let mut s = String::new();
        for mode in modes(points) {
            for c in fractions(points) {
                let sel: Vec<&StabilityPoint> = points
                    .iter()
                    .filter(|p| p.mode == mode && p.fraction == c)
                    .collect();
                let stable = sel
                    .iter()
                    .filter(|p| p.verdict.is_some_and(|v| v.stable))
                    .count();
                let judged = sel.iter().filter(|p| p.verdict.is_some()).count();
                let _ = write!(
                    s,
                    "{} c={c}: {stable} of {judged} judged points stable ({} without a verdict)",
                    mode.name(),
                    sel.len() - judged
                );
                // One SDP per horizon: its τ rows repeat the same source.
                let mut per_h: Vec<(usize, BoundSource)> = Vec::new();
                for p in &sel {
                    if !per_h.iter().any(|(h, _)| *h == p.horizon) {
                        per_h.push((p.horizon, p.bounds));
                    }
                }
                let mut times: Vec<f64> = Vec::new();
                let mut labels: Vec<(&str, usize)> = Vec::new();
                let mut max_lambda = f64::NEG_INFINITY;
                for (_, b) in &per_h {
                    if let BoundSource::Lmi {
                        solve_seconds,
                        max_lambda: lam,
                        ..
                    } = b
                    {
                        times.extend(solve_seconds);
                        if lam.is_finite() {
                            max_lambda = max_lambda.max(*lam);
                        }
                        match labels.iter_mut().find(|(l, _)| *l == b.label()) {
                            Some((_, k)) => *k += 1,
                            None => labels.push((b.label(), 1)),
                        }
                    }
                }
                if !labels.is_empty() {
                    let list: Vec<String> =
                        labels.iter().map(|(l, k)| format!("{k} {l}")).collect();
                    let _ = write!(s, "; SDPs: {}", list.join(", "));
                    if max_lambda.is_finite() {
                        let _ = write!(s, ", max λ {max_lambda:.3}");
                    }
                }
                if !times.is_empty() {
                    times.sort_by(f64::total_cmp);
                    let _ = write!(
                        s,
                        "; solve time median {:.0} ms, max {:.0} ms",
                        times[times.len() / 2] * 1e3,
                        times[times.len() - 1] * 1e3
                    );
                }
                s.push('\n');
            }
        }
        s
    }
}
