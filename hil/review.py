"""``hil review RUN.mcap``: what a recording holds and what it says about the run.

Shows whether the file is finished and indexed (a ``.partial`` left by a crash is said to be one, and
what it still holds is shown), the run metadata and attachments, a per-topic table (count, rate,
largest gap, schema), the fault timeline from ``/fault/state``, the check table and the verdict.
The exit code is the verdict's: 0 pass, 1 fail (or no verdict in the file), 2 unreadable input.

``--against B.mcap`` compares this run (A) with B: check values side by side, and the first sim time
at which the truth CoG trajectories diverge: the distance |pos_A(t) - pos_B(t)| (3-D, world frame,
B interpolated onto A's truth samples) first exceeds ``--tol-m`` (default 0.02 m: forty times the
default mocap noise, well below a docking manoeuvre's scale). ``--plots DIR`` writes the figures
of :mod:`hil.plots` (and the overlays with ``--against``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.Log_pb2 import Log
from rich.console import Console
from rich.table import Table

from hil import plots
from hil.record import topics
from hil.record.reader import Run, load, trajectory_distance

DEFAULT_TOL_M = 0.02
_LEVELS = {
    Log.DEBUG: "debug",
    Log.INFO: "info",
    Log.WARNING: "warning",
    Log.ERROR: "error",
    Log.FATAL: "fatal",
}


def _num(v: Any) -> float | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int | float):
        return float(v)
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return None
    return None


def _finite_or_none(v: float | None) -> float | None:
    return v if v is not None and math.isfinite(v) else None


def status_line(run: Run) -> str:
    """One line: finished and indexed, rebuilt by ``hil recover``, or unfinished/truncated, and how
    much it holds. A rebuilt file is finished and indexed, but the run it holds may never have been."""
    n = sum(t.count for t in run.topics.values())
    if run.recovered:
        ran = "the run finished (verdict recorded)" if run.verdict() is not None else "the run never finished"
        return (
            f"recovered by hil recover from a truncated recording: {ran}; indexed, {n} messages "
            f"up to sim t = {run.end_s:.3f} s"
        )
    if run.finished and run.indexed:
        return f"finished and indexed ({n} messages, sim 0-{run.end_s:.3f} s)"
    if run.finished:
        return "finished but NOT indexed (no chunk indexes or statistics: Foxglove must scan it)"
    why = f"; scan stopped: {run.stop_reason}" if run.stop_reason else ""
    return (
        f"NOT finished: no footer or index (the recorder was killed before closing, e.g. SIGKILL){why}; "
        f"showing what a linear scan recovers: {n} messages "
        f"up to sim t = {run.end_s:.3f} s"
    )


def _log_lines(run: Run) -> list[dict[str, Any]]:
    top = run.topics.get(topics.LOG)
    if top is None or top.message_encoding != "protobuf":
        return []
    out = []
    for t, data in zip(top.t_us, top.data, strict=True):
        try:
            m = Log.FromString(data)
        except Exception:  # a foreign /log schema: skip rather than fail the review
            continue
        out.append({"t_s": t / 1e6, "level": _LEVELS.get(m.level, str(m.level)), "message": m.message})
    return out


#: Histogram bin edges (ms) of answer latency and step lateness: the same as /link/histogram's.
TIMING_EDGES_MS = (0.0, 0.25, 0.5, 1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048)
_TIMING = (
    ("answer_latency", "answer_latency_us", "controller answer latency: tick marker to its setpoint (wall)"),
    ("step_lateness", "step_lateness_us", "plant step lateness against the wall clock"),
)


def timing_data(run: Run) -> dict[str, Any]:
    """Per-tick real-time timing from /link/timing (a ``--clock realtime`` or serial-link run): for
    answer latency and step lateness, the number of ticks, p50 / p99 / max (ms) and a histogram over
    :data:`TIMING_EDGES_MS` (the first bin holds everything below 0 ms, the last everything above);
    empty when the run recorded no timing (a lockstep UDP run)."""
    rows = [d for _, d in run.rows(topics.LINK_TIMING)]
    out: dict[str, Any] = {}
    for key, field_, what in _TIMING:
        ms = np.array(
            [float(v) / 1e3 for d in rows if isinstance(v := d.get(field_), int | float)], dtype=float
        )
        ms = ms[np.isfinite(ms)]
        if not ms.size:
            continue
        edges = [-math.inf, *TIMING_EDGES_MS, math.inf]
        counts, _ = np.histogram(np.clip(ms, -1e12, 1e12), bins=np.clip(edges, -1e12, 1e12))
        out[key] = {
            "what": what,
            "unit": "ms",
            "ticks": int(ms.size),
            "p50": float(np.percentile(ms, 50)),
            "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()),
            "edges": [e if math.isfinite(e) else None for e in edges],
            "counts": counts.tolist(),
        }
    return out


def review_data(run: Run) -> dict[str, Any]:
    """Everything ``hil review`` shows, as JSON-able data."""
    topics_rows = []
    for name in sorted(run.topics):
        t = run.topics[name]
        topics_rows.append(
            {
                "topic": name,
                "schema": t.schema_name,
                "schema_encoding": t.schema_encoding,
                "message_encoding": t.message_encoding,
                "count": t.count,
                "rate_hz": t.rate_hz(),
                "max_gap_s": t.max_gap_s(),
                "first_s": t.t_us[0] / 1e6 if t.t_us else None,
                "last_s": t.t_us[-1] / 1e6 if t.t_us else None,
            }
        )
    verdict = run.verdict()
    logs = _log_lines(run)
    return {
        "file": str(run.path),
        "status": status_line(run),
        "finished": run.finished,
        "indexed": run.indexed,
        "truncated": run.truncated,
        "recovered": run.recovered,
        "stop_reason": run.stop_reason,
        "profile": run.profile,
        "end_s": run.end_s,
        "metadata": run.metadata,
        "attachments": [
            {"name": a.name, "media_type": a.media_type, "bytes": len(a.data)}
            for a in run.attachments.values()
        ],
        "topics": topics_rows,
        "faults": {
            "recorded": topics.FAULT_STATE in run.topics,
            "events": [{"t_s": t, "fault": n, "active": a, "detail": d} for t, n, a, d in run.fault_events()],
            "windows": [
                {"fault": w.name, "start_s": w.start_s, "end_s": w.end_s, "detail": w.detail}
                for w in run.fault_windows()
            ],
        },
        "checks": run.checks(),
        "timing": timing_data(run),
        "verdict": verdict,
        "log": {
            "lines": len(logs),
            "warnings": [x for x in logs if x["level"] in ("warning", "error", "fatal")][:20],
        },
        "exit_code": exit_code(run),
    }


def exit_code(run: Run) -> int:
    """0 when the recorded verdict passed; 1 when it failed or there is none (an unfinished run)."""
    v = run.verdict()
    return 0 if v is not None and v.get("passed") is True else 1


def divergence(a: Run, b: Run, tol_m: float) -> dict[str, Any]:
    """First sim time where the truth CoG paths differ by more than ``tol_m``, and the largest distance."""
    t, d = trajectory_distance(a, b)
    out: dict[str, Any] = {
        "tolerance": f"|pos_A - pos_B| > {tol_m:g} m (truth CoG, 3-D, world; B interpolated on A's samples)",
        "tol_m": tol_m,
        "compared_s": [float(t[0]), float(t[-1])] if len(t) else None,
        "diverge_s": None,
        "max_distance_m": None,
        "max_distance_at_s": None,
    }
    if len(t):
        over = np.flatnonzero(d > tol_m)
        out["diverge_s"] = float(t[over[0]]) if len(over) else None
        i = int(np.argmax(d))
        out["max_distance_m"] = float(d[i])
        out["max_distance_at_s"] = float(t[i])
    return out


def compare_data(a: Run, b: Run, tol_m: float) -> dict[str, Any]:
    """Check values of A and B side by side, their verdicts, and where they diverge."""
    ca = {c.get("name"): c for c in a.checks()}
    cb = {c.get("name"): c for c in b.checks()}
    names = list(ca) + [n for n in cb if n not in ca]
    rows = []
    for n in names:
        x, y = ca.get(n, {}), cb.get(n, {})
        rows.append(
            {
                "name": n,
                "unit": x.get("unit") or y.get("unit") or "",
                "bound_a": x.get("bound"),
                "bound_b": y.get("bound"),
                "measured_a": x.get("measured"),
                "measured_b": y.get("measured"),
                "passed_a": x.get("passed"),
                "passed_b": y.get("passed"),
            }
        )
    return {
        "a": str(a.path),
        "b": str(b.path),
        "verdict_a": a.verdict(),
        "verdict_b": b.verdict(),
        "checks": rows,
        "divergence": divergence(a, b, tol_m),
    }


# ---- rendering --------------------------------------------------------------------------------------------


def _fmt(v: Any, unit: str = "") -> str:
    x = _num(v)
    if x is None:
        return "-" if v is None else str(v)
    return f"{x:.4g} {unit}".strip()


def _ok(p: Any) -> str:
    return "[green]PASS[/]" if p is True else ("[red]FAIL[/]" if p is False else "-")


def render(console: Console, data: dict[str, Any]) -> None:
    """Print a review (the dict of :func:`review_data`) with rich."""
    colour = "green" if data["finished"] and data["indexed"] and not data["recovered"] else "red"
    console.print(f"[bold]{data['file']}[/]")
    console.print(f"[{colour}]{data['status']}[/]", highlight=False)
    meta = Table(title="run metadata", show_header=False)
    meta.add_column("key")
    meta.add_column("value", overflow="fold")
    for name, rec in data["metadata"].items():
        for k, v in rec.items():
            if name == "verdict" and k == "checks":
                continue  # the check table below shows them
            meta.add_row(f"{name}.{k}", v)
    console.print(meta)
    att = ", ".join(f"{a['name']} ({a['media_type']}, {a['bytes']} B)" for a in data["attachments"])
    console.print(f"attachments: {att or 'none'}", highlight=False)
    tt = Table(title="topics")
    for col in ("topic", "count", "rate Hz", "largest gap s", "first..last s", "schema"):
        tt.add_column(col, justify="right" if col in ("count", "rate Hz", "largest gap s") else "left")
    for r in data["topics"]:
        span = "-" if r["first_s"] is None else f"{r['first_s']:.2f}..{r['last_s']:.2f}"
        tt.add_row(
            r["topic"],
            str(r["count"]),
            "-" if r["rate_hz"] is None else f"{r['rate_hz']:.1f}",
            "-" if r["max_gap_s"] is None else f"{r['max_gap_s']:.3f}",
            span,
            f"{r['schema']} ({r['schema_encoding']})",
        )
    console.print(tt)
    f = data["faults"]
    if not f["recorded"]:
        console.print(f"faults: no {topics.FAULT_STATE} topic in this recording (no fault injected)")
    elif not f["events"]:
        console.print(f"faults: none ({topics.FAULT_STATE} present, no events)")
    elif not f["windows"]:
        console.print(f"faults: {topics.FAULT_STATE} has {len(f['events'])} events but no fault was active")
    else:
        ft = Table(title="fault timeline (sim s)")
        for col in ("fault", "start", "end", "detail"):
            ft.add_column(col)
        for w in f["windows"]:
            end = "(still active at end)" if w["end_s"] is None else f"{w['end_s']:.3f}"
            ft.add_row(w["fault"], f"{w['start_s']:.3f}", end, w["detail"])
        console.print(ft)
        for e in f["events"]:
            if e["active"] is None:  # end-of-run summaries: did each fault take effect
                console.print(
                    f"fault {e['fault']} at {e['t_s']:.3f} s: {e['detail']}", markup=False, highlight=False
                )
    if data["checks"]:
        ct = Table(title="checks")
        for col in ("check", "measured", "bound", "result", "detail"):
            ct.add_column(col)
        for c in data["checks"]:
            unit = c.get("unit", "")
            ct.add_row(
                str(c.get("name")),
                _fmt(c.get("measured"), unit),
                _fmt(c.get("bound"), unit),
                _ok(c.get("passed")),
                str(c.get("detail", "")),
            )
        console.print(ct)
    else:
        console.print("checks: none recorded (the run did not reach its end)")
    for key, h in data["timing"].items():
        _render_histogram(console, key, h)
    for w in data["log"]["warnings"]:
        console.print(f"log {w['t_s']:9.3f} {w['level']}: {w['message']}", markup=False, highlight=False)
    v = data["verdict"]
    if v is None:
        console.print("[red]verdict: none[/] (the recording ends before the run finished)")
    else:
        vc = "green" if v.get("passed") else "red"
        console.print(f"[{vc}]verdict: {'PASS' if v.get('passed') else 'FAIL'}[/]: {v.get('reason', '')}")


def _render_histogram(console: Console, key: str, h: dict[str, Any]) -> None:
    """A histogram as a table of bins with bars, so one sees at once whether a unit keeps up."""
    console.print(
        f"{h['what']}: {h['ticks']} ticks, p50 {h['p50']:.3g} / p99 {h['p99']:.3g} / max {h['max']:.3g} "
        f"{h['unit']}",
        highlight=False,
        soft_wrap=True,
    )
    t = Table()
    for col in (f"{key} {h['unit']}", "ticks", ""):
        t.add_column(col, justify="right" if col == "ticks" else "left")
    counts = h["counts"]
    top = max(counts) or 1
    edges = h["edges"]
    used = [i for i, n in enumerate(counts) if n]
    for i in range(used[0], used[-1] + 1) if used else ():  # the empty bins outside the data: left out
        lo, hi = edges[i], edges[i + 1]
        label = f"< {hi:g}" if lo is None else (f">= {lo:g}" if hi is None else f"{lo:g} - {hi:g}")
        t.add_row(label, str(counts[i]), "#" * round(40 * counts[i] / top))
    console.print(t)


def render_compare(console: Console, cmp: dict[str, Any]) -> None:
    """Print the comparison of two runs."""
    t = Table(title=f"A {Path(cmp['a']).name}  vs  B {Path(cmp['b']).name}")
    for col in ("check", "bound", "A measured", "A", "B measured", "B"):
        t.add_column(col)
    for r in cmp["checks"]:
        bound = _fmt(r["bound_a"] if r["bound_a"] is not None else r["bound_b"], r["unit"])
        t.add_row(
            str(r["name"]),
            bound,
            _fmt(r["measured_a"], r["unit"]),
            _ok(r["passed_a"]),
            _fmt(r["measured_b"], r["unit"]),
            _ok(r["passed_b"]),
        )
    console.print(t)
    for k in ("a", "b"):
        v = cmp[f"verdict_{k}"]
        what = "none" if v is None else ("PASS" if v.get("passed") else "FAIL") + f": {v.get('reason', '')}"
        console.print(f"verdict {k.upper()}: {what}", highlight=False)
    d = cmp["divergence"]
    if d["compared_s"] is None:
        console.print("divergence: cannot compare (a run has no /sim/truth/state)")
        return
    when = "never" if d["diverge_s"] is None else f"first at sim t = {d['diverge_s']:.3f} s"
    console.print(
        f"divergence ({d['tolerance']}): {when}; largest {d['max_distance_m']:.4f} m at "
        f"t = {d['max_distance_at_s']:.3f} s (compared {d['compared_s'][0]:.2f}-{d['compared_s'][1]:.2f} s)",
        highlight=False,
    )


def cmd_review(args: argparse.Namespace, console: Console) -> int:
    """``hil review``: print (or emit as JSON) the review; exit code = verdict."""
    if not console.is_terminal and console.width < 150:  # piped or captured: keep table rows whole
        console = Console(width=150, force_terminal=False, no_color=console.no_color)
    run = load(Path(args.recording))
    data = review_data(run)
    other = load(Path(args.against)) if args.against else None
    cmp = compare_data(run, other, args.tol_m) if other is not None else None
    figures: dict[str, Path] = {}
    if args.plots:
        figures.update(plots.run_figures(run, Path(args.plots)))
        if other is not None and cmp is not None:
            figures.update(
                plots.compare_figures(
                    run, other, Path(args.plots), args.tol_m, cmp["divergence"]["diverge_s"]
                )
            )
    if args.json:
        out = {**data, "compare": cmp, "figures": {k: str(v) for k, v in figures.items()}}
        sys.stdout.write(json.dumps(out, indent=2, default=str) + "\n")
    else:
        render(console, data)
        if cmp is not None:
            render_compare(console, cmp)
        for name, p in figures.items():
            console.print(f"figure {name}: {p}", highlight=False)
    return int(data["exit_code"])


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil review`` to the CLI."""
    p = sub.add_parser(
        "review", help="review a recording: status, topics, faults, checks, verdict (exit = verdict)"
    )
    p.add_argument("recording", help="a .mcap (or a .mcap.partial left by a crash)")
    p.add_argument("--json", action="store_true", help="machine-readable output on stdout")
    p.add_argument("--plots", metavar="DIR", help="write the PNG figures into DIR")
    p.add_argument("--against", metavar="B.mcap", help="compare with another run (e.g. a passing one)")
    p.add_argument(
        "--tol-m",
        type=float,
        default=DEFAULT_TOL_M,
        help=f"divergence tolerance on the truth CoG distance, m (default {DEFAULT_TOL_M})",
    )
    p.set_defaults(func=cmd_review)


__all__ = ["compare_data", "divergence", "exit_code", "register", "review_data", "status_line"]
