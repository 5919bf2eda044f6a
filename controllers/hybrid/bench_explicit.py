"""Explicit vs online hybrid MPC: per-step times (Algorithm 1 sequential, indexed) and agreement.

``bench_explicit`` times, on seeded random feasible states of each table's envelope, one step of each
subsystem as the controller runs it (lon: every admissible sequence; lat/alt: along the constant-mode
sequence), for the online solvers (mpc.py's HybridMPC.solve), the explicit law by Algorithm 1
(``table_traversal``) and indexed (search trees and the compiled kernel, ``Table.evaluate``), from
(x0, mode, mref) to u0.
``verify_explicit`` compares the explicit input with (a) the exact optimum of mpc.py's QPs (rows
normalised, daqp primal tolerance 1e-10, same sequence selection as HybridMPC.solve) and (b) mpc.py's
own solve. Times in microseconds, wall clock, this process.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from controllers.hybrid.automaton import Mode
from controllers.hybrid.explicit import (
    SUBSYSTEMS,
    ExplicitMPC,
    Table,
    accurate_solve,
    sample_envelope,
    table_specs,
)
from controllers.hybrid.mpc import SOLVERS, HybridMPC, MPCReference, build_specs
from controllers.hybrid.parametric import RawQP, raw_qp
from controllers.hybrid.tables import default_table_path, header_path, load_tables
from controllers.model import VehicleModel

Case = tuple[str, Mode, np.ndarray, MPCReference]


def _seq_index(mpc: HybridMPC, sub: str, mode: Mode) -> int | None:
    return None if sub == "lon" else mpc.sequences.index((mode,) * mpc.spec.N)


def envelope_cases(specs: Any, mpcs: dict[str, HybridMPC], n: int, seed: int) -> dict[str, list[Case]]:
    """n seeded states per subsystem (half FF, half PI) inside the tables' envelope, online-feasible."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[Case]] = {s: [] for s in SUBSYSTEMS}
    tss = table_specs(specs.model, specs.config)
    N = specs.lon.N
    for sub in SUBSYSTEMS:
        mine = [t for t in tss if t.subsystem == sub]
        for _ in range(60 * n):
            if len(out[sub]) >= n:
                break
            ts = mine[int(rng.integers(len(mine)))]
            x0, mref = sample_envelope(ts, specs.model, specs.config, N, rng)
            sol = mpcs[sub].solve(x0, ts.mode, mref, _seq_index(mpcs[sub], sub, ts.mode))
            if sol.feasible:
                out[sub].append((sub, ts.mode, x0, mref))
    return out


def accurate_online(
    mpc: HybridMPC, raws: list[RawQP], x0: np.ndarray, mode: Mode, mref: MPCReference, seq_index: int | None
) -> tuple[bool, float]:
    """HybridMPC.solve's selection (minimum full cost, |u0| tie-break) over exact QP optima."""
    v = np.concatenate([x0, mref.y_ref.ravel(), mref.u_ref.ravel(), mref.x_term.ravel(), mref.p])
    best: tuple[float, float] | None = None
    cands = range(len(raws)) if seq_index is None else [seq_index]
    for i in cands:
        if mpc.sequences[i][0] is not mode:
            continue
        ok, cost, U = accurate_solve(raws[i], v)
        if not ok:
            continue
        tol = 1e-9 * (1.0 + abs(cost))
        if best is None or cost < best[0] - tol or (abs(cost - best[0]) <= tol and abs(U[0]) < abs(best[1])):
            best = (cost, float(U[0]))
    if best is None:
        return False, math.nan
    return True, float(np.clip(best[1], -mpc.spec.u_max, mpc.spec.u_max))


def _off_manifold(tables: dict[Mode, Table], mode: Mode, x0: np.ndarray, mref: MPCReference) -> bool:
    """Whether the table cannot answer because the reference is off its parameter manifold."""
    t = tables.get(mode)
    return t is None or t.parameters(x0, mref) is None


def _stats(us: list[float]) -> dict[str, float]:
    a = np.array(us) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "n": float(a.size)}


def _tables(
    model: VehicleModel, table_path: str | Path | None
) -> tuple[Any, dict[str, dict[Mode, Table]], Path, dict[str, HybridMPC]]:
    """What bench and verify both start from: specs, the loaded tables, their path, one online MPC each."""
    specs = build_specs(model)
    path = Path(table_path) if table_path else default_table_path(model.N)
    mpcs = {s: HybridMPC(getattr(specs, s)) for s in SUBSYSTEMS}
    return specs, load_tables(path, specs), path, mpcs


