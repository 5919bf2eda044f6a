"""The exported C library against the Python kernel: per-step times and agreement (``hil bench controller --c``).

The library (export_c.py) is compiled with the system C compiler together with a small driver
(``c_driver.c`` beside this file) into a cache directory keyed by the table's checksum, the storage
precision and the generator's source, so a second run reuses it. The driver reads the cases (table,
partition, previous input, v = [x0; vec(mref)]) from a file, calls ``el_evaluate`` on each and writes
status, region and u0 back, with the time of each call (wall
clock, ``CLOCK_MONOTONIC``, one call per case). The cases are those of the Python bench (``envelope_cases``: seeded states
inside each table's envelope, online-feasible) and the Python reference is ``Table.evaluate`` on the
same v, the same partition and the same previous input.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.hybrid.automaton import Mode
from controllers.hybrid.bench_explicit import _seq_index, _tables, envelope_cases
from controllers.hybrid.explicit import SUBSYSTEMS, Table
from controllers.hybrid.export_c import CFLAGS, c_compiler, export_c
from controllers.hybrid.tables import default_table_path, filters_path, header_path
from controllers.model import VehicleModel
from hil.links.cbuild import compile_c, default_cache_dir, find_compiler

__all__ = [
    "CBuild",
    "build_c",
    "build_library",
    "link_with_library",
    "run_c",
    "bench_c",
    "compare_c",
    "verify_cases",
    "VerifyCases",
    "CCompilerMissing",
]

DRIVER = Path(__file__).with_name("c_driver.c")
_ORDER = [f"{s}/{m.value}" for s in SUBSYSTEMS for m in (Mode.FF, Mode.PI)]
_GENERATOR = (
    "export_c.py",
    "lookup_kernel.py",
    "search_tree.py",
    "tables.py",
)  # what the exported arrays come from
_REPS = 1  # calls per timed case (1: each case once, as the Python bench times it)


class CCompilerMissing(RuntimeError):
    """No system C compiler ($CC, cc, gcc, clang) on PATH."""


@dataclass(frozen=True)
class CBuild:
    """A compiled driver and the library it links."""

    lib: Path
    driver: Path
    float32: bool
    nv_max: int


def cache_dir() -> Path:
    """hil.links.cbuild's cache directory / explicit-c."""
    return default_cache_dir() / "explicit-c"


def build_library(
    float32: bool = False, table_path: str | Path | None = None, model: VehicleModel | None = None
) -> Path:
    """The exported library with its compiled objects (``obj/*.o``), in the cache; exported on first use."""
    if c_compiler() is None:
        raise CCompilerMissing(find_compiler().reason)
    model = VehicleModel() if model is None else model
    path = Path(table_path) if table_path else default_table_path(model.N)
    sha = json.loads(header_path(path).read_text()).get("sha256", "")
    here = Path(__file__).parent
    gen = hashlib.sha256(b"".join((here / f).read_bytes() for f in _GENERATOR)).hexdigest()
    fp = filters_path(path)
    filt = hashlib.sha256(fp.read_bytes()).hexdigest() if fp.is_file() else "none"
    key = hashlib.sha256(f"{sha}:{filt}:{float32}:{gen}:{c_compiler()}".encode()).hexdigest()[:16]
    lib = cache_dir() / f"{'f32' if float32 else 'f64'}-{key}"
    if not (lib / "obj" / "explicit_law.o").is_file():
        cache_dir().mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix="build-", dir=cache_dir()))
        export_c(tmp, float32, path, model, keep_objects=True)
        try:
            tmp.rename(lib)
        except OSError:  # another process finished first: theirs is complete
            shutil.rmtree(tmp, ignore_errors=True)
    return lib


def link_with_library(lib: Path, sources: list[Path], output: Path, mavlink: bool = False) -> Path:
    """Compile ``sources`` and link them with the library's objects (hil.links.cbuild)."""
    objs = sorted((lib / "obj").glob("*.o"))
    return compile_c(
        [*sources, *objs],
        output,
        include_dirs=[lib],
        flags=[*CFLAGS[1:], "-lm"],
        with_mavlink=mavlink,
    )


