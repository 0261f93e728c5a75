#!/usr/bin/env python3
"""MRFC's output scaling gain fixed against adapted online ([controller.servo.mrfc.adapt]) on
the Ch. 7 case study: thesis-ch7-mrfc.toml and thesis-ch7-auto.toml with the thesis's K_u = 12
and started off by 2x (6 and 24), each run with `ncs sim` over several seeds of measurement
noise; prints, for the X axis, the medians and ranges of sum((r - y)^2), sum((du)^2) and
sum((y_m - y)^2) from each run's summary.json, and the median final K_u of the adapted runs
(from the law's log, RUST_LOG=ncs_supervisor=info) (docs/supervisor.md).

    scripts/thesis-ch7-adapt-table.py [--ncs PATH] [--seeds N] [--out DIR]

`--ncs` defaults to target/release/ncs (cargo build --release -p ncs --bin ncs), `--seeds` to
10 (seeds 0 .. N-1), `--out` to runs/thesis-ch7-adapt. Each run is kept in
DIR/<config>-ku<K>-<fixed|adapted>-seed<S>.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CASES = [("mrfc", 12), ("mrfc", 6), ("mrfc", 24), ("auto", 12), ("auto", 6)]


def run(ncs, config, gain, adapted, seed, out):
    target = out / f"{config}-ku{gain}-{'adapted' if adapted else 'fixed'}-seed{seed}"
    cmd = [
        str(ncs),
        "sim",
        str(ROOT / "configs" / f"thesis-ch7-{config}.toml"),
        "--seed",
        str(seed),
        "--set",
        f"controller.servo.mrfc.output-gain={float(gain)}",
        "--out",
        str(target),
        "--force",
        "--no-plots",
    ]
    if adapted:
        # The adaptation with its defaults: an empty [controller.servo.mrfc.adapt].
        cmd += ["--set", "controller.servo.mrfc.adapt.step=1.0"]
    env = dict(os.environ, RUST_LOG="ncs_supervisor=info")
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr}")
    with open(target / "summary.json", encoding="utf-8") as f:
        summary = json.load(f)
    # The law logs each adapted gain set: "MRFC scaling adapted k=.. channel=0 scaling=Scaling
    # { error: .., rate: .., output: .. }".
    final_gain = None
    for line in done.stderr.splitlines():
        if "MRFC scaling adapted" in line and "channel=0" in line:
            final_gain = float(line.split("output: ")[1].split(" ")[0].rstrip(",}"))
    return summary, final_gain


def spread(values):
    fmt = lambda v: f"{v:,.0f}"
    return f"{fmt(statistics.median(values))} [{fmt(min(values))} … {fmt(max(values))}]"


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ncs", default=str(ROOT / "target" / "release" / "ncs"))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default=str(ROOT / "runs" / "thesis-ch7-adapt"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("| config | K_u start | K_u | Σ(r − y)² mm² | Σ(Δu)² mA² | Σ(y_m − y)² mm² | final K_u x (median) |")
    print("|---|---|---|---|---|---|---|")
    for config, gain in CASES:
        for adapted in (False, True):
            tracking, energy, model, finals = [], [], [], []
            for seed in range(args.seeds):
                summary, final = run(args.ncs, config, gain, adapted, seed, out)
                x = summary["tracking"][0]
                tracking.append(x["rms-error"] ** 2 * x["samples"])
                energy.append(x["control-energy"])
                model.append(x["model-error-energy"])
                finals.append(final if final is not None else float(gain))
            final = f"{statistics.median(finals):.2f}" if adapted else "-"
            print(
                f"| {config} | {gain} | {'adapted' if adapted else 'fixed'} | {spread(tracking)} "
                f"| {spread(energy)} | {spread(model)} | {final} |",
                flush=True,
            )


if __name__ == "__main__":
    main(sys.argv[1:])
