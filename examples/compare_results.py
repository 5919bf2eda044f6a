"""Compare two ``hil run DIR --result-json`` files seed for seed: every verdict and measured value.

    python examples/compare_results.py main.json branch.json

Exit 0 when every lockstep scenario has the same exit code, verdict, reason, sim time and checks (name,
measured, bound, passed, evaluated, unit: exactly, as JSON numbers), 1 otherwise with one line per
difference. Wall time, real-time factor and the recording's path are not compared (they are the machine's,
not the run's), and neither are scenarios whose file says ``clock: {mode: realtime}``: their unit runs on
its own wall clock, so two runs of the same seed differ anyway (they are listed as not compared). Used to
show that a change to the loop's speed changed no result (issue 16).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import yaml

COMPARED = ("exit_code", "passed", "reason", "sim_time_s", "checks")


def realtime(path: str) -> bool:
    """Whether the scenario file at ``path`` runs on the wall clock (False when it cannot be read)."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError):
        return False
    clock = doc.get("clock") if isinstance(doc, dict) else None
    return isinstance(clock, dict) and clock.get("mode") == "realtime"


def differences(
    a: list[dict[str, Any]], b: list[dict[str, Any]], skipped: list[str] | None = None
) -> list[str]:
    """One line per scenario field that differs between the two result lists (matched by path); the paths
    of real-time scenarios go to ``skipped`` instead."""
    out: list[str] = []
    by_path = {e["path"]: e for e in b}
    for e in a:
        other = by_path.pop(e["path"], None)
        if other is None:
            out.append(f"{e['path']}: only in the first file")
            continue
        if realtime(e["path"]):
            if skipped is not None:
                skipped.append(e["path"])
            continue
        for key in COMPARED:
            if e.get(key) != other.get(key):
                out.append(f"{e['path']}: {key}: {e.get(key)!r} != {other.get(key)!r}")
    out.extend(f"{p}: only in the second file" for p in by_path)
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        sys.stderr.write("usage: compare_results.py FIRST.json SECOND.json\n")
        return 2
    try:
        a, b = (json.loads(Path(p).read_text()) for p in argv)
    except (OSError, ValueError) as exc:
        sys.stderr.write(f"compare_results: {exc}\n")
        return 2
    skipped: list[str] = []
    diff = differences(a, b, skipped)
    for line in diff:
        sys.stdout.write(line + "\n")
    for path in skipped:
        sys.stdout.write(f"{path}: not compared (real time)\n")
    n = len(a) - len(skipped)
    sys.stdout.write(f"{n} scenarios compared: {'identical' if not diff else f'{len(diff)} differences'}\n")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
