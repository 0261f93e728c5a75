#!/usr/bin/env python3
"""Figures of a soak run: memory growth per process and deadline drift per node.

    python3 scripts/lib/soak_figures.py RUN_DIR [SAMPLE_SECONDS]

Reads RUN_DIR/rss.csv (written by scripts/soak.sh), the node traces and summary.json; writes
RUN_DIR/soak.json and RUN_DIR/soak.txt. Why these figures: a leak shows as RSS that keeps
rising after the warm-up (the first minute: allocator arenas, trace buffers, clock-sync
history fill up), and a timer that slips shows as a median lateness that rises between the
first and the last minute of the run. The RSS baseline is therefore the first sample taken one
minute or more after the first sample, and lateness is compared over whole minutes at both ends.
"""

import csv
import json
import pathlib
import statistics
import sys

# Per node: its trace, the column with the tick's scheduled time, the lateness column.
TRACES = {
    "sensor": ("sensor-trace.csv", "sampled_at_ns", "lateness_ns"),
    "controller": ("controller-trace.csv", "deadline_ns", "lateness_ns"),
    "actuator": ("actuator-trace.csv", "deadline_ns", "lateness_ns"),
}
WARMUP_S = 60.0


def percentile(sorted_values, q):
    if not sorted_values:
        return None
    i = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[i]


def lateness_stats(values_us):
    v = sorted(values_us)
    if not v:
        return None
    return {
        "count": len(v),
        "p50-us": statistics.median(v),
        "p99-us": percentile(v, 0.99),
        "max-us": v[-1],
    }


def memory(run):
    path = run / "rss.csv"
    if not path.exists():
        return {}
    series = {}
    with path.open() as f:
        for row in csv.DictReader(f):
            series.setdefault(row["process"], []).append((float(row["time_s"]), int(row["rss_kb"])))
    out = {}
    for name, samples in series.items():
        samples.sort()
        t0 = samples[0][0]
        after = [s for s in samples if s[0] - t0 >= WARMUP_S]
        base = after[0] if after else samples[0]
        last = samples[-1]
        out[name] = {
            "samples": len(samples),
            "span-s": round(last[0] - t0, 1),
            "rss-first-kb": samples[0][1],
            "rss-after-warmup-kb": base[1],
            "rss-last-kb": last[1],
            "rss-max-kb": max(s[1] for s in samples),
            "growth-after-warmup-kb": last[1] - base[1],
        }
    return out


def drift(run, period_ns):
    out = {}
    for node, (file, time_col, late_col) in TRACES.items():
        path = run / file
        if not path.exists():
            continue
        rows = []
        with path.open() as f:
            for row in csv.DictReader(f):
                try:
                    rows.append((int(row[time_col]), int(row[late_col])))
                except (KeyError, TypeError, ValueError):
                    continue
        if not rows:
            continue
        rows.sort()
        t0, t1 = rows[0][0], rows[-1][0]
        minute = 60_000_000_000
        first = [late / 1e3 for t, late in rows if t - t0 < minute]
        last = [late / 1e3 for t, late in rows if t1 - t < minute]
        first_s, last_s = lateness_stats(first), lateness_stats(last)
        late_ticks = sum(1 for _, late in rows if period_ns and late > period_ns)
        out[node] = {
            "ticks": len(rows),
            "span-s": round((t1 - t0) / 1e9, 1),
            "first-minute": first_s,
            "last-minute": last_s,
            "median-drift-us": round(last_s["p50-us"] - first_s["p50-us"], 3),
            "later-than-one-period": late_ticks,
        }
    return out


def period_of(run):
    try:
        import tomllib

        doc = tomllib.loads((run / "experiment.toml").read_text())
        p = str(doc.get("run", {}).get("period", "10ms"))
    except (OSError, ValueError, ImportError):
        return 10_000_000
    for unit, scale in (("ms", 1_000_000), ("us", 1_000), ("ns", 1), ("s", 1_000_000_000)):
        if p.endswith(unit):
            try:
                return int(float(p[: -len(unit)]) * scale)
            except ValueError:
                break
    return 10_000_000


def main():
    run = pathlib.Path(sys.argv[1])
    period_ns = period_of(run)
    misses = {}
    summary = run / "summary.json"
    if summary.exists():
        for n in json.loads(summary.read_text()).get("nodes", []):
            misses[n.get("node")] = {"deadline-misses": n.get("deadline-misses"), "skipped": n.get("skipped")}
    figures = {"run": str(run), "period-ns": period_ns, "memory": memory(run), "lateness": drift(run, period_ns)}
    for node, m in misses.items():
        figures["lateness"].setdefault(node, {}).update(m)
    (run / "soak.json").write_text(json.dumps(figures, indent=2) + "\n")

    lines = [f"soak figures for {run}"]
    lines.append("  memory (VmRSS, kB): after the first minute -> at the end (growth), max, samples")
    for name, m in sorted(figures["memory"].items()):
        lines.append(
            f"    {name:<17} {m['rss-after-warmup-kb']:>7} -> {m['rss-last-kb']:>7} "
            f"({m['growth-after-warmup-kb']:+d}), max {m['rss-max-kb']}, {m['samples']} samples over {m['span-s']} s"
        )
    lines.append("  tick lateness (us): first minute p50/p99/max -> last minute p50/p99/max, drift of p50")
    for node, d in figures["lateness"].items():
        if "first-minute" not in d:
            continue
        f, l = d["first-minute"], d["last-minute"]
        lines.append(
            f"    {node:<11} {f['p50-us']:.1f}/{f['p99-us']:.1f}/{f['max-us']:.1f} -> "
            f"{l['p50-us']:.1f}/{l['p99-us']:.1f}/{l['max-us']:.1f}, drift {d['median-drift-us']:+.1f}; "
            f"{d['ticks']} ticks over {d['span-s']} s, {d['later-than-one-period']} later than one period, "
            f"deadline misses {d.get('deadline-misses')}, skipped {d.get('skipped')}"
        )
    (run / "soak.txt").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
