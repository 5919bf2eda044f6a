"""The campaign loop: points -> resolved scenarios -> runs on a backend -> per-run records -> Parquet."""

from __future__ import annotations

import copy
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from hil.campaign.backends import make_backend
from hil.campaign.model import Campaign
from hil.campaign.samplers import mode_switch_times, points
from hil.campaign.store import Store, code_version, run_key
from hil.scenario import parse_scenario
from hil.suite import SuiteEntry
from hil.workers import Job

__all__ = ["CampaignRun", "PlannedRun", "plan", "run_campaign"]

Keep = Literal["all", "failures", "none"]


@dataclass(frozen=True)
class PlannedRun:
    """One run of the campaign: its point, resolved scenario data, seed and key."""

    index: int
    key: str
    point: dict[str, Any]
    data: dict[str, Any]
    seed: int


@dataclass
class CampaignRun:
    """What :func:`run_campaign` did: runs planned, skipped (already done), run now, failed so far."""

    planned: int
    skipped: int
    ran: int
    failed: int
    switch_times_s: list[float]
    parquet: Path


def nominal_switch_times(cfg: Campaign, store: Store, backend: Any) -> list[float]:
    """Run the base scenario without faults or checks and return its mode-switch times (s)."""
    s = cfg.sampler
    data = copy.deepcopy(cfg.base_data)
    data["faults"], data["checks"] = [], []
    path = store.root / "nominal" / "scenario.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    job = Job(parse_scenario(data, str(path)), (store.root / "nominal").resolve(), path.resolve())
    [(_, out)] = list(backend.imap_unordered([job]))
    if not out.recording or not Path(out.recording).exists():
        raise RuntimeError(f"nominal run of {cfg.base_path} produced no recording: {out.reason}")
    times = mode_switch_times(Path(out.recording), s.signal, s.switches)
    (store.root / "nominal" / "switch_times.json").write_text(json.dumps(times))
    return times


def plan(cfg: Campaign, switch_times_s: list[float] | None, max_runs: int | None) -> list[PlannedRun]:
    """Every run of the campaign, in order; ``max_runs`` keeps the first N."""
    pts = points(cfg, switch_times_s)
    limit = max_runs if max_runs is not None else cfg.max_runs
    if limit is not None:
        pts = pts[:limit]
    out = []
    for i, pt in enumerate(pts):
        data, seed = cfg.resolve(pt)
        out.append(PlannedRun(i, run_key(data, seed), pt, data, seed))
    return out


def _record(run: PlannedRun, out: SuiteEntry, recording: str) -> dict[str, Any]:
    failed = [c["name"] for c in out.checks if not c.get("passed")]
    return {
        "run_id": run.key,
        "index": run.index,
        "seed": run.seed,
        "params": run.point,
        "passed": out.passed,
        "exit_code": out.exit_code,
        "reason": out.reason,
        "failed_check": failed[0] if failed else ("" if out.passed else "run_error"),
        "checks": out.checks,
        "wall_time_s": out.wall_time_s,
        "sim_time_s": out.sim_time_s,
        "realtime_factor": out.realtime_factor if out.realtime_factor != float("inf") else None,
        "recording": recording,
        "code_version": code_version(),
    }


def run_campaign(
    cfg: Campaign,
    out_dir: Path,
    *,
    backend: str = "local",
    jobs: int = 2,
    address: str | None = None,
    max_runs: int | None = None,
    keep: Keep = "failures",
    on_planned: Callable[[int, int], None] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> CampaignRun:
    """Run every planned run not already recorded in ``out_dir``; one record per finished run.

    ``on_planned(total, skipped)`` once the plan is known; ``on_done(record)`` after each run.
    """
    store = Store(Path(out_dir).resolve())
    store.root.mkdir(parents=True, exist_ok=True)
    with make_backend(backend, jobs, address) as be:
        switch: list[float] = []
        if cfg.sampler.kind == "mode_transitions":
            cached = store.root / "nominal" / "switch_times.json"
            switch = (
                json.loads(cached.read_text()) if cached.exists() else nominal_switch_times(cfg, store, be)
            )
        runs = plan(cfg, switch, max_runs)
        (store.root / "campaign.json").write_text(
            json.dumps(
                {
                    "campaign": cfg.model_dump(mode="json", exclude={"base_data"}),
                    "base_data": cfg.base_data,
                    "code_version": code_version(),
                    "switch_times_s": switch,
                    "planned": len(runs),
                },
                indent=1,
            )
        )
        done = store.done_keys()
        todo = [r for r in runs if r.key not in done]
        if on_planned is not None:
            on_planned(len(runs), len(runs) - len(todo))
        batch = []
        for r in todo:
            f = store.scenario_file(r.key)
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text(yaml.safe_dump(r.data, sort_keys=False))
            rec_dir = store.recording_dir(r.key)
            shutil.rmtree(rec_dir, ignore_errors=True)  # what a killed attempt of this run left
            batch.append(Job(parse_scenario(r.data, str(f)), rec_dir, f))
        failed = 0
        for i, out in be.imap_unordered(batch):
            r = todo[i]
            keep_it = keep == "all" or (keep == "failures" and not out.passed)
            if not keep_it:
                shutil.rmtree(store.recording_dir(r.key), ignore_errors=True)
            rec = _record(r, out, out.recording if keep_it else "")
            store.write_record(rec)
            failed += 0 if out.passed else 1
            if on_done is not None:
                on_done(rec)
    return CampaignRun(len(runs), len(runs) - len(todo), len(todo), failed, switch, store.compact())
