"""Helpers for the fault tests: short scenarios in tmp_path, run with the real CLI, recordings read back."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hil.record import read_json
from tests.conftest import hil, write_scenario


def run_faults(
    tmp_path: Path,
    faults: list[dict[str, Any]],
    *extra: str,
    base: str = "hover.yaml",
    timeout: float = 90,
    **overrides: Any,
) -> tuple[int, str, Path]:
    """Run a copy of ``scenarios/<base>`` with ``faults`` (GCS on a free port); (exit code, output, recording)."""
    overrides.setdefault("name", "faulty")
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = write_scenario(tmp_path / "faulty.yaml", base=base, faults=faults, **overrides)
    out = tmp_path / "out"
    r = hil("run", str(path), "--out", str(out), "-q", "--gcs-port", "0", *extra, timeout=timeout)
    recs = sorted(out.glob("*.mcap"))
    assert len(recs) == 1, r.stdout + r.stderr
    return r.returncode, r.stdout + r.stderr, recs[0]


def mavlink_times(rec: Path, msg: str, direction: str = "plant->ctrl") -> list[float]:
    """Sim times (s) at which ``msg`` frames crossed the raw MAVLink channel in ``direction``."""
    return [
        t / 1e6
        for t, d in read_json(rec, "/bus/mavlink/raw")
        if d["msg"] == msg and d["direction"] == direction
    ]


def fault_events(rec: Path) -> list[dict[str, Any]]:
    """The /fault/state messages."""
    return [d for _, d in read_json(rec, "/fault/state")]


def summary_of(rec: Path, name: str) -> dict[str, Any]:
    """The run-end summary of fault ``name``."""
    return next(d for d in fault_events(rec) if d["event"] == "summary" and d["fault"] == name)
