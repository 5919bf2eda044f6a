"""Paper-style PNG figures of a recording (matplotlib, Agg; no pyplot global state).

Per run (:func:`run_figures`):

- ``wall_plane.png``: the CoG path in the wall plane (y-z), free flight and contact distinguished,
  with the reference path and, when the recording has ``/sim/ink``, the ink laid on the wall;
- ``timeseries.png``: position vs reference, pad normal forces with the 0.2 N bound of rule (11)
  and the force reference, pitch with the +-pi/12 bound of rule (12);
- ``modes.png``: the hybrid mode timeline, true (``/sim/mode``) and the controller's (``mode_lon``),
  with its touch-down ticks (``touchdown``) in orange;
- ``estimator.png``: the controller's position estimate minus truth, through any blackout.

Contact is shaded green, fault windows (``/fault/state``) red, in every time plot.
:func:`compare_figures` overlays two runs and marks where their trajectories diverge.
Every figure has a fixed size (:data:`SIZES` at :data:`DPI`), so its pixel size is known.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from hil.links.frames import ned_to_world
from hil.record import topics
from hil.record.reader import Run, trajectory_distance
from hil.scene import FORCE_BOUND_N, PITCH_BOUND_RAD

DPI = 100
#: figure name -> size in inches; pixels = inches * DPI
SIZES: dict[str, tuple[float, float]] = {
    "wall_plane": (8.0, 6.0),
    "timeseries": (10.0, 9.0),
    "modes": (10.0, 3.5),
    "estimator": (10.0, 5.0),
    "compare_timeseries": (10.0, 11.0),
    "compare_wall_plane": (8.0, 6.0),
}


def pixel_size(name: str) -> tuple[int, int]:
    """(width, height) in pixels of figure ``name``."""
    w, h = SIZES[name]
    return round(w * DPI), round(h * DPI)


def _figure(name: str) -> Figure:
    return Figure(figsize=SIZES[name], dpi=DPI)


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)  # no bbox_inches="tight": the pixel size stays SIZES * DPI
    return path


def _intervals(t: np.ndarray, flag: np.ndarray) -> list[tuple[float, float]]:
    """Spans of ``t`` where ``flag`` is true."""
    out: list[tuple[float, float]] = []
    start: float | None = None
    for ti, f in zip(t, flag, strict=True):
        if f and start is None:
            start = float(ti)
        elif not f and start is not None:
            out.append((start, float(ti)))
            start = None
    if start is not None and len(t):
        out.append((start, float(t[-1])))
    return out


def _shade(ax: Axes, run: Run, contact: bool = True, label: bool = False) -> None:
    if contact:
        tr = run.truth()
        for i, (a, b) in enumerate(_intervals(tr["t"], tr["contact"])):
            ax.axvspan(
                a, b, color="tab:green", alpha=0.12, lw=0, label="contact" if label and i == 0 else None
            )
    named: set[str] = set()
    for w in run.fault_windows():
        end = w.end_s if w.end_s is not None else run.end_s
        lab = f"fault: {w.name}" if label and w.name not in named else None
        named.add(w.name)
        ax.axvspan(w.start_s, end, color="tab:red", alpha=0.15, lw=0, label=lab)


def _no_data(ax: Axes, what: str) -> None:
    ax.text(0.5, 0.5, f"no data on {what}", ha="center", va="center", transform=ax.transAxes, color="grey")


def _title(run: Run) -> str:
    meta = run.metadata.get("run", {})
    v = run.verdict()
    verdict = "no verdict (unfinished)" if v is None else ("PASS" if v.get("passed") else "FAIL")
    return f"{meta.get('scenario', run.path.name)} seed {meta.get('seed', '?')}: {verdict}"


def _pen_path(run: Run) -> np.ndarray | None:
    """The mission's path on the surface (where the pen should draw), from the attached scenario."""
    sc = run.scenario()
    if sc is None:
        return None
    try:
        from hil.mission import Mission

        return Mission(sc).path_world()
    except ValueError:
        return None


