"""Checks on sim-time signals, and the run's verdict.

A check reads the run's :class:`Trace` and gives a measured value, a bound and pass/fail. The verdict
passes when every check passes and the run itself ended normally (the controller answered every tick
within its deadline and did not exit).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from faults.spec import FAULT_CHECKS
from hil import scenario as sc
from hil.clock import LatencyP99, MaxStepLateness

__all__ = ["BOUNDS", "CheckResult", "Trace", "Verdict", "evaluate", "not_evaluated", "verdict"]


@dataclass
class Trace:
    """Signals sampled at the truth rate: time (s), CoG position/velocity (m, m/s, world), roll/pitch/yaw
    (rad, NED/FRD), pad normal forces (N), the front pad's signed distance to the surface (m, the paper's
    x), and the reference (world, N)."""

    t: list[float] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    vel: list[np.ndarray] = field(default_factory=list)
    rpy: list[tuple[float, float, float]] = field(default_factory=list)
    touch: list[tuple[float, float]] = field(default_factory=list)
    x_surface: list[float] = field(default_factory=list)
    ref_pos: list[np.ndarray] = field(default_factory=list)
    ref_force: list[float] = field(default_factory=list)
    bounds: list[np.ndarray] = field(default_factory=list)  # vehicle bounding points, 6 x 3 per sample
    ink: list[np.ndarray] = field(default_factory=list)  # pen tip (world) at samples with front-pad contact
    ink_t: list[float] = field(default_factory=list)
    deadline_misses: int = 0
    link_drops: int = 0  # link datagrams the kernel dropped on the plant's or the unit's socket
    # the link's timing per tick (hil.runner): wall s; utilisation of the serial byte budget (0..1)
    answer_latency_s: list[float] = field(default_factory=list)
    step_lateness_s: list[float] = field(default_factory=list)
    link_utilisation: list[float] = field(default_factory=list)
    faults: Any = None  # faults.engine.FaultEvidence when the run has a fault engine
    path: np.ndarray | None = None  # the mission's in-contact reference path (K x 3, world)
    path_t0: float | None = None  # sim time (s) at which the path starts
    obstacles: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (centre, half size)
    # check config type -> evaluator, for checks whose evidence lives outside the trace (hil.can_bridge)
    extra_checks: dict[type, Callable[[Any], CheckResult]] = field(default_factory=dict)

    def arrays(self) -> dict[str, np.ndarray]:
        """The trace as numpy arrays (N samples; vectors N x 3)."""
        return {
            "t": np.asarray(self.t),
            "pos": np.asarray(self.pos).reshape(-1, 3),
            "vel": np.asarray(self.vel).reshape(-1, 3),
            "rpy": np.asarray(self.rpy).reshape(-1, 3),
            "touch": np.asarray(self.touch).reshape(-1, 2),
            "x_surface": np.asarray(self.x_surface, dtype=float),
            "ref_pos": np.asarray(self.ref_pos).reshape(-1, 3),
            "ref_force": np.asarray(self.ref_force, dtype=float),
            "bounds": np.asarray(self.bounds).reshape(-1, 6, 3),
            "ink": np.asarray(self.ink).reshape(-1, 3),
        }


@dataclass(frozen=True)
class CheckResult:
    """One check's outcome: measured value and bound in ``unit``; ``passed``; a one-line detail.

    ``evaluated`` is False when the run gave the check nothing to measure (it died at t = 0 or before its
    loop started): the bound is kept, ``measured`` is NaN and the check does not pass."""

    name: str
    measured: float
    bound: float
    passed: bool
    unit: str = ""
    detail: str = ""
    evaluated: bool = True

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("measured", "bound"):
            if not math.isfinite(d[k]):
                d[k] = str(d[k])
        return d


@dataclass(frozen=True)
class Verdict:
    """The run's verdict: passed, and the reason when it did not (first failed check or run error)."""

    passed: bool
    reason: str
    checks: list[CheckResult]

    @property
    def exit_code(self) -> int:
        return 0 if self.passed else 1