def bench_explicit(
    n_states: int, seed: int, model: VehicleModel | None = None, table_path: str | Path | None = None
) -> dict[str, Any]:
    """Per-step times online / explicit sequential / explicit indexed, region counts, table size, ratios."""
    model = VehicleModel() if model is None else model
    specs, tables, path, mpcs = _tables(model, table_path)
    cases = envelope_cases(specs, mpcs, n_states, seed)
    res: dict[str, Any] = {
        "table": str(path),
        "table_bytes": path.stat().st_size,
        "regions": {f"{s}/{m.value}": t.n_regions for s in SUBSYSTEMS for m, t in tables[s].items()},
        "search_trees": json.loads(header_path(path).read_text()).get("index", {}).get("tables", {}),
        "n_states": n_states,
        "seed": seed,
        "online": {},
        "explicit": {},
    }
    res["online"] = _time_online(
        specs,
        {
            s: [(mode, x0, mref, _seq_index(mpcs[s], s, mode)) for _, mode, x0, mref in cases[s]]
            for s in SUBSYSTEMS
        },
    )
    for method in ("sequential", "indexed"):
        per: dict[str, Any] = {}
        for sub in SUBSYSTEMS:
            ex = ExplicitMPC(mpcs[sub], tables[sub], method)
            for _, mode, x0, mref in cases[sub][:5]:
                ex.law(x0, mode, mref, _seq_index(mpcs[sub], sub, mode))  # warm-up (kernel compile, packing)
            times, hits = [], 0
            cs = cases[sub] if method == "indexed" else cases[sub][: max(50, n_states // 10)]
            for _, mode, x0, mref in cs:
                t0 = time.perf_counter()
                _, ok, _, _ = ex.law(x0, mode, mref, _seq_index(mpcs[sub], sub, mode))
                times.append(time.perf_counter() - t0)
                hits += int(ok)
            per[sub] = {**_stats(times), "in_domain": float(hits)}
        per["total_median_us"] = sum(per[s]["median_us"] for s in SUBSYSTEMS)
        res["explicit"][method] = per
    res["explicit"]["kernel"] = _time_kernel(tables, mpcs, cases)
    res["explicit"]["indexed_random"] = res["explicit"]["indexed"]
    ind = res["explicit"]["indexed"]["total_median_us"]
    for solver in SOLVERS:
        res[f"ratio_vs_{solver}"] = ind / res["online"][solver]["total_median_us"]
    res["indexed_below_fastest_online"] = bool(
        ind < min(res["online"][s]["total_median_us"] for s in SOLVERS)
    )
    cl = bench_closed_loop(specs, tables, mpcs, model, table_path)
    res["closed_loop"] = cl
    res["explicit"]["indexed_closed_loop"] = cl["explicit"]["indexed"]
    for solver in SOLVERS:
        res[f"ratio_vs_{solver}_closed_loop"] = cl[f"ratio_vs_{solver}"]
    return res


def _time_kernel(
    tables: dict[str, dict[Mode, Table]], mpcs: dict[str, HybridMPC], cases: dict[str, list[Case]]
) -> dict[str, Any]:
    """The compiled kernel alone per subsystem step (``Table.evaluate_ref``: parameter map, trees,
    region tests, Algorithm 1), on the same states as the law; ``ExplicitMPC.law`` adds its bookkeeping
    and, where a truncated partition has no region, that sequence's online solve."""
    per: dict[str, Any] = {}
    for sub in SUBSYSTEMS:
        parts = []
        for _, mode, x0, mref in cases[sub]:
            t = tables[sub][mode]
            si = _seq_index(mpcs[sub], sub, mode)
            parts.append((t, -1 if si is None else int(np.flatnonzero(t.seq_index == si)[0]), x0, mref))
        for t, part, x0, mref in parts[:5]:
            t.evaluate_ref(x0, mref, part, 0.0)  # warm-up (kernel load)
        times = []
        for t, part, x0, mref in parts:
            t0 = time.perf_counter()
            t.evaluate_ref(x0, mref, part, 0.0)
            times.append(time.perf_counter() - t0)
        per[sub] = _stats(times)
    per["total_median_us"] = sum(per[s]["median_us"] for s in SUBSYSTEMS)
    return per


Call = tuple[Mode, np.ndarray, MPCReference, int | None]


def closed_loop_calls(
    model: VehicleModel, table_path: str | Path | None, steps: int = 800
) -> dict[str, list[Call]]:
    """The (x0, mode, mref, sequence) each subsystem's MPC gets in a simulated docking: hybrid-explicit
    in closed loop with its own PWA prediction model (start 1 m off the wall, approach reference 0.25
    m/s, contact when x reaches 0, 0.5 N asked in contact; lateral and vertical offsets of 5 cm)."""
    from controllers.base import ControlInput, Reference
    from controllers.hybrid.explicit import HybridExplicit

    ctrl = HybridExplicit(model, table_path=None if table_path is None else str(table_path))
    calls: dict[str, list[Call]] = {s: [] for s in SUBSYSTEMS}
    for sub in SUBSYSTEMS:
        ex = ctrl.explicit[sub]
        orig = ex.solve

        def rec(x0: Any, mode: Any, ref: Any, seq: Any = None, _s: str = sub, _o: Any = orig) -> Any:
            calls[_s].append((Mode(mode), np.array(x0, dtype=float), ref, seq))
            return _o(x0, mode, ref, seq)

        ex.solve = rec  # type: ignore[method-assign, assignment]
    pwa = {s: getattr(ctrl.specs, s).pwa for s in SUBSYSTEMS}
    x = {
        "lon": np.array([-1.0, 0.0, 0.0, 0.0]),
        "lat": np.array([0.05, 0.0, 0.0, 0.0]),
        "alt": np.array([-0.95, 0.0]),
    }
    ref = Reference(x=0.05, y=0.0, z=-1.0, vx=0.25, force=0.5)
    prev = Mode.FF
    for k in range(steps):
        inp = ControlInput(
            t=k * model.Ts,
            x_lon=x["lon"],
            x_lat=x["lat"],
            x_alt=x["alt"],
            psi=0.0,
            contact=bool(x["lon"][0] >= 0.0),
            ref=ref,
        )
        out = ctrl.step(inp)
        mode = ctrl.mode
        u = {"lon": out.internals["theta_r"], "lat": out.internals["phi_r"], "alt": out.internals["T_r"]}
        for s in SUBSYSTEMS:
            m = mode if s == "lon" else (Mode.PI if mode is Mode.PI else Mode.FF)
            x[s] = pwa[s].step(m, x[s], float(u[s]), prev)
        if mode is Mode.PI:
            x["lon"][0] = max(float(x["lon"][0]), 0.0)
        prev = mode
    return calls


def _time_online(specs: Any, calls: dict[str, list[Call]]) -> dict[str, Any]:
    """Per-step times of HybridMPC.solve on ``calls`` (per subsystem), for each online solver."""
    out: dict[str, Any] = {}
    for solver in SOLVERS:
        per: dict[str, Any] = {}
        for sub in SUBSYSTEMS:
            mpc = HybridMPC(getattr(specs, sub), solver)
            times = []
            for mode, x0, mref, si in calls[sub]:
                t0 = time.perf_counter()
                mpc.solve(x0, mode, mref, si)
                times.append(time.perf_counter() - t0)
            per[sub] = _stats(times)
        per["total_median_us"] = sum(per[s]["median_us"] for s in SUBSYSTEMS)
        out[solver] = per
    return out


def bench_closed_loop(
    specs: Any,
    tables: dict[str, dict[Mode, Table]],
    mpcs: dict[str, HybridMPC],
    model: VehicleModel,
    table_path: str | Path | None = None,
) -> dict[str, Any]:
    """Per-step times along a simulated closed-loop docking (:func:`closed_loop_calls`): online solvers
    and the indexed law on the same calls; the indexed law is checked against Algorithm 1's loop
    (``sequential``) on every call."""
    calls = closed_loop_calls(model, table_path)
    out: dict[str, Any] = {"steps": len(calls["lon"]), "online": {}, "explicit": {}}
    out["online"] = _time_online(specs, calls)
    per: dict[str, Any] = {}
    differ = 0
    for sub in SUBSYSTEMS:
        ex = ExplicitMPC(mpcs[sub], tables[sub], "indexed")
        seq = ExplicitMPC(mpcs[sub], tables[sub], "sequential")
        times, hits, off = [], 0, 0
        for j, (mode, x0, mref, si) in enumerate(calls[sub]):
            t0 = time.perf_counter()
            u, ok, _, _ = ex.law(x0, mode, mref, si)
            times.append(time.perf_counter() - t0)
            if j % 10 == 0:  # the loop over every region takes ~10 ms
                us, oks, _, _ = seq.law(x0, mode, mref, si)
                differ += int(ok != oks or (ok and abs(u - us) > 1e-9))
            hits += int(ok)
            off += int(not ok and _off_manifold(tables[sub], mode, x0, mref))
            ex.u_prev = seq.u_prev = u
        per[sub] = {
            **_stats(times),
            "in_domain": float(hits),
            "off_manifold": float(off),
            "no_region": float(len(times) - hits - off),
            "partial_online": float(ex.n_partial_online),
        }
    per["total_median_us"] = sum(per[s]["median_us"] for s in SUBSYSTEMS)
    per["sequential_vs_indexed_differ"] = differ
    out["explicit"]["indexed"] = per
    for solver in SOLVERS:
        out[f"ratio_vs_{solver}"] = per["total_median_us"] / out["online"][solver]["total_median_us"]
    out["indexed_below_fastest_online"] = bool(
        per["total_median_us"] < min(out["online"][s]["total_median_us"] for s in SOLVERS)
    )
    return out


def verify_explicit(
    n_states: int, seed: int, model: VehicleModel | None = None, table_path: str | Path | None = None
) -> dict[str, Any]:
    """Agreement of the explicit input (indexed; sequential on a subset) with the online input, on
    ``n_states`` seeded online-feasible states per subsystem at which the table answers.

    Feasible samples the table cannot answer are drawn past, not compared, and counted by cause:
    ``off_manifold`` (a reference the table's parameterisation does not span; the controller solves
    those online) and ``no_region`` (Algorithm 1's out-of-domain case)."""
    model = VehicleModel() if model is None else model
    specs, tables, path, mpcs = _tables(model, table_path)
    layouts = {s: tables[s][next(iter(tables[s]))].layout for s in SUBSYSTEMS if tables[s]}
    raws = {s: [raw_qp(q, layouts[s]) for q in mpcs[s]._qps] for s in layouts}
    # a few per cent of spare samples for the ones the table cannot answer (0.3 % measured on lon)
    cases = envelope_cases(specs, mpcs, n_states + n_states // 20 + 50, seed)
    out: dict[str, Any] = {"table": str(path), "n_states": n_states, "seed": seed, "tolerance": 1e-6}
    for sub in layouts:
        ex = ExplicitMPC(mpcs[sub], tables[sub], "indexed")
        exs = ExplicitMPC(mpcs[sub], tables[sub], "sequential")
        du_exact: list[float] = []
        du_mpc: list[float] = []
        n_bad = n_bad_mpc = n_seq_diff = 0
        n_sampled = n_off = n_none = 0
        for _, mode, x0, mref in cases[sub]:
            if len(du_exact) >= n_states:
                break
            n_sampled += 1
            si = _seq_index(mpcs[sub], sub, mode)
            u, ok, _, _ = ex.law(x0, mode, mref, si)
            if n_sampled <= 500:
                us, oks, _, _ = exs.law(x0, mode, mref, si)
                n_seq_diff += int(oks != ok or (ok and abs(us - u) > 1e-9))
            if not ok:
                off = _off_manifold(tables[sub], mode, x0, mref)
                n_off += int(off)
                n_none += int(not off)
                continue
            okx, ux = accurate_online(mpcs[sub], raws[sub], x0, mode, mref, si)
            d = abs(u - ux) if okx else math.inf
            du_exact.append(d)
            n_bad += int(d > 1e-6)
            dm = abs(u - mpcs[sub].solve(x0, mode, mref, si).u0)
            du_mpc.append(dm)
            n_bad_mpc += int(dm > 1e-6)
        a = np.array(du_exact) if du_exact else np.array([math.nan])
        b = np.array(du_mpc) if du_mpc else np.array([math.nan])
        out[sub] = {
            "compared": len(du_exact),
            "sampled": n_sampled,
            "off_manifold": n_off,
            "no_region": n_none,
            "exact_max_du": float(np.max(a)),
            "exact_p99_du": float(np.percentile(a, 99)),
            "exact_over_tol": n_bad,
            "mpc_max_du": float(np.max(b)),
            "mpc_median_du": float(np.median(b)),
            "mpc_over_tol": n_bad_mpc,
            "sequential_vs_indexed_differ": n_seq_diff,
        }
    return out
