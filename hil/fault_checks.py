"""Checks on fault evidence: fault_took_effect, estimator_error, docked_within.

``hil.checks.evaluate`` hands these check configurations (declared in ``faults.spec``) here with the
run's :class:`hil.checks.Trace`, whose ``faults`` holds the engine's :class:`faults.engine.FaultEvidence`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from faults import spec as fs
from hil.checks import CheckResult, Trace


def _r(name: str, measured: float, bound: float, ok: bool, unit: str, detail: str = "") -> CheckResult:
    return CheckResult(name, float(measured), float(bound), bool(ok), unit, detail)


def _no_effect(rec: Any) -> str:
    """Why ``rec`` did nothing, or '' when it took effect (or was skipped by its random draw)."""
    if rec.skipped:
        return ""
    if not rec.started:
        return f"{rec.name}: never triggered ({rec.trigger})"
    if not rec.took_effect():
        counters = ", ".join(f"{k}={rec.counters.get(k, 0):g}" for k in rec.effect_keys)
        return f"{rec.name}: started at {rec.started_s:.3f} s but did nothing ({counters})"
    return ""


def fault_took_effect(c: fs.FaultTookEffect, trace: Trace) -> CheckResult:
    """Number of faults that did nothing (bound 0)."""
    name = c.name or "fault_took_effect"
    ev = trace.faults
    records = list(ev.records) if ev is not None else []
    if c.fault is not None:
        records = [r for r in records if r.name == c.fault]
        if not records:
            return _r(name, math.inf, 0, False, "faults", f"no fault named {c.fault!r}")
    bad = [why for why in (_no_effect(r) for r in records) if why]
    # measured = faults without effect (bound 0); the unit and detail say so, so that a PASS row
    # does not read "0 faults" as "no fault happened"
    took = f"{len(records) - len(bad)} of {len(records)} took effect"
    return _r(name, len(bad), 0, not bad, "faults without effect", "; ".join([took, *bad]))


def _window(c: fs.EstimatorError | fs.DockedWithin, trace: Trace) -> tuple[Any, str]:
    ev = trace.faults
    rec = ev.find(c.fault) if ev is not None else None
    if rec is None:
        return None, f"no fault named {c.fault!r}"
    if not rec.started:
        return None, f"fault {c.fault!r} never started"
    return rec, ""


def estimator_error(c: fs.EstimatorError, trace: Trace) -> CheckResult:
    """Largest |est - truth| position error (m) over the fault's window."""
    name = c.name or "estimator_error"
    rec, why = _window(c, trace)
    if rec is None:
        return _r(name, math.nan, c.bound_m, False, "m", why)
    end = rec.ended_s if rec.ended else math.inf
    t = np.asarray(trace.faults.est_t)
    e = np.asarray(trace.faults.est_err)
    sel = (t >= rec.started_s) & (t <= end)
    if not sel.any():
        return _r(name, math.nan, c.bound_m, False, "m", "no estimator samples in the fault window")
    worst = float(e[sel].max())
    detail = f"{int(sel.sum())} ticks in [{rec.started_s:.3f}, {end:.3f}] s"
    return _r(name, worst, c.bound_m, worst <= c.bound_m, "m", detail)


def docked_within(c: fs.DockedWithin, trace: Trace) -> CheckResult:
    """Seconds from the fault's start (or end) to the first contact at or after it."""
    name = c.name or "docked_within"
    rec, why = _window(c, trace)
    if rec is None:
        return _r(name, math.inf, c.within_s, False, "s", why)
    t0 = rec.started_s if c.after == "start" else rec.ended_s
    if not math.isfinite(t0):
        return _r(name, math.inf, c.within_s, False, "s", f"fault {c.fault!r} never ended")
    a = trace.arrays()
    contact = a["touch"].max(axis=1) > 0.0 if len(a["t"]) else np.zeros(0, bool)
    idx = np.flatnonzero(contact & (a["t"] >= t0 - 1e-9))
    if not idx.size:
        return _r(name, math.inf, c.within_s, False, "s", f"no contact after the fault's {c.after}")
    dt = float(a["t"][idx[0]] - t0)
    return _r(name, dt, c.within_s, dt <= c.within_s, "s", f"after the fault's {c.after} at {t0:.3f} s")


def evaluate_fault_check(c: Any, trace: Trace) -> CheckResult:
    """Evaluate one of ``faults.spec.FAULT_CHECKS``."""
    if isinstance(c, fs.FaultTookEffect):
        return fault_took_effect(c, trace)
    if isinstance(c, fs.EstimatorError):
        return estimator_error(c, trace)
    return docked_within(c, trace)