def build_c(
    float32: bool = False, table_path: str | Path | None = None, model: VehicleModel | None = None
) -> CBuild:
    """The library (cached) and the driver linked with it."""
    lib = build_library(float32, table_path, model)
    drv = lib / f"el_driver-{hashlib.sha256(DRIVER.read_bytes()).hexdigest()[:8]}"
    if not drv.is_file():
        tmp = drv.with_name(drv.name + f".{os.getpid()}")
        link_with_library(lib, [DRIVER], tmp)
        tmp.rename(drv)
    hdr = (lib / "explicit_law.h").read_text()
    nv_max = int(hdr.split("#define EL_NV_MAX ")[1].split()[0])
    return CBuild(lib, drv, float32, nv_max)


@dataclass
class Cases:
    """Driver input: per case the table (index into _ORDER), partition, previous input and v."""

    table: np.ndarray
    part: np.ndarray
    u_prev: np.ndarray
    V: np.ndarray  # (n, nv_max), zero-padded


def run_c(b: CBuild, cases: Cases) -> dict[str, np.ndarray]:
    """Run the driver on ``cases``: status, region, u0, cost, time (s) per case."""
    n = cases.table.size
    with tempfile.TemporaryDirectory() as td:
        fin, fout = Path(td) / "in.bin", Path(td) / "out.bin"
        with open(fin, "wb") as f:
            f.write(np.array([n, b.nv_max, _REPS], dtype=np.int32).tobytes())
            for i in range(n):
                f.write(np.array([cases.table[i], cases.part[i]], dtype=np.int32).tobytes())
                f.write(np.array([cases.u_prev[i]], dtype=np.float64).tobytes())
                f.write(np.ascontiguousarray(cases.V[i], dtype=np.float64).tobytes())
        subprocess.run([str(b.driver), str(fin), str(fout)], check=True, capture_output=True)
        rec = np.dtype([("status", "<i4"), ("region", "<i4"), ("u0", "<f8"), ("cost", "<f8"), ("t", "<f8")])
        out = np.fromfile(fout, dtype=rec)
    if out.size != n:
        raise RuntimeError(f"{b.driver}: wrote {out.size} results for {n} cases")
    return {k: out[k] for k in rec.names or ()}


def _cases(
    tables: dict[str, dict[Mode, Table]], calls: dict[str, list[Any]], mpcs: Any, nv_max: int
) -> tuple[Cases, list[dict[str, Any]]]:
    """Cases for the driver and the Python kernel's answer on each (u_prev 0, as the bench's first call)."""
    rows: list[tuple[int, int, float, np.ndarray]] = []
    ref: list[dict[str, Any]] = []
    for sub in SUBSYSTEMS:
        for _, mode, x0, mref in calls[sub]:
            t = tables[sub][mode]
            si = _seq_index(mpcs[sub], sub, mode)
            part = -1 if si is None else int(np.flatnonzero(t.seq_index == si)[0])
            v = np.concatenate([x0, t.layout.vec(mref)])
            u, status, r = t.evaluate(v, part, 0.0)
            J = math.nan
            if status == 1:
                zeta, theta = t.parameters(x0, mref)  # type: ignore[misc]  # on the manifold: a region held it
                J = t.region_cost(r, zeta, float(t.seq_costs(theta)[t.part[r]]))
            vv = np.zeros(nv_max)
            vv[: v.size] = v
            rows.append((_ORDER.index(f"{sub}/{mode.value}"), part, 0.0, vv))
            ref.append({"sub": sub, "u": u, "status": status, "region": r, "cost": J})
    cs = Cases(
        np.array([r[0] for r in rows], dtype=np.int32),
        np.array([r[1] for r in rows], dtype=np.int32),
        np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]).reshape(len(rows), nv_max),
    )
    return cs, ref


@dataclass
class VerifyCases:
    """The ``--verify`` states as driver cases and the Python kernel's answers on them (one draw serves
    the double and the float32 library alike)."""

    n_states: int
    seed: int
    table: Path
    cases: Cases
    ref: list[dict[str, Any]]