#: check config type -> (the key holding its bound, unit); what a check shows when it cannot be evaluated
BOUNDS: dict[type, tuple[str, str]] = {
    sc.FinalPosition: ("tol_m", "m"),
    sc.MaxTilt: ("bound_deg", "deg"),
    sc.DeadlineMisses: ("max", "ticks"),
    sc.LinkDrops: ("max", "datagrams"),
    sc.ContactEstablished: ("before_s", "s"),
    sc.ContactSpeed: ("max_m_s", "m/s"),
    sc.DockedFor: ("min_s", "s"),
    sc.NoRebound: ("max_gap_m", "m"),
    sc.MinForceInContact: ("bound_n", "N"),
    sc.MaxPitchInContact: ("bound_rad", "rad"),
    sc.PositionRmse: ("bound_m", "m"),
    sc.ForceRmse: ("bound_n", "N"),
    sc.ContactFraction: ("min", ""),
    sc.TrackingRmse: ("bound_m", "m"),
    sc.InkRmse: ("bound_m", "m"),
    sc.NoPenetration: ("bound_m", "m"),
    sc.Rebounded: ("min_gap_m", "m"),
    sc.Corridor: ("bound_m", "m"),
}
MIN_SAMPLES = 2  # a trace with fewer samples (a run that ended at t = 0) measures nothing


def not_evaluated(c: Any, why: str) -> CheckResult:
    """The result of check config ``c`` when nothing could be measured: its bound and unit, not a pass."""
    key, unit = BOUNDS.get(type(c), ("", ""))
    for k in ("bound_m", "max", "within_s", "max_age_s") if not key else ():
        if hasattr(c, k):  # fault and CAN checks (faults.spec, hil.links.can_route)
            key, unit = k, {"bound_m": "m", "within_s": "s", "max_age_s": "s"}.get(k, "")
            break
    bound = float(getattr(c, key)) if key else math.nan
    return CheckResult(c.name or c.type, math.nan, bound, False, unit, f"not evaluated: {why}", False)


def _contact(a: dict[str, np.ndarray]) -> np.ndarray:
    return a["touch"].max(axis=1) > 0.0 if len(a["t"]) else np.zeros(0, bool)


def _first_contact(a: dict[str, np.ndarray]) -> int | None:
    idx = np.flatnonzero(_contact(a))
    return int(idx[0]) if idx.size else None


def _result(name: str, measured: float, bound: float, ok: bool, unit: str, detail: str = "") -> CheckResult:
    return CheckResult(name, float(measured), float(bound), bool(ok), unit, detail)


def _final_position(c: sc.FinalPosition, a: dict[str, np.ndarray], final_ref: np.ndarray) -> CheckResult:
    target = np.array(c.target) if c.target is not None else final_ref
    sel = a["t"] >= a["t"][-1] - c.over_s
    err = float(np.linalg.norm(a["pos"][sel].mean(axis=0) - target))
    return _result(
        c.name or "final_position", err, c.tol_m, err <= c.tol_m, "m", f"target {np.round(target, 3)}"
    )


def _max_tilt(c: sc.MaxTilt, a: dict[str, np.ndarray]) -> CheckResult:
    tilt = float(np.degrees(np.abs(a["rpy"][:, :2]).max()))
    return _result(c.name or "max_tilt", tilt, c.bound_deg, tilt <= c.bound_deg, "deg")


def _contact_established(c: sc.ContactEstablished, a: dict[str, np.ndarray]) -> CheckResult:
    i = _first_contact(a)
    t = math.inf if i is None else float(a["t"][i])
    return _result(c.name or "contact_established", t, c.before_s, t < c.before_s, "s", "time of first touch")


