"""Time `hil` start-up: a command's wall and CPU (median of N), or `hil run` up to the first tick.

    python examples/startup_bench.py cmd [--repeat 5] -- hil run bad.yaml
    python examples/startup_bench.py first-tick hybrid-online [--repeat 3]

``cmd`` runs the command N times and prints the median wall time and the median CPU time (user + sys of
the command and of every child it waited for). ``first-tick`` runs ``hil run`` on a 1 s hover (the default
world, which has the dock_wall wall) with the controller named, and prints the medians of the two
start-up figures ``hil run`` prints (HEARTBEAT after the controller's start, first tick after hil
started) and of the command's CPU. The load average goes with every line: compare trees in one session.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HOVER = "name: hover1\nseed: 1\nduration_s: 1\nmission: {hover: {}}\n"


def timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float, str]:
    """(wall s, CPU s of the command and its children, stdout) of one run of ``cmd``."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    wall = time.monotonic() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, p.stdout


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("cmd")
    c.add_argument("--repeat", type=int, default=5)
    c.add_argument("command", nargs="+")
    f = sub.add_parser("first-tick")
    f.add_argument("controller")
    f.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    med = statistics.median
    if args.what == "cmd":
        runs = [timed(args.command) for _ in range(args.repeat)]
        sys.stdout.write(
            f"wall {med(r[0] for r in runs):.3f} s, CPU {med(r[1] for r in runs):.3f} s "
            f"(median of {args.repeat}), load {os.getloadavg()[0]:.1f}\n"
        )
        return 0
    hb: list[float] = []
    tick: list[float] = []
    cpu: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        sc = Path(tmp) / "hover1.yaml"
        sc.write_text(HOVER)
        for i in range(args.repeat):
            cmd = [sys.executable, "-m", "hil.cli", "run", str(sc), "--controller", args.controller, "-q"]
            _, t_cpu, out = timed(cmd + ["--out", f"{tmp}/out{i}"], {**os.environ, "COLUMNS": "300"})
            m = re.search(r"HEARTBEAT ([0-9.]+) s after its start, first tick ([0-9.]+) s", out)
            if m is None:
                sys.stderr.write(out[-2000:])
                return 1
            hb.append(float(m.group(1)))
            tick.append(float(m.group(2)))
            cpu.append(t_cpu)
    sys.stdout.write(
        f"{args.controller}: first tick {med(tick):.2f} s, HEARTBEAT {med(hb):.2f} s, CPU of the command "
        f"{med(cpu):.2f} s (median of {args.repeat}), load {os.getloadavg()[0]:.1f}\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