def verify_cases(
    n_states: int, seed: int, model: VehicleModel | None = None, table_path: str | Path | None = None
) -> VerifyCases:
    """``n_states`` answered per subsystem as verify_explicit draws them (n + n/20 + 50 feasible states
    each), with the Python kernel's answers."""
    model = VehicleModel() if model is None else model
    specs, tables, path, mpcs = _tables(model, table_path)
    nv_max = max(int(t.Zv.shape[1]) for by_mode in tables.values() for t in by_mode.values())
    calls = envelope_cases(specs, mpcs, n_states + n_states // 20 + 50, seed)
    cases, ref = _cases(tables, calls, mpcs, nv_max)
    return VerifyCases(n_states, seed, path, cases, ref)


def compare_c(
    n_states: int,
    seed: int,
    float32: bool = False,
    model: VehicleModel | None = None,
    table_path: str | Path | None = None,
    drawn: VerifyCases | None = None,
) -> dict[str, Any]:
    """C vs Python kernel on the ``--verify`` states (``n_states`` answered per subsystem, as
    verify_explicit draws them; ``drawn``: those of :func:`verify_cases`, drawn once for several
    calls) and the C per-step times on them; per subsystem: cases, same status, same region, max |du|
    where both answer, median and p99 us."""
    model = VehicleModel() if model is None else model
    b = build_c(float32, table_path, model)
    if drawn is None or drawn.n_states != n_states or drawn.seed != seed:
        drawn = verify_cases(n_states, seed, model, table_path)
    cases, ref = drawn.cases, drawn.ref
    if cases.V.shape[1] != b.nv_max:
        raise RuntimeError(f"{b.lib}: EL_NV_MAX {b.nv_max} differs from the tables' {cases.V.shape[1]}")
    res = run_c(b, cases)
    out: dict[str, Any] = {
        "library": str(b.lib),
        "float32": float32,
        "table": str(drawn.table),
        "n_states": n_states,
        "seed": seed,
    }
    subs = np.array([r["sub"] for r in ref])
    for sub in SUBSYSTEMS:
        idx = np.flatnonzero(subs == sub)
        st_py = np.array([ref[i]["status"] for i in idx])
        answered = np.flatnonzero(st_py == 1)
        idx = idx[: answered[min(n_states, answered.size) - 1] + 1] if answered.size else idx
        st_py = np.array([ref[i]["status"] for i in idx])
        reg_py = np.array([ref[i]["region"] for i in idx])
        u_py = np.array([ref[i]["u"] for i in idx])
        st_c, reg_c, u_c = res["status"][idx], res["region"][idx], res["u0"][idx]
        both = (st_py == 1) & (st_c == 1)
        du = np.abs(u_c[both] - u_py[both])
        J_py = np.array([ref[i]["cost"] for i in idx])[both]
        dJ = np.abs(res["cost"][idx][both] - J_py) / (1.0 + np.abs(J_py))
        t_us = res["t"][idx] * 1e6
        out[sub] = {
            "cases": int(idx.size),
            "answered": int(np.sum(st_py == 1)),
            "same_status": int(np.sum(st_py == st_c)),
            "same_region": int(np.sum(reg_py == reg_c)),
            "max_du": float(du.max()) if du.size else 0.0,
            "p99_du": float(np.percentile(du, 99)) if du.size else 0.0,
            "over_1e-9": int(np.sum(du > 1e-9)),
            "max_dcost_rel": float(dJ.max()) if dJ.size else 0.0,  # |J_c - J_py| / (1 + |J_py|)
            "median_us": float(np.median(t_us)),
            "p99_us": float(np.percentile(t_us, 99)),
        }
    return out


def bench_c(
    n_states: int,
    verify: int,
    seed: int,
    float32: bool = False,
    model: VehicleModel | None = None,
    table_path: str | Path | None = None,
) -> dict[str, Any]:
    """``hil bench controller --c``: C per-step times on the bench's states (``n_states`` per subsystem,
    the Python bench's seed) and, with ``verify`` > 0, the agreement on the --verify states."""
    model = VehicleModel() if model is None else model
    b = build_c(float32, table_path, model)
    specs, tables, path, mpcs = _tables(model, table_path)
    calls = envelope_cases(specs, mpcs, n_states, seed)
    cases, ref = _cases(tables, calls, mpcs, b.nv_max)
    res = run_c(b, cases)
    subs = np.array([r["sub"] for r in ref])
    timing: dict[str, Any] = {}
    for sub in SUBSYSTEMS:
        t_us = res["t"][subs == sub] * 1e6
        timing[sub] = {
            "median_us": float(np.median(t_us)),
            "p99_us": float(np.percentile(t_us, 99)),
            "n": int(t_us.size),
        }
    timing["total_median_us"] = sum(timing[s]["median_us"] for s in SUBSYSTEMS)
    sizes = (b.lib / "explicit_law.h").read_text().split("Sizes measured")[1].split("*\n")[0]
    out: dict[str, Any] = {
        "library": str(b.lib),
        "float32": float32,
        "timing": timing,
        "sizes": " ".join(sizes.split()),
    }
    if verify:
        out["agreement"] = compare_c(verify, seed, float32, model, table_path)
    return out
