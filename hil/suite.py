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
from typing import TYPE_CHECKING, Any

from hil.scenario import Scenario

if TYPE_CHECKING:  # the runner (MuJoCo, protobuf, pymavlink) is imported by whoever runs
    from hil.runner import RunResult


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
    cpu_s: float = 0.0  # CPU seconds of the run in its worker (harness and controller), when on a pool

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
    profile: str | None = None,
    gcs_port: int | None = None,
    gcs_wait_s: float | None = None,
    on_done: Callable[[SuiteEntry], None] | None = None,
) -> list[SuiteEntry]:
    """Run each validated scenario on ``jobs`` warm worker processes (:mod:`hil.workers`); results in
    input order. Each run is :func:`hil.runner.run` with its own ports, controller and recording, so
    verdicts and measured values are those of ``hil run FILE``, seed for seed."""
    from hil.workers import Job, WorkerPool

    batch = [
        Job(
            sc,
            out_dir,
            path,
            seed,
            controller,
            clock_mode,
            link,
            signing_key,
            peer,
            profile,
            gcs_port,
            gcs_wait_s,
        )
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
    """JUnit XML: one testcase per scenario; a failed check is a <failure>, a run error an <error>.

    Valid against the Jenkins junit-4 and xunit junit-10 schemas (tests/data/*.xsd), which many CI servers
    enforce: no <properties> or ``file`` on a testcase. The check table goes in the testcase's
    <system-out>, each recording in a suite-level property ``recording.<scenario>``.
    """
    root = ET.Element(
        "testsuite",
        name=suite_name,
        tests=str(len(entries)),
        failures=str(sum(1 for e in entries if e.exit_code == 1)),
        errors=str(sum(1 for e in entries if e.exit_code not in (0, 1))),
        skipped="0",
        time=f"{sum(e.wall_time_s for e in entries):.3f}",
    )
    recordings = [(e.scenario, e.recording) for e in entries if e.recording]
    if recordings:  # junit-4 wants at least one <property> inside <properties>
        props = ET.SubElement(root, "properties")
        for scenario, rec in recordings:
            ET.SubElement(props, "property", name=f"recording.{scenario}", value=rec)
    for e in entries:
        case = ET.SubElement(
            root, "testcase", classname="scenarios", name=e.scenario, time=f"{e.wall_time_s:.3f}"
        )
        if e.exit_code == 1:
            ET.SubElement(case, "failure", message=e.reason, type="verdict").text = e.reason
        elif e.exit_code != 0:
            ET.SubElement(case, "error", message=e.reason, type="run error").text = e.reason
        lines = [f"{e.path}: {'PASS' if e.passed else 'FAIL'}: {e.reason}"]
        for c in e.checks:
            result = "not evaluated" if c.get("evaluated") is False else "pass" if c["passed"] else "FAIL"
            unit = f" {c['unit']}" if c.get("unit") else ""
            lines.append(f"{c['name']}: measured {c['measured']}{unit}, bound {c['bound']}{unit}: {result}")
        if e.recording:
            lines.append(f"recording: {e.recording}")
        ET.SubElement(case, "system-out").text = "\n".join(lines)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