def _contact_speed(c: sc.ContactSpeed, a: dict[str, np.ndarray]) -> CheckResult:
    i = _first_contact(a)
    if i is None:
        return _result(c.name or "contact_speed", math.inf, c.max_m_s, False, "m/s", "no contact")
    # The speed just before the touch: the sample at contact already carries the impulse.
    v = float(a["vel"][max(i - 1, 0), 0])
    return _result(c.name or "contact_speed", v, c.max_m_s, v <= c.max_m_s, "m/s")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs, end exclusive, of the True runs in ``mask``."""
    if not mask.size:
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def _docked_for(c: sc.DockedFor, a: dict[str, np.ndarray]) -> CheckResult:
    dt = float(np.median(np.diff(a["t"]))) if len(a["t"]) > 1 else 0.0
    longest = max(((e - s) * dt for s, e in _runs(_contact(a))), default=0.0)
    return _result(
        c.name or "docked_for", longest, c.min_s, longest >= c.min_s, "s", "longest unbroken contact"
    )


def _no_rebound(c: sc.NoRebound, a: dict[str, np.ndarray]) -> CheckResult:
    i = _first_contact(a)
    if i is None:
        return _result(c.name or "no_rebound", math.inf, c.max_gap_m, False, "m", "no contact")
    gap = float(max(0.0, -np.min(a["x_surface"][i:])))
    return _result(
        c.name or "no_rebound", gap, c.max_gap_m, gap <= c.max_gap_m, "m", "largest gap after touch"
    )


def _in_contact_after(a: dict[str, np.ndarray], settle_s: float) -> np.ndarray:
    i = _first_contact(a)
    mask = _contact(a)
    if i is None:
        return mask
    return mask & (a["t"] >= a["t"][i] + settle_s)


def _min_force(c: sc.MinForceInContact, a: dict[str, np.ndarray]) -> CheckResult:
    sel = _in_contact_after(a, c.settle_s)
    if not sel.any():
        return _result(c.name or "min_force_in_contact", math.nan, c.bound_n, False, "N", "no contact")
    f = float(a["touch"][sel, 0].min())
    return _result(c.name or "min_force_in_contact", f, c.bound_n, f >= c.bound_n, "N")


def _max_pitch(c: sc.MaxPitchInContact, a: dict[str, np.ndarray]) -> CheckResult:
    sel = _contact(a)
    if not sel.any():
        return _result(c.name or "max_pitch_in_contact", math.nan, c.bound_rad, False, "rad", "no contact")
    p = float(np.abs(a["rpy"][sel, 1]).max())
    return _result(c.name or "max_pitch_in_contact", p, c.bound_rad, p <= c.bound_rad, "rad")


def _position_rmse(c: sc.PositionRmse, a: dict[str, np.ndarray]) -> CheckResult:
    sel = a["t"] >= c.from_s
    e = float(np.sqrt(np.mean(np.sum((a["pos"][sel] - a["ref_pos"][sel]) ** 2, axis=1))))
    return _result(c.name or "position_rmse", e, c.bound_m, e <= c.bound_m, "m")


def _force_rmse(c: sc.ForceRmse, a: dict[str, np.ndarray]) -> CheckResult:
    ref = a["ref_force"]
    have = np.isfinite(ref)
    changes = a["t"][1:][np.diff(np.nan_to_num(ref, nan=-1.0)) != 0]
    settled = np.ones_like(have)
    for tc in changes:
        settled &= ~((a["t"] >= tc) & (a["t"] < tc + c.settle_s))
    sel = have & settled & _in_contact_after(a, c.settle_s)
    if not sel.any():
        return _result(
            c.name or "force_rmse", math.nan, c.bound_n, False, "N", "no force reference in contact"
        )
    e = float(np.sqrt(np.mean((a["touch"][sel, 0] - ref[sel]) ** 2)))
    return _result(c.name or "force_rmse", e, c.bound_n, e <= c.bound_n, "N")


def _contact_fraction(c: sc.ContactFraction, a: dict[str, np.ndarray]) -> CheckResult:
    i = _first_contact(a)
    if i is not None and c.from_s is not None:
        i = max(i, int(np.searchsorted(a["t"], c.from_s)))
    frac = 0.0 if i is None or i >= len(a["t"]) else float(_contact(a)[i:].mean())
    since = "first touch" if c.from_s is None else f"t = {c.from_s:g} s"
    return _result(
        c.name or "contact_fraction", frac, c.min, frac >= c.min, "", f"samples in contact since {since}"
    )


def _tracking_rmse(c: sc.TrackingRmse, a: dict[str, np.ndarray], trace: Trace) -> CheckResult:
    name = c.name or f"tracking_rmse_{''.join(c.axes)}"
    sel = _contact(a) & (a["t"] >= (trace.path_t0 or 0.0))
    if not sel.any():
        return _result(name, math.nan, c.bound_m, False, "m", "no contact while on the path")
    idx = ["xyz".index(ax) for ax in c.axes]
    err = a["pos"][sel][:, idx] - a["ref_pos"][sel][:, idx]
    per_axis = np.sqrt(np.mean(err**2, axis=0))
    worst = float(per_axis.max())
    detail = ", ".join(f"{ax}: {v:.4f} m" for ax, v in zip(c.axes, per_axis, strict=True))
    return _result(name, worst, c.bound_m, worst <= c.bound_m, "m", f"worst axis; {detail}")


def _dist_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of each of ``points`` (N x d) to the polyline ``poly`` (K x d)."""
    if len(poly) == 1:
        return np.linalg.norm(points - poly[0], axis=1)
    a, b = poly[:-1], poly[1:]
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    t = np.clip(np.einsum("nkd,kd->nk", points[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)


def _ink_rmse(c: sc.InkRmse, a: dict[str, np.ndarray], trace: Trace) -> CheckResult:
    name = c.name or "ink_rmse"
    if trace.path is None:
        return _result(name, math.nan, c.bound_m, False, "m", "the mission has no path")
    ink = a["ink"][:, 1:]
    if trace.path_t0 is not None:
        ink = a["ink"][np.asarray(trace.ink_t) >= trace.path_t0][:, 1:] if trace.ink_t else ink
    if not len(ink):
        return _result(name, math.nan, c.bound_m, False, "m", "no ink on the surface")
    poly = trace.path[:, 1:]
    rmse = float(np.sqrt(np.mean(_dist_to_polyline(ink, poly) ** 2)))
    # Coverage: sample the reference every 5 mm and find the nearest ink.
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    samples = [poly[0]]
    for p0, p1, ln in zip(poly[:-1], poly[1:], seg, strict=True):
        n = max(1, int(ln / 0.005))
        samples += [p0 + (p1 - p0) * k / n for k in range(1, n + 1)]
    ref = np.asarray(samples)
    near = np.array([np.min(np.linalg.norm(ink - r, axis=1)) for r in ref])
    coverage = float(np.mean(near <= c.cover_m))
    ok = rmse <= c.bound_m and coverage >= c.min_coverage
    return _result(
        name,
        rmse,
        c.bound_m,
        ok,
        "m",
        f"coverage {coverage:.2%} of the path within {c.cover_m} m (min {c.min_coverage:.0%})",
    )


def _no_penetration(c: sc.NoPenetration, a: dict[str, np.ndarray], trace: Trace) -> CheckResult:
    name = c.name or "no_penetration"
    if not trace.obstacles:
        return _result(name, math.nan, c.bound_m, False, "m", "the world has no obstacles")
    worst = 0.0
    pts = a["bounds"].reshape(-1, 3)
    for centre, half in trace.obstacles:
        depth = np.min(half - np.abs(pts - centre), axis=1)  # > 0 inside the box
        worst = max(worst, float(depth.max()))
    return _result(
        name, worst, c.bound_m, worst <= c.bound_m, "m", "deepest bounding point inside a real obstacle"
    )


def _rebounded(c: sc.Rebounded, a: dict[str, np.ndarray]) -> CheckResult:
    name = c.name or "rebounded"
    i = _first_contact(a)
    if i is None:
        return _result(name, 0.0, c.min_gap_m, False, "m", "no contact")
    after = a["x_surface"][i:]
    j = int(np.argmin(after))
    gap = float(max(0.0, -after[j]))
    regained = bool(_contact(a)[i + j :].any())
    ok = gap >= c.min_gap_m and regained
    return _result(name, gap, c.min_gap_m, ok, "m", f"largest gap after touch; contact regained: {regained}")


def _corridor(c: sc.Corridor, a: dict[str, np.ndarray]) -> CheckResult:
    sel = a["t"] >= c.from_s
    e = float(np.linalg.norm(a["pos"][sel] - a["ref_pos"][sel], axis=1).max())
    return _result(
        c.name or "corridor", e, c.bound_m, e <= c.bound_m, "m", "largest distance from the reference"
    )


def _timing(c: LatencyP99 | MaxStepLateness, trace: Trace) -> CheckResult:
    """latency_p99 / max_step_lateness on the run's wall-clock timing (ms); no samples is a failure."""
    if isinstance(c, LatencyP99):
        values, what = trace.answer_latency_s, "answer latency p99"
    else:
        values, what = trace.step_lateness_s, "largest plant-step lateness (real time only)"
    if not values:
        return _result(c.name or c.type, math.nan, c.max_ms, False, "ms", f"no samples of {what}")
    v = np.asarray(values) * 1e3
    m = float(np.percentile(v, 99)) if isinstance(c, LatencyP99) else float(v.max())
    return _result(c.name or c.type, m, c.max_ms, m <= c.max_ms, "ms", f"{what} over {v.size} ticks")


def evaluate(checks: list[Any], trace: Trace, final_ref: np.ndarray) -> list[CheckResult]:
    """Run every configured check on ``trace``."""
    if trace.faults is not None:  # a run with faults always checks that they took effect
        checks = trace.faults.with_implicit_checks(checks)
    a = trace.arrays()
    if len(a["t"]) < MIN_SAMPLES:
        why = "the run ended before sim time advanced" if len(a["t"]) else "the run never started its loop"
        return [not_evaluated(c, why) for c in checks]
    table: dict[type, Callable[[Any, dict[str, np.ndarray]], CheckResult]] = {
        sc.MaxTilt: _max_tilt,
        sc.ContactEstablished: _contact_established,
        sc.ContactSpeed: _contact_speed,
        sc.DockedFor: _docked_for,
        sc.NoRebound: _no_rebound,
        sc.MinForceInContact: _min_force,
        sc.MaxPitchInContact: _max_pitch,
        sc.PositionRmse: _position_rmse,
        sc.ForceRmse: _force_rmse,
        sc.ContactFraction: _contact_fraction,
        sc.Rebounded: _rebounded,
        sc.Corridor: _corridor,
    }
    with_trace: dict[type, Callable[[Any, dict[str, np.ndarray], Trace], CheckResult]] = {
        sc.TrackingRmse: _tracking_rmse,
        sc.InkRmse: _ink_rmse,
        sc.NoPenetration: _no_penetration,
    }
    out = []
    for c in checks:
        if isinstance(c, sc.FinalPosition):
            out.append(_final_position(c, a, final_ref))
        elif isinstance(c, sc.DeadlineMisses):
            m = trace.deadline_misses
            out.append(_result(c.name or "deadline_misses", m, c.max, m <= c.max, "ticks"))
        elif isinstance(c, sc.LinkDrops):
            m = trace.link_drops
            out.append(_result(c.name or "link_drops", m, c.max, m <= c.max, "datagrams"))
        elif isinstance(c, LatencyP99 | MaxStepLateness):
            out.append(_timing(c, trace))
        elif isinstance(c, FAULT_CHECKS):
            from hil.fault_checks import evaluate_fault_check  # hil.fault_checks imports this module

            out.append(evaluate_fault_check(c, trace))
        elif type(c) in trace.extra_checks:
            out.append(trace.extra_checks[type(c)](c))
        elif type(c) in with_trace:
            out.append(with_trace[type(c)](c, a, trace))
        else:
            out.append(table[type(c)](c, a))
    return out


def verdict(results: list[CheckResult], run_error: str | None) -> Verdict:
    """Pass only when the run ended normally and every check passed."""
    if run_error:
        return Verdict(False, run_error, results)
    for r in results:
        if not r.evaluated:
            return Verdict(False, f"check {r.name} {r.detail}", results)
        if not r.passed:
            return Verdict(
                False,
                f"check {r.name} failed: measured {r.measured:.4g} {r.unit}, bound {r.bound:.4g}"
                + (f" ({r.detail})" if r.detail else ""),
                results,
            )
    return Verdict(True, "all checks passed", results)
