"""The blackout_envelope campaign by blackout duration (blackout start distance / approach speed, s).

    python examples/blackout_duration_table.py campaigns-out/blackout_envelope

Reads the campaign's results.parquet (``hil campaign report DIR`` writes it) and prints a Markdown
table: runs, passed, and how often each check failed, per duration bin.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import pyarrow.parquet as pq

BINS = [(0.0, 1.25), (1.25, 2.0), (2.0, 3.0), (3.0, 5.0), (5.0, 11.0)]
CHECKS = ("estimator_error", "docked_within", "min_force_in_contact")


def main(directory: str) -> None:
    rows = pq.read_table(Path(directory) / "results.parquet").to_pylist()
    head = "| blackout duration (s) | runs | passed | " + " | ".join(f"{c} failed" for c in CHECKS)
    sys.stdout.write(head + " | estimator error, median (m) |\n|" + " --- |" * (len(CHECKS) + 4) + "\n")
    for lo, hi in BINS:
        sel = [
            r
            for r in rows
            if lo <= r["param.faults[0].trigger.below_m"] / r["param.mission.dock.approach_speed_m_s"] < hi
        ]
        fails = [sum(1 for r in sel if r.get(f"passed.{c}") is False) for c in CHECKS]
        errs = [
            r["measured.estimator_error"]
            for r in sel
            if r.get("measured.estimator_error") == r.get("measured.estimator_error")
        ]
        med = f"{statistics.median(errs):.3f}" if errs else "-"
        cells = " | ".join(str(n) for n in fails)
        sys.stdout.write(
            f"| {lo:g}-{hi:g} | {len(sel)} | {sum(bool(r['passed']) for r in sel)} | {cells} | {med} |\n"
        )


if __name__ == "__main__":
    main(sys.argv[1])
