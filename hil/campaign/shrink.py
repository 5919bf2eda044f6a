"""``hil campaign shrink DIR RUN_ID``: the smallest failing scenario near a failing run.

Each parameter of the failing run in turn is moved towards its nominal value (the base scenario's, or the
parameter's ``nominal``) by bisection, for as long as the same check still fails; the seed, which has no
order, is tried at its nominal value once. The result is a complete scenario YAML that ``hil run``
reproduces with the same failing check (the last run of the shrink was that scenario).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from hil.campaign.model import Campaign
from hil.errors import InputError
from hil.scenario import parse_scenario
from hil.suite import SuiteEntry
from hil.workers import Job, WorkerPool

__all__ = ["ShrinkResult", "shrink"]


@dataclass
class ShrinkResult:
    """The written scenario, the check that still fails, the final point and every tried point."""

    path: Path
    failed_check: str
    point: dict[str, Any]
    tried: list[tuple[dict[str, Any], bool]] = field(default_factory=list)


def _load(directory: Path, run_id: str) -> tuple[Campaign, dict[str, Any]]:
    meta_file = directory / "campaign.json"
    rec_file = directory / "runs" / f"{run_id}.json"
    if not meta_file.is_file():
        raise InputError(f"{directory}: not a campaign directory (campaign.json is missing)")
    if not rec_file.is_file():
        raise InputError(f"{directory}: run {run_id!r} not found (expected runs/{run_id}.json)")
    meta = json.loads(meta_file.read_text())
    cfg = Campaign.model_validate({**meta["campaign"], "base_data": meta["base_data"]})
    rec = json.loads(rec_file.read_text())
    if rec["passed"]:
        raise InputError(f"{directory}: run {run_id} passed; only a failing run can be shrunk")
    return cfg, rec


def shrink(
    directory: Path,
    run_id: str,
    out: Path | None = None,
    *,
    steps: int = 4,
    on_step: Callable[[str], None] | None = None,
) -> ShrinkResult:
    """Shrink the failing run ``run_id`` of the campaign in ``directory``; write and return the YAML."""
    directory = Path(directory).resolve()
    cfg, rec = _load(directory, run_id)
    target = rec["failed_check"]
    point = dict(rec["params"])
    work = directory / "shrink" / run_id
    work.mkdir(parents=True, exist_ok=True)
    tried: list[tuple[dict[str, Any], bool]] = []
    n = 0

    def fails(pool: WorkerPool, pt: dict[str, Any]) -> bool:
        nonlocal n
        data, _ = cfg.resolve(pt)
        f = work / f"try{n:03d}.yaml"
        n += 1
        f.write_text(yaml.safe_dump(data, sort_keys=False))
        job = Job(parse_scenario(data, str(f)), work / "recordings", f)
        [(_, res)] = list(pool.imap_unordered([job]))
        bad = _fails_with(res, target)
        tried.append((dict(pt), bad))
        if on_step is not None:
            on_step(f"  {json.dumps(pt)}: {'fails' if bad else 'passes'} ({res.reason})")
        return bad

    with WorkerPool(1) as pool:
        for name in list(point):
            if name not in cfg.parameters:
                continue
            nominal = cfg.nominal(name)
            value = point[name]
            if not isinstance(value, int | float) or not isinstance(nominal, int | float) or value == nominal:
                continue
            if fails(pool, {**point, name: nominal}):
                point[name] = nominal
                continue
            if name == "seed":
                continue
            prm = cfg.parameters[name]
            lo, hi = float(nominal), float(value)  # lo passes, hi fails
            for _ in range(steps):
                mid = prm.finish((lo + hi) / 2)
                if mid in (prm.finish(lo), prm.finish(hi)):
                    break
                if fails(pool, {**point, name: mid}):
                    hi = mid
                else:
                    lo = mid
            point[name] = prm.finish(hi)
    data, _ = cfg.resolve(point)
    data["description"] = f"shrunk from campaign {cfg.name} run {run_id}: fails {target}"
    path = out or directory / "shrunk" / f"{run_id}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return ShrinkResult(path, target, point, tried)


def _fails_with(res: SuiteEntry, check: str) -> bool:
    if res.passed:
        return False
    if check == "run_error":
        return not res.checks or all(c.get("passed") for c in res.checks)
    return any(c["name"] == check and not c.get("passed") for c in res.checks)
