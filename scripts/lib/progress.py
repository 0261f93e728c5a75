#!/usr/bin/env python3
"""The launchers' progress line: elapsed time and the live tracking error, on stderr.

    progress.py TAG TOTAL_MS [TRACE]

TRACE is the controller's trace (controller-trace.csv, flushed every 0.5 s of run time by the
node): the error shown is the newest row's measured output minus its reference, per output
(`y_i - r_i`, as the controller saw them; the report evaluates the plant's true output
afterwards). Without TRACE, or before its first rows, only the elapsed time is shown.

On a terminal the line is redrawn four times a second; otherwise a plain line is printed
every two seconds. Ends when the launcher that started it (its parent) is gone, on SIGTERM,
or when told so by NCS_PROGRESS=0 (then prints nothing at all).
"""

import os
import signal
import sys
import time


def error_of(header, row):
    """`y_i - r_i` of one controller-trace row, for each output with both cells."""
    # A labelled column (`r0:x-position[mm]`) goes by its name before the `:`.
    index = {name.split(":", 1)[0]: i for i, name in enumerate(header)}
    errors = []
    i = 0
    while f"r{i}" in index and f"y{i}" in index:
        r, y = row[index[f"r{i}"]], row[index[f"y{i}"]]
        errors.append(float(y) - float(r) if r and y else None)
        i += 1
    k = row[index["k"]] if "k" in index else None
    return k, errors


class Tail:
    """The newest whole row of a CSV file that grows."""

    def __init__(self, path):
        self.path, self.offset, self.partial = path, 0, b""
        self.header, self.last = None, None

    def poll(self):
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return
        self.offset += len(data)
        lines = (self.partial + data).split(b"\n")
        self.partial = lines.pop()
        for line in lines:
            cells = line.decode("utf-8", "replace").split(",")
            if self.header is None:
                self.header = cells
            elif len(cells) == len(self.header):
                self.last = cells


def line(tag, started, total_s, tail):
    elapsed = time.monotonic() - started
    text = f"{tag}: {elapsed:5.1f} s of ~{total_s:.1f} s"
    if tail is not None and tail.header and tail.last:
        k, errors = error_of(tail.header, tail.last)
        shown = "  ".join(f"e{i} {e:+.3f}" if e is not None else f"e{i} -" for i, e in enumerate(errors))
        text += f", tick {k}: tracking error (y - r) {shown}"
    return text


def main(argv):
    if os.environ.get("NCS_PROGRESS") == "0" or len(argv) not in (3, 4):
        return 0
    tag, total_s = argv[1], int(argv[2]) / 1000.0
    tail = Tail(argv[3]) if len(argv) == 4 else None
    parent = os.getppid()
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    tty = sys.stderr.isatty()
    started = time.monotonic()
    next_plain = started
    while running[0] and os.getppid() == parent:
        if tail is not None:
            tail.poll()
        now = time.monotonic()
        if tty:
            sys.stderr.write("\r\033[K" + line(tag, started, total_s, tail))
            sys.stderr.flush()
        elif now >= next_plain:
            sys.stderr.write(line(tag, started, total_s, tail) + "\n")
            sys.stderr.flush()
            next_plain += 2.0
        time.sleep(0.25)
    if tty:
        sys.stderr.write("\r\033[K")
        sys.stderr.flush()
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv))
    except (BrokenPipeError, KeyboardInterrupt):
        sys.exit(0)
