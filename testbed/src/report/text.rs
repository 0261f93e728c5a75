//! The short human summary `ncs report` prints: tracking, delays, losses, real-time figures
//! and where the plots are, one line each.

use std::fmt::Write as _;

use super::metrics::Distribution;
use super::summary::{Direction, Summary};

fn dist(d: &Option<Distribution>, unit: &str) -> String {
    match d {
        Some(d) => format!(
            "mean {:.2} p50 {:.2} p99 {:.2} max {:.2} {unit}",
            d.mean, d.p50, d.p99, d.max
        ),
        None => "not recorded".into(),
    }
}

fn direction(d: &Option<Direction>) -> String {
    match d {
        Some(d) => format!(
            "{} sent, {} lost ({:.2} %, {})",
            d.sent, d.lost, d.loss_percent, d.source
        ),
        None => "not recorded".into(),
    }
}

/// A few lines of text for a terminal.
pub fn text(s: &Summary) -> String {
    let mut out = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(
        out,
        "run {} ({}), ticks {}..{} of {} ms",
        s.run.name.as_deref().unwrap_or("?"),
        s.run.strategy.as_deref().unwrap_or("strategy unknown"),
        s.run.first_tick,
        s.run.last_tick,
        s.run.period_ms
    );
    if s.run.authenticated == Some(false) && !s.nodes.is_empty() {
        let _ = writeln!(
            out,
            "  WARNING: unauthenticated run (no [nodes] key-file): any process that could reach a node's socket could command the plant"
        );
    }
    if let Some(failure) = &s.failure {
        out.push_str(&super::failure::text(failure));
    }
    for t in &s.tracking {
        let _ = write!(
            out,
            "  {:<12} IAE {:.4} {u}·s  ISE {:.4} {u}²·s  max|e| {:.4} {u}  RMS {:.4} {u}",
            t.name,
            t.error.iae,
            t.error.ise,
            t.error.max_abs_error,
            t.error.rms_error,
            u = t.unit
        );
        if let Some(n) = t.normalized_iae {
            let _ = write!(out, "  nIAE {n:.3}");
        }
        out.push('\n');
        if let (Some(energy), Some(model), Some(m)) =
            (t.control_energy, t.model_error_energy, t.time_in_mode)
        {
            let _ = writeln!(
                out,
                "  {:<12} sum(du)^2 {energy:.1}  sum(ym-y)^2 {model:.1} {u}²  ALL-OFF/MRFC/MRAFC {:.1}/{:.1}/{:.1} s",
                "",
                m.all_off,
                m.mrfc,
                m.mrafc,
                u = t.unit
            );
        }
    }
    if let Some(safety) = &s.safety {
        let _ = writeln!(
            out,
            "  safety      {} refused, {} fallbacks{}",
            safety.refused,
            safety.fallbacks,
            if safety.latched_at_end {
                ", latched at the end"
            } else {
                ""
            }
        );
    }
    let _ = writeln!(out, "  tau_sc      {}", dist(&s.delays.tau_sc_ms, "ms"));
    let _ = writeln!(out, "  tau_ca      {}", dist(&s.delays.tau_ca_ms, "ms"));
    let _ = writeln!(out, "  round trip  {}", dist(&s.delays.round_trip_ms, "ms"));
    let _ = writeln!(
        out,
        "  S->C        {}",
        direction(&s.packets.sensor_to_controller)
    );
    let _ = writeln!(
        out,
        "  C->A        {}",
        direction(&s.packets.controller_to_actuator)
    );
    if s.packets.actuator_to_controller.is_some() {
        let _ = writeln!(
            out,
            "  A->C        {}",
            direction(&s.packets.actuator_to_controller)
        );
    }
    for r in &s.relays {
        let _ = writeln!(
            out,
            "  relay {:<11} {} {}: {} received, {} delivered, {} crossings dropped, {} reordered",
            r.relay,
            r.flow,
            r.path.trim_end_matches("-path"),
            r.received,
            r.delivered,
            r.dropped,
            r.reordered
        );
    }
    for n in &s.nodes {
        if n.lateness_us.is_none()
            && n.deadline_misses.is_none()
            && n.compute_us.is_none()
            && n.clock_uncertainty_us.is_none()
        {
            continue;
        }
        let mut parts = Vec::new();
        if let Some(l) = &n.lateness_us {
            parts.push(format!(
                "lateness p50 {:.1} p99 {:.1} max {:.1} us",
                l.p50, l.p99, l.max
            ));
        }
        if let Some(m) = n.deadline_misses {
            parts.push(format!("{m} deadline misses"));
        }
        if let Some(c) = &n.compute_us {
            parts.push(format!(
                "compute p50 {:.1} p99 {:.1} max {:.1} us",
                c.p50, c.p99, c.max
            ));
        }
        if let Some(u) = n.clock_uncertainty_us {
            parts.push(format!("clock ±{u:.1} us"));
        }
        let _ = write!(out, "  {:<11} {}", n.node, parts.join(", "));
        let _ = writeln!(out, " ({})", n.source);
    }
    for w in &s.delays.true_one_way {
        let _ = writeln!(
            out,
            "  {:<17} true one-way {}, {} of {} undelivered",
            w.kind,
            dist(&w.delay_ms, "ms"),
            w.undelivered,
            w.sent
        );
    }
    for c in &s.clock_sync {
        let _ = write!(out, "  clock {:<11}", c.node);
        if let (Some(rms), Some(max)) = (c.rms_error_us, c.max_abs_error_us) {
            let _ = write!(out, " error rms {rms:.2} max {max:.2} us");
        }
        if let Some(u) = c.uncertainty_us {
            let _ = write!(out, " bound now ±{u:.2} us");
            // An old estimate's bound has grown with its rate bound: say from what.
            if let Some(at) = c.uncertainty_at_estimate_us
                && u > at * 1.05 + 0.01
            {
                let _ = write!(out, " (±{at:.2} us at the estimate)");
            }
        }
        match (
            c.statistical_uncertainty_now_us,
            c.statistical_uncertainty_us,
        ) {
            (Some(u), _) => {
                let _ = write!(out, " (2σ now ±{u:.2} us)");
            }
            (None, Some(u)) => {
                let _ = write!(out, " (2σ ±{u:.2} us)");
            }
            (None, None) => {}
        }
        if let Some(n) = c.estimates {
            let _ = write!(out, ", {n} estimate(s)");
        }
        if let Some(age) = c.latest_estimate_age_ms {
            let _ = write!(out, ", latest {:.1} s old", age * 1e-3);
        }
        match c.initial_uncertainty_us {
            Some(u) => {
                let _ = write!(out, ", initial ±{u:.2} us");
            }
            None if c.source == "uncertainty-bound" => out.push_str(", initial not recorded"),
            None => {}
        }
        if c.meets_required == Some(false) {
            out.push_str(" ABOVE the required bound");
        }
        let _ = writeln!(out, " ({})", c.source);
    }
    if let Some(n) = s.faults.actuator_applied_on_arrival {
        let _ = write!(out, "  actuator    {n} inputs applied on arrival");
        if let Some(w) = &s.faults.on_arrival_write_us {
            let _ = write!(
                out,
                ", arrival to DAQ write p50 {:.1} p99 {:.1} max {:.1} us",
                w.p50, w.p99, w.max
            );
        }
        out.push('\n');
    }
    let contacts: u64 = s.faults.stroke_limit_contacts.iter().sum();
    if contacts > 0 {
        let _ = writeln!(
            out,
            "  stroke-limit contacts {:?}",
            s.faults.stroke_limit_contacts
        );
    }
    for m in &s.missing_data {
        let _ = writeln!(
            out,
            "  MISSING DATA {:<10} {}: {}",
            m.node, m.file, m.problem
        );
    }
    if !s.plots.is_empty() {
        let _ = writeln!(out, "  plots: {}", s.plots.join(", "));
    }
    out
}
