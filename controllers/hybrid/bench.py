"""Timing of the online hybrid MPC per subsystem and solver, on seeded random feasible states.

``bench_online`` returns a JSON-serialisable dict (times in microseconds, wall clock, this process):
for each solver and subsystem the median and p99 of one step's solve (all admissible sequences for lon;
one QP along the constant-mode sequence for lat/alt, as the controller does when lon keeps its mode).
``explicit`` (from bench_explicit.py): online vs explicit sequential (Algorithm 1) and indexed on the
shipped tables' envelope, region counts, table size, and ``ratio_vs_<solver>`` (indexed / online).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from controllers.base import Reference
from controllers.hybrid.automaton import Mode
from controllers.hybrid.mpc import (
    DEFAULT_SOLVER,
    SOLVERS,
    HybridMPC,
    HybridSpecs,
    MPCReference,
    alt_reference,
    build_specs,
    lat_reference,
    lon_reference,
)
from controllers.model import VehicleModel


@dataclass(frozen=True)
class Case:
    """One random test state of a subsystem: state, current mode, mission reference, MPC reference."""

    x0: np.ndarray
    mode: Mode
    ref: Reference
    mref: MPCReference


def random_case(subsystem: str, specs: HybridSpecs, rng: np.random.Generator) -> Case:
    """Draw one state/reference near the operating envelope of ``subsystem`` (may be infeasible)."""
    model, cfg, N = specs.model, specs.config, specs.lon.N
    mode = Mode.PI if rng.random() < 0.5 else Mode.FF
    if subsystem == "lon":
        force = None if rng.random() < 0.2 else float(rng.uniform(0.2, 1.6))
        ref = Reference(
            x=float(rng.uniform(-0.5, 0.05)), y=0.0, z=0.0, vx=float(rng.uniform(-0.2, 0.2)), force=force
        )
        if mode is Mode.FF:
            x0 = np.array(
                [
                    rng.uniform(-0.4, 0.0),
                    rng.uniform(-0.5, 0.5),
                    rng.uniform(-0.3, 0.3),
                    rng.uniform(-2.0, 2.0),
                ]
            )
        else:
            x0 = np.array([0.0, 0.0, rng.uniform(-np.pi / 12, -0.02), rng.uniform(-1.0, 1.0)])
        return Case(x0, mode, ref, lon_reference(model, cfg, ref, x0, N))
    if subsystem == "lat":
        ref = Reference(x=0.0, y=float(rng.uniform(-0.5, 0.5)), z=0.0, vy=float(rng.uniform(-0.3, 0.3)))
        x0 = np.array(
            [rng.uniform(-0.5, 0.5), rng.uniform(-1.0, 1.0), rng.uniform(-0.3, 0.3), rng.uniform(-2.0, 2.0)]
        )
        return Case(x0, mode, ref, lat_reference(model, cfg, ref, x0, N))
    if subsystem == "alt":
        ref = Reference(x=0.0, y=0.0, z=float(rng.uniform(-2.0, 0.0)), vz=float(rng.uniform(-0.3, 0.3)))
        x0 = np.array([rng.uniform(-2.0, 0.0), rng.uniform(-1.0, 1.0)])
        return Case(x0, mode, ref, alt_reference(model, cfg, ref, x0, N))
    raise ValueError(f"unknown subsystem {subsystem!r}")


def constant_sequence_index(mpc: HybridMPC, mode: Mode) -> int:
    """Index of mode^N in the MPC's sequence list."""
    return mpc.sequences.index((mode,) * mpc.spec.N)


def solve_case(mpc: HybridMPC, case: Case) -> tuple[bool, float]:
    """Solve one case as the controller would; returns (feasible, seconds)."""
    idx = None if mpc.spec.name == "lon" else constant_sequence_index(mpc, case.mode)
    t0 = time.perf_counter()
    sol = mpc.solve(case.x0, case.mode, case.mref, idx)
    return sol.feasible, time.perf_counter() - t0


def feasible_cases(subsystem: str, specs: HybridSpecs, mpc: HybridMPC, n: int, seed: int) -> list[Case]:
    """n seeded random cases for which the MPC is feasible (at most 50 n draws)."""
    rng = np.random.default_rng(seed)
    out: list[Case] = []
    for _ in range(50 * n):
        if len(out) >= n:
            break
        c = random_case(subsystem, specs, rng)
        if solve_case(mpc, c)[0]:
            out.append(c)
    return out


def bench_online(n_states: int, seed: int, model: VehicleModel | None = None) -> dict:
    """Median and p99 step solve time (us) per subsystem and solver on n_states seeded feasible states."""
    specs = build_specs(VehicleModel() if model is None else model)
    result: dict = {"n_states": n_states, "seed": seed, "default_solver": DEFAULT_SOLVER, "solvers": {}}
    ref_mpcs = {s: HybridMPC(getattr(specs, s), DEFAULT_SOLVER) for s in ("lon", "lat", "alt")}
    cases = {s: feasible_cases(s, specs, ref_mpcs[s], n_states, seed) for s in ("lon", "lat", "alt")}
    for solver in SOLVERS:
        per: dict = {}
        for sub in ("lon", "lat", "alt"):
            mpc = HybridMPC(getattr(specs, sub), solver)
            for c in cases[sub][:5]:
                solve_case(mpc, c)  # warm-up
            times, n_feas = [], 0
            for c in cases[sub]:
                ok, dt = solve_case(mpc, c)
                times.append(dt)
                n_feas += int(ok)
            arr = np.array(times) * 1e6
            per[sub] = {
                "n": len(times),
                "feasible": n_feas,
                "median_us": float(np.median(arr)) if arr.size else float("nan"),
                "p99_us": float(np.percentile(arr, 99)) if arr.size else float("nan"),
            }
        per["total_median_us"] = float(sum(per[s]["median_us"] for s in ("lon", "lat", "alt")))
        result["solvers"][solver] = per
    result.update(_explicit_section(n_states, seed, model))
    return result


def _explicit_section(n_states: int, seed: int, model: VehicleModel | None) -> dict:
    """Explicit vs online on the tables' envelope (controllers.hybrid.bench_explicit), or the table error."""
    from controllers.hybrid.bench_explicit import bench_explicit
    from controllers.hybrid.tables import TableError

    try:
        ex = bench_explicit(n_states, seed, model)
    except TableError as exc:
        return {"explicit": {"error": str(exc)}}
    ratios = {k: v for k, v in ex.items() if k.startswith("ratio_vs_")}
    return {"explicit": ex, **ratios}


def main(argv: list[str] | None = None) -> int:
    """``python -m controllers.hybrid.bench [--states N] [--seed S] [--verify N]``: the figures as JSON on
    stdout (``hil bench controller`` runs this in its own process: the harness never imports controllers)."""
    import argparse
    import json
    import sys

    p = argparse.ArgumentParser(prog="python -m controllers.hybrid.bench")
    p.add_argument("--states", type=int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--verify", type=int, default=0)
    p.add_argument("--c", action="store_true", help="the exported C library: times and agreement")
    p.add_argument("--float32", action="store_true", help="with --c: the library with float32 tables")
    args = p.parse_args(argv)
    result = bench_online(args.states, args.seed)
    if args.verify:
        from controllers.hybrid.bench_explicit import verify_explicit

        result["verify"] = verify_explicit(args.verify, args.seed)
    if args.c:
        from controllers.hybrid.bench_c import bench_c

        result["c"] = bench_c(args.states, args.verify, args.seed, args.float32)
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
