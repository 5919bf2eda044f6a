"""Run the scenario suite with N other CPU-bound processes on the machine (issue #16 "Under load").

    python examples/suite_under_load.py [--hogs 4] [--jobs 2] [SCENARIO_OR_DIR ...]

Starts ``--hogs`` busy-loop processes, runs ``hil run ... --jobs N --result-json`` beside them, stops
the hogs, and prints one line per scenario and a summary: every verdict, and whether any run ended with a
start-up timeout (no HEARTBEAT). Exit 0 when every scenario passed and none timed out at start-up.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenarios", nargs="*", default=[str(REPO / "scenarios")])
    p.add_argument("--hogs", type=int, default=4, help="CPU-bound processes beside the suite")
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args(argv)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            results = Path(tmp) / "results.json"
            t0 = time.monotonic()
            r = subprocess.run(
                [sys.executable, "-m", "hil.cli", "run", *args.scenarios, "--jobs", str(args.jobs), "-q",
                 "--out", str(Path(tmp) / "runs"), "--result-json", str(results)],
                cwd=REPO, capture_output=True, text=True,
            )  # fmt: skip
            wall = time.monotonic() - t0
            load = os.getloadavg()[0]
            if not results.exists():
                sys.stdout.write(r.stdout + r.stderr)
                return 2
            entries = json.loads(results.read_text())
    finally:
        for h in hogs:
            h.terminate()
        for h in hogs:
            h.wait()
    timeouts = [e for e in entries if "HEARTBEAT" in e["reason"]]
    for e in entries:
        mark = "PASS" if e["passed"] else "FAIL"
        sys.stdout.write(f"{mark} {e['scenario']}: {e['reason']} (wall {e['wall_time_s']:.1f} s)\n")
    passed = sum(e["passed"] for e in entries)
    sys.stdout.write(
        f"{passed}/{len(entries)} passed, {len(timeouts)} start-up timeouts, wall {wall:.0f} s, "
        f"{args.hogs} CPU hogs, --jobs {args.jobs}, load average {load:.1f} at the end\n"
    )
    return 0 if passed == len(entries) and not timeouts else 1


if __name__ == "__main__":
    sys.exit(main())
