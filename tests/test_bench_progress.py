"""``hil bench controller`` shows its progress (issue 18, item 18): off a terminal, one plain line per
stage on stderr, while stdout stays the JSON figures."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.timeout(900)
def test_bench_controller_reports_each_stage_on_stderr() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "hil.cli", "bench", "controller", "--states", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=880,
    )
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stderr.splitlines() if ln.startswith("bench: [")]
    assert len(lines) == 10, done.stderr  # 3 feasible-state sets, 2 solvers x 3 subsystems, the explicit law
    assert [ln.split("]")[0] for ln in lines] == [f"bench: [{i}/10" for i in range(1, 11)]
    assert lines[0].endswith("feasible states lon") and lines[-1].endswith("explicit law (tables, lookups)")
    figures = json.loads(done.stdout)
    assert figures["n_states"] == 2 and set(figures["solvers"]) == {"daqp", "osqp"}
    # the compiled kernel alone beside the law, per subsystem, on the same states
    kernel = figures["explicit"]["explicit"]["kernel"]
    assert all(kernel[s]["n"] == 2 and "p99_us" in kernel[s] for s in ("lon", "lat", "alt"))
