"""A suite of scenario runs: results as data, parallel runs in separate processes, JUnit XML.

Each run of a suite owns its ports (bound to port 0 per run) and its recording, so ``--jobs N`` runs
them side by side on N warm worker processes (``hil.workers``), which pay the harness's imports once.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hil.runner import RunResult
from hil.scenario import Scenario


@dataclass
class SuiteEntry:
    """One scenario's outcome as the suite reports it (JSON-serialisable)."""

    path: str
    scenario: str
    exit_code: int
    passed: bool
    reason: str
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    realtime_factor: float = 0.0
    recording: str = ""
    checks: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def from_result(cls, path: Path, res: RunResult) -> SuiteEntry:
        return cls(
            str(path),
            res.scenario,
            res.verdict.exit_code,
            res.verdict.passed,
            res.verdict.reason,
            res.sim_time_s,
            res.wall_time_s,
            res.realtime_factor,
            str(res.recording),
            [c.as_dict() for c in res.verdict.checks],
        )


def write_results(entries: list[SuiteEntry], path: Path) -> None:
    """The entries as a JSON list (what ``--result-json`` writes)."""
    path.write_text(json.dumps([asdict(e) for e in entries], indent=1))


def run_parallel(
    scenarios: list[tuple[Path, Scenario]],
    jobs: int,
    out_dir: Path,
    *,
    seed: int | None = None,
    clock_mode: str | None = None,
    controller: str | None = None,
    link: str | None = None,
    signing_key: str | None = None,
    peer: str | None = None,
    on_done: Callable[[SuiteEntry], None] | None = None,
) -> list[SuiteEntry]:
    """Run each validated scenario on ``jobs`` warm worker processes (:mod:`hil.workers`); results in
    input order. Each run is :func:`hil.runner.run` with its own ports, controller and recording, so
    verdicts and measured values are those of ``hil run FILE``, seed for seed."""
    from hil.workers import Job, WorkerPool

    batch = [
        Job(sc, out_dir, path, seed, controller, clock_mode, link, signing_key, peer)
        for path, sc in scenarios
    ]
    done: dict[int, SuiteEntry] = {}
    with WorkerPool(min(jobs, len(batch)) or 1) as pool:
        for i, entry in pool.imap_unordered(batch):
            done[i] = entry
            if on_done is not None:
                on_done(entry)
    return [done[i] for i in range(len(batch))]


def write_junit(entries: list[SuiteEntry], path: Path, suite_name: str = "aerial-hil") -> None:
    """JUnit XML: one testcase per scenario; a failed check or run error is a <failure> naming it."""
    root = ET.Element(
        "testsuite",
        name=suite_name,
        tests=str(len(entries)),
        failures=str(sum(1 for e in entries if e.exit_code == 1)),
        errors=str(sum(1 for e in entries if e.exit_code not in (0, 1))),
        time=f"{sum(e.wall_time_s for e in entries):.3f}",
    )
    for e in entries:
        case = ET.SubElement(
            root, "testcase", classname="scenarios", name=e.scenario, file=e.path, time=f"{e.wall_time_s:.3f}"
        )
        props = ET.SubElement(case, "properties")
        for c in e.checks:
            ET.SubElement(
                props,
                "property",
                name=c["name"],
                value=f"{c['measured']} (bound {c['bound']}, {'pass' if c['passed'] else 'FAIL'})",
            )
        if e.recording:
            ET.SubElement(props, "property", name="recording", value=e.recording)
        if e.exit_code == 1:
            ET.SubElement(case, "failure", message=e.reason).text = e.reason
        elif e.exit_code != 0:
            ET.SubElement(case, "error", message=e.reason).text = e.reason
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