def wall_plane(run: Run, path: Path) -> Path:
    """The y-z path in the wall plane with the reference (and the ink when recorded)."""
    fig = _figure("wall_plane")
    ax = fig.add_subplot()
    tr, ref = run.truth(), run.reference()
    pts = [tr["pos"][:, 1:]]
    if len(ref["t"]):
        ax.plot(ref["pos"][:, 1], ref["pos"][:, 2], "--", color="tab:blue", lw=1.5, label="CoG reference")
        pts.append(ref["pos"][:, 1:])
    if len(tr["t"]):
        ax.plot(tr["pos"][:, 1], tr["pos"][:, 2], color="0.45", lw=1.0, label="CoG (free flight)")
        c = tr["contact"]
        if c.any():
            yz = np.where(c[:, None], tr["pos"][:, 1:], np.nan)
            ax.plot(yz[:, 0], yz[:, 1], color="tab:green", lw=2.5, label="CoG in contact")
        ax.plot(*tr["pos"][0, 1:], "o", color="0.3", ms=5, label="start")
    else:
        _no_data(ax, topics.TRUTH_STATE)
    pen_path = _pen_path(run)
    if pen_path is not None:
        ax.plot(
            pen_path[:, 1],
            pen_path[:, 2],
            "-",
            color="tab:red",
            lw=1.0,
            alpha=0.8,
            label="pen path (reference for the ink)",
        )
        pts.append(pen_path[:, 1:])
    ink = run.ink()
    if len(ink):
        ax.plot(ink[:, 1], ink[:, 2], ".", color="black", ms=2.5, label="ink")
        pts.append(ink[:, 1:])
    allp = np.vstack([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((0, 2))
    allp = allp[np.isfinite(allp).all(axis=1)]
    if len(allp):
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2 * 1.15, 0.05)
        ax.set_xlim(centre[0] - half * 4 / 3, centre[0] + half * 4 / 3)
        ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")
    ax.invert_xaxis()  # seen from the vehicle, facing the wall (+x): world +y is to the left
    ax.set_xlabel("y (m, world; as seen facing the wall, +y to the left)")
    ax.set_ylabel("z (m, world)")
    ax.set_title(f"wall plane (y-z): {_title(run)}")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def timeseries(run: Run, path: Path) -> Path:
    """Position, pad force and pitch vs sim time with the paper's bounds."""
    fig = _figure("timeseries")
    ax_p, ax_f, ax_th = fig.subplots(3, 1, sharex=True)
    tr, ref = run.truth(), run.reference()
    colours = ("tab:blue", "tab:orange", "tab:purple")
    if len(tr["t"]):
        for i, (name, col) in enumerate(zip("xyz", colours, strict=True)):
            ax_p.plot(tr["t"], tr["pos"][:, i], color=col, lw=1.2, label=name)
            if len(ref["t"]):
                ax_p.plot(ref["t"], ref["pos"][:, i], "--", color=col, lw=1.0, label=f"{name} ref")
        ax_f.plot(tr["t"], tr["touch"][:, 0], color="tab:red", lw=1.2, label="front pad")
        ax_f.plot(tr["t"], tr["touch"][:, 1], color="tab:brown", lw=1.0, label="back pad")
        ax_th.plot(tr["t"], tr["rpy"][:, 1], color="tab:blue", lw=1.2, label="pitch (truth)")
        _clip_impacts(ax_f, tr["touch"][tr["contact"]])
    else:
        for ax in (ax_p, ax_f, ax_th):
            _no_data(ax, topics.TRUTH_STATE)
    if len(ref["t"]) and np.isfinite(ref["force_n"]).any():
        ax_f.plot(ref["t"], ref["force_n"], "--", color="black", lw=1.0, label="force ref")
    ax_f.axhline(FORCE_BOUND_N, color="tab:red", ls=":", lw=1.2, label=f"rule (11): {FORCE_BOUND_N} N")
    sp = run.rows(topics.SETPOINT)
    if sp:
        ax_th.plot(
            [t / 1e6 for t, _ in sp],
            [d.get("pitch", math.nan) for _, d in sp],
            color="0.5",
            lw=0.8,
            label="pitch setpoint",
        )
    for sgn in (1, -1):
        ax_th.axhline(
            sgn * PITCH_BOUND_RAD,
            color="tab:red",
            ls=":",
            lw=1.2,
            label="rule (12): |pitch| <= pi/12" if sgn == 1 else None,
        )
    for ax, lab in ((ax_p, "position (m)"), (ax_f, "pad normal force (N)"), (ax_th, "pitch (rad, NED)")):
        _shade(ax, run, label=ax is ax_p)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=4)
    ax_th.set_xlabel("sim time (s)")
    ax_p.set_title(_title(run))
    fig.tight_layout()
    return _save(fig, path)


