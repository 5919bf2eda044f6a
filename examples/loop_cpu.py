"""CPU seconds per simulated second of the loop, per process, for any checkout of the harness.

    python examples/loop_cpu.py SCENARIO [--controller NAME] [--repeat N]
    PYTHONPATH=/path/to/other/checkout python examples/loop_cpu.py ...   # the same figures for another tree

Runs the scenario N times in this process (lockstep, full recording) and prints, as JSON, the minimum
and the median over the runs of the CPU time the harness (this process, recorder thread included), the
controller and the recorder's writer process spent during the runner's loop, divided by the sim time.
Unlike wall time, these barely depend on what else the machine runs, so two trees can be compared on a
busy machine (take the runs interleaved). ``hil bench run --json`` reports the same figures
(``loop_cpu_per_sim_s_median``); this script exists to measure a tree that predates them. Linux only.
Run it from a directory outside any checkout: the controller process is started with ``python -m``, which
puts the working directory ahead of ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--controller", default=None)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from hil.runner import Runner, run
    from hil.scenario import load_scenario

    samples: list[dict[str, float]] = []
    orig = Runner._loop

    def measured(self: Any, *a: Any) -> Any:
        pids = {"controller": self.proc.pid, "recorder": self.rec._proc.pid}
        c0 = {k: _cpu(p) for k, p in pids.items()}
        h0 = time.process_time()
        try:
            return orig(self, *a)
        finally:
            s = {"harness": time.process_time() - h0}
            s.update({k: _cpu(p) - c0[k] for k, p in pids.items()})
            s["sim_s"] = self.plant.t_us / 1e6
            samples.append(s)

    Runner._loop = measured  # type: ignore[method-assign]
    sc = load_scenario(args.scenario)
    out = Path(tempfile.mkdtemp(prefix="loop-cpu-"))
    for _ in range(args.repeat):
        res = run(sc, out, controller=args.controller, scenario_path=args.scenario)
        if not res.verdict.passed:
            sys.stderr.write(f"{args.scenario}: {res.verdict.reason}\n")
            return 1
    keys = ("harness", "controller", "recorder")
    per = [{k: s[k] / s["sim_s"] for k in keys} for s in samples]
    sys.stdout.write(
        json.dumps(
            {
                "scenario": str(args.scenario),
                "controller": args.controller,
                "runs": len(per),
                "cpu_per_sim_s_min": {k: round(min(p[k] for p in per), 4) for k in keys},
                "cpu_per_sim_s_median": {k: round(statistics.median(p[k] for p in per), 4) for k in keys},
                "loadavg_1min": round(os.getloadavg()[0], 1),
            }
        )
        + "\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
