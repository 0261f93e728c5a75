#!/usr/bin/env python3
"""Load an ncs run directory (written by `ncs sim` or collected from the daemons) for analysis.

Standard library only; with pandas installed, traces come as DataFrames instead (set
NCS_RUN_NO_PANDAS=1, or pass use_pandas=False, to keep the plain form).

    import ncs_run
    run = ncs_run.load("runs/default-1")
    run.summary["tracking"][0]["iae"]           # summary.json as a dict
    plant = run.traces["plant-trace"]           # {column: [values]} (or a DataFrame)
    plant["t_s"], plant["y_true0"]              # seconds from the epoch, true output 0
    run.label("y_true0")                        # 'y_true0: x-position (mm)'

Every trace's first column `t_s` is the row's time in seconds from the run's epoch (empty
before the node knew its epoch); the raw reference-time nanoseconds (`t_ns`, `deadline_ns`,
...) are beside it. Columns sized by the plant are numbered and labelled with the plant
signal in the file (`y_true0:x-position[mm]`); the loader names them by the part before the
`:` (`y_true0`) and keeps the labels in `run.columns[trace][name]`; `run.signal(column)` gives
the (name, unit) of the plant signal behind one. Empty cells are None; numbers are int or
float; the rest stays text.

Run as a script, it prints what it read: `python3 ncs_run.py RUN_DIR`.
"""

import csv
import json
import os
import re
import sys

# Column groups (the numbered columns) by the plant signal they follow.
OUTPUT_GROUPS = ("y_true", "y", "yhat", "r")
INPUT_GROUPS = ("u_applied", "u")


def _cell(text):
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def column_name(column):
    """The name of a header column: `y_true0` of `y_true0:x-position[mm]`."""
    return column.split(":", 1)[0]


def read_header(path):
    """{name: whole header column} of a trace."""
    with open(path, newline="") as f:
        header = next(csv.reader(f), None) or []
    return {column_name(c): c for c in header}


def read_trace(path):
    """One trace as {column name: [values]}, standard library only."""
    with open(path, newline="") as f:
        rows = csv.reader(f)
        header = next(rows, None)
        if header is None:
            return {}
        header = [column_name(c) for c in header]
        table = {name: [] for name in header}
        for row in rows:
            # A last line cut by a killed node is shorter than the header: padded with None.
            for i, name in enumerate(header):
                table[name].append(_cell(row[i]) if i < len(row) else None)
    return table


def _pandas(use_pandas):
    if use_pandas is False or os.environ.get("NCS_RUN_NO_PANDAS"):
        return None
    try:
        import pandas
    except ImportError:
        if use_pandas:
            raise
        return None
    return pandas


class Run:
    """A run directory: its summary, stats, traces and the plant's signal names and units."""

    def __init__(self, directory, use_pandas=None):
        self.directory = directory
        self.summary = self._json("summary.json")
        self.plant_stats = self._json("plant-stats.json") or {}
        self.outputs = [(s.get("name", ""), s.get("unit", "")) for s in self.plant_stats.get("outputs", [])]
        self.inputs = [(s.get("name", ""), s.get("unit", "")) for s in self.plant_stats.get("inputs", [])]
        self.epoch_ns = self.plant_stats.get("epoch-ns")
        pandas = _pandas(use_pandas)
        self.traces = {}
        self.columns = {}
        for name in sorted(os.listdir(directory)):
            path = os.path.join(directory, name)
            if not name.endswith(".csv") or not os.path.isfile(path) or os.path.getsize(path) == 0:
                continue
            stem = name[: -len(".csv")]
            self.columns[stem] = read_header(path)
            if pandas:
                self.traces[stem] = pandas.read_csv(path).rename(columns=column_name)
            else:
                self.traces[stem] = read_trace(path)

    def _json(self, name):
        path = os.path.join(self.directory, name)
        if not os.path.isfile(path):
            return None
        with open(path) as f:
            return json.load(f)

    def signal(self, column):
        """(name, unit) of the plant signal behind a numbered column (`y_true1`, `u0`), or None."""
        m = re.fullmatch(r"([a-z_]+?)(\d+)", column)
        if not m:
            return None
        group, i = m.group(1), int(m.group(2))
        signals = self.outputs if group in OUTPUT_GROUPS else self.inputs if group in INPUT_GROUPS else []
        return signals[i] if i < len(signals) else None

    def label(self, column):
        """An axis label for a column: `y_true0: x-position (mm)`, `t_s: time (s)`."""
        if column == "t_s":
            return "t_s: time from the epoch (s)"
        s = self.signal(column)
        if s is None:
            return column
        name, unit = s
        return f"{column}: {name} ({unit})" if unit else f"{column}: {name}"


def load(directory, use_pandas=None):
    """The run directory `directory` (see the module's documentation)."""
    return Run(directory, use_pandas)


def _rows(table):
    if hasattr(table, "shape"):
        return table.shape[0]
    return len(next(iter(table.values()), []))


def _column(table, name):
    values = table[name]
    return list(values) if hasattr(values, "tolist") else values


def main(argv):
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[0], file=sys.stderr)
        print("usage: ncs_run.py RUN_DIR", file=sys.stderr)
        return 64
    run = load(argv[1])
    for name, table in run.traces.items():
        print(f"{name}.csv: {_rows(table)} rows")
    for t in (run.summary or {}).get("tracking", []):
        print(f"tracking {t['name']}: iae {t['iae']!r} {t['unit']}·s, max |e| {t['max-abs-error']!r}")
    plant = run.traces.get("plant-trace")
    for name, column in run.columns.get("plant-trace", {}).items():
        if column != name:
            print(f"plant-trace column {column}")
    if plant is not None and run.epoch_ns is not None:
        # The time column against the raw nanoseconds and the epoch.
        for t_s, t_ns in zip(_column(plant, "t_s"), _column(plant, "t_ns")):
            if t_s is not None and abs(t_s - (t_ns - run.epoch_ns) * 1e-9) > 1e-9:
                print(f"t_s {t_s} is not t_ns {t_ns} less the epoch {run.epoch_ns}", file=sys.stderr)
                return 65
        print("t_s checked against t_ns")
        for column in ("y_true0", "u_applied0"):
            if column in plant:
                print(run.label(column))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
