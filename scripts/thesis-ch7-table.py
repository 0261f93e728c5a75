#!/usr/bin/env python3
"""Thesis Table 7.8 from the controller node: the four configs of the Ch. 7 case study, each run
with `ncs sim` over several seeds of measurement noise; prints the medians and ranges of the X
axis's control energy sum((du)^2) and model error sum((y_m - y)^2) from each run's summary.json,
and the time per mode (docs/supervisor.md).

    scripts/thesis-ch7-table.py [--ncs PATH] [--seeds N] [--out DIR]

`--ncs` defaults to target/release/ncs (cargo build --release -p ncs), `--seeds` to 10 (seeds
0 .. N-1), `--out` to runs/thesis-ch7-table. Each run is kept in DIR/<config>-seed<S>.
"""

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUNS = ["pid", "mrafc", "mrfc", "auto"]
# Thesis Table 7.8: control energy (x 10^4), tracking error (x 10^3), as printed.
THESIS = {
    "pid": (4.638, 28.674),
    "mrafc": (8.073, 12.024),
    "mrfc": (26.854, 0.691),
    "auto": (15.060, 9.245),
}


def run(ncs, config, seed, out):
    target = out / f"{config}-seed{seed}"
    cmd = [
        str(ncs),
        "sim",
        str(ROOT / "configs" / f"thesis-ch7-{config}.toml"),
        "--seed",
        str(seed),
        "--out",
        str(target),
        "--force",
    ]
    if seed != 0:
        cmd.append("--no-plots")
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}")
    with open(target / "summary.json", encoding="utf-8") as f:
        return json.load(f)


def spread(values, fmt):
    return f"{fmt(statistics.median(values))} [{fmt(min(values))} … {fmt(max(values))}]"


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ncs", default=str(ROOT / "target" / "release" / "ncs"))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default=str(ROOT / "runs" / "thesis-ch7-table"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = {}
    for config in RUNS:
        energy, error, modes = [], [], []
        for seed in range(args.seeds):
            summary = run(args.ncs, config, seed, out)
            x = summary["tracking"][0]
            energy.append(x["control-energy"])
            error.append(x["model-error-energy"])
            m = x["time-in-mode"]
            modes.append((m["all-off"], m["mrfc"], m["mrafc"]))
        rows[config] = (energy, error, modes)
    integer = lambda v: f"{v:,.0f}"
    print("| run | Σ(Δu)² mA² | thesis ×10⁴ mA² | Σ(y_m − y)² mm² | thesis ×10³ mm² | ALL-OFF / MRFC / MRAFC s (median) |")
    print("|---|---|---|---|---|---|")
    for config in RUNS:
        energy, error, modes = rows[config]
        median_modes = "/".join(
            f"{statistics.median(m[i] for m in modes):.1f}" for i in range(3)
        )
        te, tr = THESIS[config]
        print(
            f"| {config} | {spread(energy, integer)} | {te} | {spread(error, integer)} | {tr} | {median_modes} |"
        )
    med = {c: (statistics.median(rows[c][0]), statistics.median(rows[c][1])) for c in RUNS}
    energy_order = sorted(RUNS, key=lambda c: med[c][0])
    error_order = sorted(RUNS, key=lambda c: med[c][1])
    print()
    print("energy order (medians):", " < ".join(energy_order), "; thesis: pid < mrafc < auto < mrfc")
    print("error order (medians): ", " < ".join(error_order), "; thesis: mrfc < auto < mrafc < pid")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
