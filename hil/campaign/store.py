"""A campaign's results directory: one small JSON file per finished run, compacted to Parquet.

Layout of ``DIR``::

    campaign.json            the campaign as run (file, base scenario data, parameters, code version)
    scenarios/KEY.yaml       each run's resolved scenario (``hil run`` reproduces the run from it)
    recordings/KEY/          its recording, kept by the ``--keep`` policy
    runs/KEY.json            its record, written once it finished (atomically: a file appears whole)
    results.parquet          one row per run: parameters, verdict, every check's measured value, wall time

A run's KEY hashes its resolved scenario, seed and the code version, so a rerun skips what is done and a
campaign killed midway loses only the runs that were in flight. Parquet (pyarrow) because a campaign is
a table that pandas, polars, DuckDB and Foxglove-free notebooks read column by column.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

__all__ = ["Store", "code_version", "run_key"]


@cache
def code_version() -> str:
    """A hash of the harness, controller and fault sources (what a run's result depends on)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[2]
    for pkg in ("hil", "controllers", "faults"):
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def run_key(data: dict[str, Any], seed: int) -> str:
    """The run's identity: its resolved scenario, its seed and the code version."""
    blob = json.dumps({"scenario": data, "seed": seed, "code": code_version()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _scalar(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, dict | list):
        return json.dumps(v, sort_keys=True)
    return v


@dataclass
class Store:
    """The files of one campaign directory."""

    root: Path

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    @property
    def runs_dir(self) -> Path:
        return self.root / "runs"

    def scenario_file(self, key: str) -> Path:
        return self.root / "scenarios" / f"{key}.yaml"

    def recording_dir(self, key: str) -> Path:
        return self.root / "recordings" / key

    @property
    def parquet(self) -> Path:
        return self.root / "results.parquet"

    def done_keys(self) -> set[str]:
        """Keys of the runs that finished (a ``.tmp`` left by a kill is not one)."""
        if not self.runs_dir.is_dir():
            return set()
        return {p.stem for p in self.runs_dir.glob("*.json")}

    def write_record(self, record: dict[str, Any]) -> None:
        """Write one run's record whole (tmp + fsync + rename), so a kill leaves it complete or absent."""
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        final = self.runs_dir / f"{record['run_id']}.json"
        tmp = final.with_suffix(f".{os.getpid()}.tmp")
        with open(tmp, "w") as f:
            json.dump(record, f, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)

    def records(self) -> list[dict[str, Any]]:
        """Every finished run's record, in campaign order (``index``)."""
        out = []
        for p in self.runs_dir.glob("*.json") if self.runs_dir.is_dir() else []:
            try:
                out.append(json.loads(p.read_text()))
            except (OSError, json.JSONDecodeError):
                continue  # cannot happen with write_record; a hand-edited file is skipped, not fatal
        return sorted(out, key=lambda r: (r.get("index", 0), r["run_id"]))

    def compact(self) -> Path:
        """Write ``results.parquet`` from the per-run records: one row per run, flat columns."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        rows = [flat_row(r) for r in self.records()]
        cols: dict[str, list[Any]] = {}
        for r in rows:
            for k in r:
                cols.setdefault(k, [])
        for r in rows:
            for k in cols:
                cols[k].append(r.get(k))
        table = pa.table({k: _column(v) for k, v in cols.items()})
        tmp = self.parquet.with_suffix(".parquet.tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.parquet)
        return self.parquet

    def table(self) -> list[dict[str, Any]]:
        """The rows of ``results.parquet`` (compacted first), as dicts."""
        import pyarrow.parquet as pq

        self.compact()
        return pq.read_table(self.parquet).to_pylist()


def _column(values: list[Any]) -> Any:
    import pyarrow as pa

    kinds = {type(v) for v in values if v is not None}
    if kinds == {bool}:
        return pa.array(values, pa.bool_())
    if kinds == {int}:
        return pa.array(values, pa.int64())
    if kinds and kinds <= {int, float}:
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else str(v) for v in values], pa.string())


def flat_row(rec: dict[str, Any]) -> dict[str, Any]:
    """A record as one flat row: ``param.PATH``, ``measured.CHECK``, ``passed.CHECK`` and the run's fields."""
    row = {k: _scalar(v) for k, v in rec.items() if k not in ("params", "checks")}
    for k, v in rec.get("params", {}).items():
        row[f"param.{k}"] = _scalar(v)
    for c in rec.get("checks", []):
        m = c.get("measured")
        row[f"measured.{c['name']}"] = float(m) if isinstance(m, int | float) else math.nan
        row[f"passed.{c['name']}"] = bool(c.get("passed"))
    return row
