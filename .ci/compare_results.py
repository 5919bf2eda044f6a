"""Compare two ``hil run DIR --result-json`` files seed for seed: every verdict and measured value.

    python .ci/compare_results.py main.json branch.json

Exit 0 when every scenario has the same exit code, verdict, reason, sim time and checks (name, measured,
bound, passed, evaluated, unit: exactly, as JSON numbers), 1 otherwise with one line per difference. Wall
time, real-time factor and the recording's path are not compared (they are the machine's, not the run's).
Used to show that a change to the loop's speed changed no result (issue 16).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

COMPARED = ("exit_code", "passed", "reason", "sim_time_s", "checks")


def differences(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> list[str]:
    """One line per scenario field that differs between the two result lists (matched by path)."""
    out: list[str] = []
    by_path = {e["path"]: e for e in b}
    for e in a:
        other = by_path.pop(e["path"], None)
        if other is None:
            out.append(f"{e['path']}: only in the first file")
            continue
        for key in COMPARED:
            if e.get(key) != other.get(key):
                out.append(f"{e['path']}: {key}: {e.get(key)!r} != {other.get(key)!r}")
    out.extend(f"{p}: only in the second file" for p in by_path)
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: compare_results.py FIRST.json SECOND.json", file=sys.stderr)
        return 2
    try:
        a, b = (json.loads(Path(p).read_text()) for p in argv)
    except (OSError, ValueError) as exc:
        print(f"compare_results: {exc}", file=sys.stderr)
        return 2
    diff = differences(a, b)
    for line in diff:
        print(line)
    n = len(a)
    print(f"{n} scenarios compared: {'identical' if not diff else f'{len(diff)} differences'}")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