def _clip_impacts(ax: Axes, forces: np.ndarray) -> None:
    """Keep the force axis readable near the 0.2 N bound: clip impact peaks well above the hold force."""
    f = forces[np.isfinite(forces)]
    if not len(f):
        return
    peak, hold = float(f.max()), float(np.median(f))
    top = max(1.0, 4 * hold)
    if peak > 1.5 * top:
        ax.set_ylim(-0.05 * top, top)
        ax.text(
            0.99,
            0.95,
            f"impact peaks up to {peak:.1f} N clipped",
            ha="right",
            va="top",
            transform=ax.transAxes,
            fontsize=8,
            color="tab:red",
        )


def _steps(changes: list[tuple[float, float]], end_s: float) -> tuple[list[float], list[float]]:
    ts = [t for t, _ in changes] + ([end_s] if changes else [])
    vs = [v for _, v in changes] + ([changes[-1][1]] if changes else [])
    return ts, vs


def modes(run: Run, path: Path) -> Path:
    """The hybrid mode timeline: the plant's true contact mode and the controller's longitudinal mode."""
    fig = _figure("modes")
    ax = fig.add_subplot()
    true = [(t, 1.0 if m == "PI" else 0.0) for t, m in run.modes()]
    if true:
        ts, vs = _steps(true, run.end_s)
        ax.step(ts, vs, where="post", color="tab:green", lw=2.5, label="true mode (/sim/mode)")
    internal = run.internal()
    if "mode_lon" in internal and len(internal["t"]):
        ax.step(
            internal["t"],
            internal["mode_lon"] + 0.04,
            where="post",
            color="tab:blue",
            lw=1.2,
            ls="--",
            label="controller mode_lon (/ctrl/internal), +0.04 offset",
        )
        if "touchdown" in internal:
            # the ticks the controller spent pressing in before the touch it expected (its touch-down)
            for i, (a, b) in enumerate(_intervals(internal["t"], internal["touchdown"] == 1.0)):
                ax.axvspan(
                    a,
                    b,
                    color="tab:orange",
                    alpha=0.35,
                    lw=0,
                    label="controller touch-down" if i == 0 else None,
                )
    if not true and "mode_lon" not in internal:
        _no_data(ax, f"{topics.MODE} and {topics.INTERNAL}")
    _shade(ax, run, contact=False, label=True)
    ax.set_yticks([0, 1], ["FF (free flight)", "PI (in contact)"])
    ax.set_ylim(-0.3, 1.4)
    ax.set_xlabel("sim time (s)")
    ax.set_title(f"hybrid mode timeline: {_title(run)}")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def estimator(run: Run, path: Path) -> Path:
    """Position estimate minus truth (cm), with fault windows (e.g. a mocap blackout) shaded."""
    fig = _figure("estimator")
    ax = fig.add_subplot()
    internal, tr = run.internal(), run.truth()
    have = all(k in internal for k in ("est_x", "est_y", "est_z")) and len(internal["t"]) and len(tr["t"]) > 1
    if have:
        t = internal["t"]
        est = ned_to_world(np.column_stack([internal[f"est_{c}"] for c in "xyz"]))  # the wire is NED
        err = est - np.column_stack([np.interp(t, tr["t"], tr["pos"][:, i]) for i in range(3)])
        for i, (c, col) in enumerate(zip("xyz", ("tab:blue", "tab:orange", "tab:purple"), strict=True)):
            ax.plot(t, err[:, i] * 100, color=col, lw=1.0, label=f"e_{c}")
        norm = np.linalg.norm(err, axis=1) * 100
        ax.plot(t, norm, color="black", lw=1.4, label="|e|")
        lines = [f"max |e| {np.nanmax(norm):.2f} cm"]
        for w in run.fault_windows():
            end = w.end_s if w.end_s is not None else run.end_s
            sel = (t >= w.start_s) & (t <= end)
            if sel.any():
                lines.append(f"during {w.name}: {np.nanmax(norm[sel]):.2f} cm")
        ax.set_title(f"estimator error: {_title(run)}\n" + "; ".join(lines), fontsize=10)
        if "mocap_age_s" in internal:
            ax2 = ax.twinx()
            ax2.plot(t, internal["mocap_age_s"], color="tab:red", lw=0.8, ls=":", label="mocap age (s)")
            ax2.set_ylabel("mocap age (s)", color="tab:red")
            ax2.legend(loc="upper right", fontsize=8)
    else:
        _no_data(ax, f"{topics.INTERNAL} est_x/y/z and {topics.TRUTH_STATE}")
        ax.set_title(f"estimator error: {_title(run)}")
    _shade(ax, run, contact=False, label=True)
    ax.set_xlabel("sim time (s)")
    ax.set_ylabel("estimate - truth (cm, world)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def run_figures(run: Run, out_dir: Path, prefix: str = "") -> dict[str, Path]:
    """Write the four per-run figures into ``out_dir``; returns name -> path."""
    out_dir = Path(out_dir)
    makers = {"wall_plane": wall_plane, "timeseries": timeseries, "modes": modes, "estimator": estimator}
    return {name: make(run, out_dir / f"{prefix}{name}.png") for name, make in makers.items()}


def compare_figures(
    a: Run, b: Run, out_dir: Path, tol_m: float, diverge_s: float | None, prefix: str = ""
) -> dict[str, Path]:
    """Overlay run ``a`` (solid) and ``b`` (dashed): time series with the trajectory distance, and the
    wall-plane paths; ``diverge_s`` (first time the distance exceeds ``tol_m``) is marked."""
    out_dir = Path(out_dir)
    la, lb = f"A {a.path.name}", f"B {b.path.name}"
    fig = _figure("compare_timeseries")
    axes = fig.subplots(4, 1, sharex=True)
    ta, tb = a.truth(), b.truth()
    for tr, ls, lab in ((ta, "-", "A"), (tb, "--", "B")):
        if not len(tr["t"]):
            continue
        for i, col in enumerate(("tab:blue", "tab:orange", "tab:purple")):
            axes[0].plot(tr["t"], tr["pos"][:, i], ls, color=col, lw=1.1, label=f"{'xyz'[i]} {lab}")
        axes[1].plot(tr["t"], tr["touch"][:, 0], ls, color="tab:red", lw=1.1, label=f"front pad {lab}")
        axes[2].plot(tr["t"], tr["rpy"][:, 1], ls, color="tab:blue", lw=1.1, label=f"pitch {lab}")
    axes[1].axhline(FORCE_BOUND_N, color="tab:red", ls=":", lw=1.0, label=f"{FORCE_BOUND_N} N")
    for sgn in (1, -1):
        axes[2].axhline(
            sgn * PITCH_BOUND_RAD, color="tab:red", ls=":", lw=1.0, label="pi/12" if sgn > 0 else None
        )
    t, d = trajectory_distance(a, b)
    if len(t):
        axes[3].plot(t, d * 100, color="black", lw=1.2, label="|pos A - pos B|")
    axes[3].axhline(tol_m * 100, color="tab:red", ls=":", lw=1.0, label=f"tolerance {tol_m * 100:g} cm")
    for ax in axes:
        if diverge_s is not None:
            ax.axvline(diverge_s, color="tab:red", lw=1.0)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=4)
    for ax, lab in zip(
        axes, ("position (m)", "front pad force (N)", "pitch (rad)", "distance (cm)"), strict=True
    ):
        ax.set_ylabel(lab)
    axes[3].set_xlabel("sim time (s)")
    where = "never" if diverge_s is None else f"at t = {diverge_s:.2f} s"
    axes[0].set_title(
        f"{la} (solid) vs {lb} (dashed)\ntruth CoG paths diverge by > {tol_m * 100:g} cm {where}", fontsize=9
    )
    fig.tight_layout()
    out = {"compare_timeseries": _save(fig, out_dir / f"{prefix}compare_timeseries.png")}
    fig = _figure("compare_wall_plane")
    ax = fig.add_subplot()
    for tr, ls, lab in ((ta, "-", la), (tb, "--", lb)):
        if len(tr["t"]):
            ax.plot(tr["pos"][:, 1], tr["pos"][:, 2], ls, lw=1.2, label=lab)
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_xaxis()
    ax.set_xlabel("y (m, world; as seen facing the wall, +y to the left)")
    ax.set_ylabel("z (m, world)")
    ax.set_title("wall plane (y-z), A vs B", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    out["compare_wall_plane"] = _save(fig, out_dir / f"{prefix}compare_wall_plane.png")
    return out
