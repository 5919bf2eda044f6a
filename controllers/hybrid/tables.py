"""Explicit-law table files: build (both cores), save, load with problem-description and checksum checks.

A table set is two files under ``controllers/data/``: ``hybrid_explicit_N<N>.npz.zst`` (an .npz of the
arrays ``<sub>_<mode>/<field>``, zstd-compressed) and ``hybrid_explicit_N<N>.json`` (the header: format version, model
parameters, MPC config, horizon, envelope boxes, sequences, parameter names, build command and
statistics, the sha256 of the .npz and a fingerprint of the problem). Each table carries its partitions'
search trees (``<sub>_<mode>/tree_<field>``, search_tree.py); ``hil-controller build --index-only``
recomputes them for an existing file without redoing the mp-QPs. The fingerprint hashes mpc.py's
QP data of every sequence (float32-rounded) and its reference functions at seeded envelope points, so
a re-tune of mpc.py, controller parameters or the model makes the shipped table refuse to load.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import multiprocessing as mp
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import zstandard

from controllers.hybrid.automaton import Mode
from controllers.hybrid.explicit import (
    INSIDE_TOL,
    SUBSYSTEMS,
    BuildOptions,
    Manifold,
    Partition,
    Table,
    TableSpec,
    assemble_table,
    build_partition,
    reference_manifold,
    sample_envelope,
    table_key_layout,
    table_specs,
)
from controllers.hybrid.lookup_kernel import _F_FIELDS as _K_FIELDS
from controllers.hybrid.lookup_kernel import _I_FIELDS as _K_IFIELDS
from controllers.hybrid.lookup_kernel import _N_DIMS as _K_NDIMS
from controllers.hybrid.lookup_kernel import KernelTable
from controllers.hybrid.mpc import HybridSpecs, MPCConfig, _SequenceQP, build_specs, mode_sequences
from controllers.hybrid.parametric import raw_qp
from controllers.hybrid.search_tree import LeafFilters, SearchTrees, build_leaf_filters
from controllers.model import VehicleModel

log = logging.getLogger("hil-controller.build")
FORMAT_VERSION = 2  # 2: with the partitions' search trees
DATA_DIR = Path(__file__).resolve().parents[1] / "data"
_FIELDS = (
    "Zv",
    "v_c",
    "T",
    "seq_index",
    "Y",
    "y",
    "y0",
    "part",
    "ptr",
    "Hc",
    "Kc",
    "FU",
    "GU",
    "Qz",
    "fz",
    "gz",
    "complete",
)
_TREE_FIELDS = ("roots", "plane", "child", "leaf_ptr", "leaf_ids", "screen")


class TableError(ValueError):
    """A table file that cannot be used (missing, corrupt, or built for another problem)."""


def default_table_path(N: int) -> Path:
    """controllers/data/hybrid_explicit_N<N>.npz.zst."""
    return DATA_DIR / f"hybrid_explicit_N{N}.npz.zst"


def header_path(path: str | Path) -> Path:
    """The JSON header next to a table file (x.npz.zst, x.npz -> x.json)."""
    p = Path(path)
    return p.with_name(p.name.removesuffix(".zst").removesuffix(".npz") + ".json")


def problem_fingerprint(specs: HybridSpecs, N: int) -> str:
    """sha256 of mpc.py's per-sequence QP data, its reference functions at seeded points, and the envelope."""
    h = hashlib.sha256()
    seqs = mode_sequences(N)
    for sub in SUBSYSTEMS:
        spec = getattr(specs, sub)
        layout = table_key_layout(spec)
        for s in seqs:
            raw = raw_qp(_SequenceQP(spec, s, "daqp"), layout)
            for a in (
                raw.H,
                raw.Fv,
                raw.c,
                raw.Yv,
                raw.yv,
                np.array([raw.y0]),
                raw.A,
                raw.b,
                raw.Sv,
                raw.Gp,
                raw.hp,
            ):
                h.update(np.ascontiguousarray(a, dtype=np.float64).astype(np.float32).tobytes())
            h.update(np.asarray(raw.eq, dtype=np.uint8).tobytes())
    for ts in table_specs(specs.model, specs.config):
        h.update(json.dumps(_spec_json(ts), sort_keys=True).encode())
        rng = np.random.default_rng(12345)
        layout = table_key_layout(getattr(specs, ts.subsystem))
        for _ in range(8):
            x0, mref = sample_envelope(ts, specs.model, specs.config, N, rng)
            h.update(np.concatenate([x0, layout.vec(mref)]).astype(np.float32).tobytes())
    return h.hexdigest()


def _cached_fingerprint(specs: HybridSpecs, N: int) -> str:
    """``problem_fingerprint`` (seconds: it rebuilds every sequence's QP), computed once per problem and
    code: keyed by the model, config and N, every source file that builds the QPs, and numpy/scipy's
    versions; a change to any of them computes it afresh."""
    import scipy

    from controllers.cache import cached_arrays, digest

    here = Path(__file__).resolve().parent
    sources = [p.read_bytes() for p in sorted(here.glob("*.py"))] + [(here.parent / "model.py").read_bytes()]
    problem = json.dumps(_problem(specs.model, specs.config, N), sort_keys=True, default=float)
    key = digest([problem, np.__version__, scipy.__version__, *sources], __file__)
    got = cached_arrays("fingerprint", key, lambda: {"sha256": np.array(problem_fingerprint(specs, N))})
    return str(got["sha256"])


def _pack(name: str, a: np.ndarray) -> np.ndarray:
    """File form of a table field: only the first input of the U law (the full law is ~16 MB at N = 10)
    and the upper triangle of the symmetric Q_r."""
    if name in ("FU", "GU"):
        return np.ascontiguousarray(a[:, :1])
    if name == "Qz":
        iu = np.triu_indices(a.shape[1])
        return np.ascontiguousarray(a[:, iu[0], iu[1]])
    return a


def _unpack(name: str, a: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_pack` (Q_r symmetric)."""
    if name == "Qz":
        m = a.shape[1]
        d = int(round((np.sqrt(8 * m + 1) - 1) / 2))
        iu = np.triu_indices(d)
        Q = np.zeros((a.shape[0], d, d))
        Q[:, iu[0], iu[1]] = a
        Q[:, iu[1], iu[0]] = a
        return Q
    return a


def _spec_json(ts: TableSpec) -> dict[str, Any]:
    return {
        "subsystem": ts.subsystem,
        "mode": ts.mode.value,
        "names": list(ts.names),
        "lo": list(ts.lo),
        "hi": list(ts.hi),
        "Az": [list(r) for r in ts.Az],
        "bz": list(ts.bz),
    }


def _problem(model: VehicleModel, cfg: MPCConfig, N: int) -> dict[str, Any]:
    return {"model": asdict(model), "config": asdict(cfg), "N": N}


# --------------------------------------------------------------------------------------------------
# build

_WORKER: dict[str, Any] = {}


def _init_worker(model: VehicleModel, cfg: MPCConfig, N: int) -> None:
    _WORKER["specs"] = build_specs(model, cfg, N)


def _work(task: tuple[TableSpec, Manifold, int, tuple[Mode, ...], BuildOptions]) -> tuple[str, Partition]:
    ts, man, i, seq, opts = task
    return ts.key, build_partition(_WORKER["specs"], ts, man, i, seq, opts)


def build_tables(
    out: str | Path,
    model: VehicleModel | None = None,
    cfg: MPCConfig | None = None,
    N: int | None = None,
    opts: BuildOptions | None = None,
    workers: int = 2,
    command: str = "",
    subsystems: tuple[str, ...] = SUBSYSTEMS,
) -> dict[str, Any]:
    """Build every table (one process per core over the mode sequences) and write ``out`` + header."""
    model = VehicleModel() if model is None else model
    cfg = MPCConfig() if cfg is None else cfg
    N = model.N if N is None else N
    opts = BuildOptions() if opts is None else opts
    t0 = time.perf_counter()
    specs = build_specs(model, cfg, N)
    seqs = mode_sequences(N)
    tss = [ts for ts in table_specs(model, cfg) if ts.subsystem in subsystems]
    mans = {ts.key: reference_manifold(ts, model, cfg, N) for ts in tss}
    tasks = [(ts, mans[ts.key], i, s, opts) for ts in tss for i, s in enumerate(seqs) if s[0] is ts.mode]
    tasks.sort(key=lambda t: -len([m for m in t[3] if m is Mode.FF]))  # big FF-heavy sequences first
    parts: dict[str, list[Partition]] = {ts.key: [] for ts in tss}
    with _progress(len(tasks), "mp-QP partitions") as advance:
        if workers > 1:
            with mp.get_context("fork").Pool(workers, _init_worker, (model, cfg, N)) as pool:
                for key, part in pool.imap_unordered(_work, tasks):
                    parts[key].append(part)
                    _log_part(key, part, t0)
                    advance()
        else:
            _init_worker(model, cfg, N)
            for t in tasks:
                key, part = _work(t)
                parts[key].append(part)
                _log_part(key, part, t0)
                advance()
    tables = {}
    for ts in tss:
        ps = sorted(parts[ts.key], key=lambda p: p.seq_index)
        tables[ts.key] = (ts, assemble_table(ts, getattr(specs, ts.subsystem), mans[ts.key], ps), ps)
    seconds = time.perf_counter() - t0
    header = {
        "format_version": FORMAT_VERSION,
        "problem": _problem(model, cfg, N),
        "fingerprint": problem_fingerprint(specs, N),
        "tables": {
            key: {
                **_spec_json(ts),
                "sequences": ["".join(m.value[0] for m in p.seq) for p in ps],
                "sequence_index": [p.seq_index for p in ps],
                "regions": [len(p.regions) for p in ps],
                "stats": [p.stats for p in ps],
                "theta_dim": int(tab.T.shape[1]),
            }
            for key, (ts, tab, ps) in tables.items()
        },
        "build": {
            "command": command,
            "seconds": seconds,
            "workers": workers,
            "options": asdict(opts),
        },
    }
    _index_and_write(Path(out), {key: tab for key, (_, tab, _) in tables.items()}, header, workers, command)
    header["filters"] = write_filters(out, workers)
    return header


def _index_and_write(
    out: Path, tables: dict[str, Table], header: dict[str, Any], workers: int, command: str
) -> None:
    """Build each table's search trees (when missing), write the .npz and its header (checksum, sizes)."""
    t0 = time.perf_counter()
    index: dict[str, Any] = {}
    arrays: dict[str, np.ndarray] = {}
    with _progress(len(tables), "search trees") as advance:
        for key, tab in tables.items():
            _index_one(key, tab, workers, arrays, index)
            advance()
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    # zstd at level 19 keeps the float64 tables 28 % smaller than savez_compressed's zlib
    data = zstandard.ZstdCompressor(level=19).compress(buf.getvalue())
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(data)
    header["format_version"] = FORMAT_VERSION
    header["sha256"] = hashlib.sha256(data).hexdigest()
    header["build"]["file_bytes"] = len(data)
    header["index"] = {"command": command, "seconds": time.perf_counter() - t0, "tables": index}
    header_path(out).write_text(json.dumps(header, indent=1, default=float) + "\n")


def _index_one(
    key: str, tab: Table, workers: int, arrays: dict[str, np.ndarray], index: dict[str, Any]
) -> None:
    """One table's search trees (built when missing) and its arrays in file form, into ``arrays``."""
    t1 = time.perf_counter()
    tr = tab.index(workers)
    name = key.replace("/", "_")
    for f in _FIELDS:
        arrays[f"{name}/{f}"] = _pack(f, np.asarray(getattr(tab, f)))
    for f in _TREE_FIELDS:
        arrays[f"{name}/tree_{f}"] = np.asarray(getattr(tr, f))
    entries = np.diff(tr.leaf_ptr)
    index[key] = {
        "nodes": int(tr.plane.shape[0]),
        "leaves": int(entries.size),
        "leaf_entries": int(tr.leaf_ids.size),
        "leaf_entries_max": int(entries.max()) if entries.size else 0,
        "depth_max": int(tr.depth().max()) if entries.size else 0,
        "box_fallback_regions": tr.n_box_fallback,
        "seconds": time.perf_counter() - t1,
    }
    log.info("%s: search trees %s", key, index[key])


def index_tables(path: str | Path, workers: int = 2, command: str = "") -> dict[str, Any]:
    """Recompute the search trees of the table file ``path`` in place (format 1 files gain them)."""
    path = Path(path)
    header, npz = _read(path, accept_versions=(1, FORMAT_VERSION))
    model = VehicleModel.from_mapping({k: v for k, v in header["problem"]["model"].items() if v is not None})
    cfg = MPCConfig(**header["problem"]["config"])
    specs = build_specs(model, cfg, int(header["problem"]["N"]))
    tables = {
        f"{s}/{m.value}": t for s, by_mode in _tables_of(path, npz, specs).items() for m, t in by_mode.items()
    }
    for t in tables.values():
        t.trees = None
    _index_and_write(path, tables, header, workers, command)
    header["filters"] = write_filters(path, workers)
    return header


@contextlib.contextmanager
def _progress(total: int, what: str) -> Iterator[Callable[[], None]]:
    """A rich progress bar on a terminal (stderr); elsewhere the log lines are the progress."""
    if not sys.stderr.isatty():
        yield lambda: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn(what), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), transient=False
    ) as bar:
        task = bar.add_task(what, total=total)
        yield lambda: bar.advance(task)


def _log_part(key: str, part: Partition, t0: float) -> None:
    st = part.stats
    log.info(
        "%s %s: %d regions (%d dropped, complete %d) in %.1f s CPU; t = %.0f s",
        key,
        "".join(m.value[0] for m in part.seq),
        len(part.regions),
        int(st.get("dropped", 0)),
        int(st.get("complete", 0)),
        st.get("cpu_seconds", 0.0),
        time.perf_counter() - t0,
    )


# --------------------------------------------------------------------------------------------------
# load


def _read(path: Path, accept_versions: tuple[int, ...] = (FORMAT_VERSION,)) -> tuple[dict[str, Any], Any]:
    """Header and arrays of a table file, after its existence, version and checksum checks."""
    header, data = _checked(path, accept_versions)
    return header, _open(path, data)


def _checked(
    path: Path, accept_versions: tuple[int, ...] = (FORMAT_VERSION,)
) -> tuple[dict[str, Any], bytes]:
    """Header and bytes of a table file, after its existence, version and checksum checks."""
    hp = header_path(path)
    if not path.is_file() or not hp.is_file():
        raise TableError(
            f"{path}: explicit table missing (build it with `hil-controller build --out {path}`)"
        )
    try:
        header = json.loads(hp.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise TableError(f"{hp}: unreadable header ({exc})") from None
    data = path.read_bytes()
    version = header.get("format_version")
    if version not in accept_versions:
        hint = (
            " (no search trees: `hil-controller build --index-only --out FILE` adds them)"
            if version == 1
            else ""
        )
        raise TableError(f"{path}: format version {version} != {FORMAT_VERSION}{hint}")
    if hashlib.sha256(data).hexdigest() != header.get("sha256"):
        raise TableError(
            f"{path}: checksum mismatch (sha256 of the file differs from its header): corrupt table"
        )
    return header, data


def _open(path: Path, data: bytes) -> Any:
    """The arrays of a checked table file's bytes."""
    try:
        raw = (
            data if data[:2] == b"PK" else zstandard.ZstdDecompressor().decompress(data)
        )  # format 1: zlib npz
        return np.load(io.BytesIO(raw))
    except (OSError, ValueError, zstandard.ZstdError) as exc:
        raise TableError(f"{path}: unreadable table data ({exc})") from None


def _tables_of(path: Path, npz: Any, specs: HybridSpecs) -> dict[str, dict[Mode, Table]]:
    """The Table objects of an opened file (search trees attached when the file has them)."""
    try:
        out: dict[str, dict[Mode, Table]] = {s: {} for s in SUBSYSTEMS}
        for ts in table_specs(specs.model, specs.config):
            key = ts.key.replace("/", "_")
            if f"{key}/ptr" not in npz:
                continue
            arr: dict[str, Any] = {f: _unpack(f, npz[f"{key}/{f}"]) for f in _FIELDS}
            trees = None
            if f"{key}/tree_roots" in npz:
                trees = SearchTrees(**{f: npz[f"{key}/tree_{f}"] for f in _TREE_FIELDS})
                if trees.leaf_ids.size and (
                    trees.leaf_ids.max() >= arr["part"].size or trees.leaf_ids.min() < 0
                ):
                    raise ValueError(f"{ts.key}: search tree lists regions outside the table")
            spec = getattr(specs, ts.subsystem)
            out[ts.subsystem][ts.mode] = Table(
                spec=ts,
                layout=table_key_layout(spec),
                u_max=spec.u_max,
                R_p=float(spec.modes[ts.mode].R),
                trees=trees,
                **arr,
            )
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise TableError(f"{path}: unreadable table data ({exc})") from None
    return out


def load_tables(path: str | Path, specs: HybridSpecs) -> dict[str, dict[Mode, Table]]:
    """Tables of ``path`` for ``specs``; TableError (one line: file and mismatch) if unusable."""
    path = Path(path)
    header, data = _checked(path)
    N = specs.lon.N
    want = json.loads(json.dumps(_problem(specs.model, specs.config, N), default=float))
    got = header.get("problem", {})
    for part in ("model", "config"):
        for k, v in want[part].items():
            if got.get(part, {}).get(k) != v:
                raise TableError(
                    f"{path}: built for {part}.{k} = {got.get(part, {}).get(k)!r}, this controller has {v!r}"
                )
    if got.get("N") != N:
        raise TableError(f"{path}: built for horizon N = {got.get('N')}, this controller has N = {N}")
    if header.get("fingerprint") != _cached_fingerprint(specs, N):
        raise TableError(f"{path}: problem fingerprint differs (mpc.py's QPs or references changed): rebuild")
    return _mapped_tables(path, header, data, specs)


def _mapped_tables(
    path: Path, header: dict[str, Any], data: bytes, specs: HybridSpecs
) -> dict[str, dict[Mode, Table]]:
    """The tables of a checked file with their kernels packed, from an uncompressed memory-mapped copy
    in controllers.cache (keyed by the file's sha256 and the loading and packing code): a warm start maps
    it instead of decompressing the file and packing six kernels (~1 s of CPU)."""
    from controllers.cache import digest, mapped_arrays
    from controllers.hybrid import explicit, lookup_kernel, search_tree

    def compute() -> dict[str, np.ndarray]:
        npz = _open(path, data)
        arrays = {k: npz[k] for k in npz.files}
        fresh = _tables_of(path, npz, specs)
        _attach_filters(path, sha, fresh)
        for sub, by_mode in fresh.items():
            for mode, tab in by_mode.items():
                for k, a in _kernel_buffers(tab.kernel()).items():
                    arrays[f"kernel_{sub}_{mode.name}/{k}"] = a
        return arrays

    sha = str(header.get("sha256", ""))
    fp = filters_path(path)
    filt = hashlib.sha256(fp.read_bytes()).hexdigest() if fp.is_file() else "none"  # the kernels use them
    sources = [Path(m.__file__).read_bytes() for m in (explicit, lookup_kernel, search_tree) if m.__file__]
    key = digest([sha, filt, *sources], __file__)
    arrays = mapped_arrays("explicit_tables", key, compute)
    tables = _tables_of(path, arrays, specs)
    _attach_filters(path, sha, tables)
    for sub, by_mode in tables.items():
        for mode, tab in by_mode.items():
            pre = f"kernel_{sub}_{mode.name}/"
            tab._kernel = _kernel_of({k.removeprefix(pre): a for k, a in arrays.items() if k.startswith(pre)})
    return tables


def _kernel_buffers(k: KernelTable) -> dict[str, np.ndarray]:
    """The arrays that :func:`_kernel_of` rebuilds ``k`` from (F, I, the scratch size, view shapes)."""
    out = {"F": k.F, "I": k.I, "hits": np.array([k.hits.size]), "scalars": np.array([k.u_max, k.R_p])}
    out["Zv"], out["screen_row"] = k.Zv, k.screen_row
    for name in _K_FIELDS + _K_IFIELDS:
        out[f"shape_{name}"] = np.array(getattr(k, name).shape, dtype=np.int64)
    return out


def _kernel_of(b: dict[str, np.ndarray]) -> KernelTable:
    """The KernelTable of :func:`_kernel_buffers`'s arrays (F and I used in place, e.g. memory-mapped);
    each array is a view at its offset in F or I (lookup_kernel.pack's layout: offsets in I's header)."""
    F, I = b["F"], b["I"]
    nf = len(_K_FIELDS)
    views: dict[str, np.ndarray] = {}
    for names, offsets, buf in (
        (_K_FIELDS, I[_K_NDIMS : _K_NDIMS + nf], F),
        (_K_IFIELDS, I[_K_NDIMS + nf : _K_NDIMS + nf + len(_K_IFIELDS)], I),
    ):
        for name, o in zip(names, offsets, strict=True):
            shape = tuple(int(n) for n in b[f"shape_{name}"])
            views[name] = buf[int(o) : int(o) + int(np.prod(shape))].reshape(shape)
    return KernelTable(
        F=F,
        I=I,
        Zv=b["Zv"],
        screen_row=b["screen_row"],
        hits=np.zeros(int(b["hits"][0]), dtype=np.int64),
        u_max=float(b["scalars"][0]),
        R_p=float(b["scalars"][1]),
        **views,
    )


# --------------------------------------------------------------------------------------------------
# interval filters (search_tree.LeafFilters): a file beside the table, keyed by the table's sha256

_FILTER_FIELDS = ("leaf_dir", "lo", "hi", "part_dir", "part_lo", "part_hi")


def filters_path(path: str | Path) -> Path:
    """x.npz.zst -> x.filters.npz (the search trees' interval filters of that table file)."""
    p = Path(path)
    return p.with_name(p.name.removesuffix(".zst").removesuffix(".npz") + ".filters.npz")


def _attach_filters(path: Path, sha256: str, tables: dict[str, dict[Mode, Table]]) -> None:
    """Give each table its filters when the filter file is there and was made for this table file
    (else the lookup tests every leaf entry: the same answers, slower)."""
    fp = filters_path(path)
    try:
        with np.load(fp, allow_pickle=False) as z:
            if str(z["table_sha256"]) != sha256:
                return
            got = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError):
        return
    for by_mode in tables.values():
        for t in by_mode.values():
            name = t.spec.key.replace("/", "_")
            if t.trees is None or f"{name}/lo" not in got:
                continue
            flt = LeafFilters(**{f: got[f"{name}/{f}"] for f in _FILTER_FIELDS})
            if (
                flt.lo.shape[0] == t.trees.leaf_ids.size
                and flt.leaf_dir.shape[0] == t.trees.leaf_ptr.size - 1
            ):
                t.filters = flt
                t._kernel = None


def write_filters(path: str | Path, workers: int = 2) -> dict[str, Any]:
    """Compute the interval filters of the table file ``path`` and write them beside it."""
    path = Path(path)
    header, npz = _read(path)
    model = VehicleModel.from_mapping({k: v for k, v in header["problem"]["model"].items() if v is not None})
    specs = build_specs(model, MPCConfig(**header["problem"]["config"]), int(header["problem"]["N"]))
    arrays: dict[str, np.ndarray] = {"table_sha256": np.array(header["sha256"])}
    stats: dict[str, Any] = {}
    with _progress(6, "interval filters") as advance:
        for by_mode in _tables_of(path, npz, specs).values():
            for t in by_mode.values():
                t1 = time.process_time()
                tr = t.index(workers)
                flt = build_leaf_filters(tr, t.Hc, t.Kc, t.ptr, t.part, INSIDE_TOL, workers)
                name = t.spec.key.replace("/", "_")
                for f in _FILTER_FIELDS:
                    arrays[f"{name}/{f}"] = np.asarray(getattr(flt, f))
                stats[t.spec.key] = {"cpu_seconds_main": time.process_time() - t1}
                log.info(
                    "%s: interval filters in %.1f s CPU (main process)",
                    t.spec.key,
                    stats[t.spec.key]["cpu_seconds_main"],
                )
                advance()
    np.savez_compressed(filters_path(path), **arrays)  # type: ignore[arg-type]
    return {"out": str(filters_path(path)), "tables": stats}


def build_main(argv: list[str] | None = None) -> int:
    """``hil-controller build``: build the explicit tables into a file (default: the shipped one)."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="hil-controller build", description=build_main.__doc__)
    p.add_argument("--out", help="table file (.npz; header .json alongside); default controllers/data/...")
    p.add_argument("--model", help="VehicleModel overrides (YAML)")
    p.add_argument("--horizon", type=int, help="horizon N (default: the model's)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--n-check", type=int, default=BuildOptions.n_check, help="hole-check samples per round")
    p.add_argument("--max-regions", type=int, default=BuildOptions.max_regions, help="per sequence")
    p.add_argument("--max-seconds", type=float, default=BuildOptions.max_seconds, help="per sequence")
    p.add_argument("--subsystems", default=",".join(SUBSYSTEMS))
    p.add_argument(
        "--index-only", action="store_true", help="only recompute the search trees of the existing --out file"
    )
    p.add_argument(
        "--filters-only",
        action="store_true",
        help="only compute the interval filters of the existing --out file",
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", stream=sys.stderr)
    cmd = "hil-controller build " + " ".join(argv if argv is not None else sys.argv[2:])
    if args.index_only or args.filters_only:
        target = Path(args.out) if args.out else default_table_path(VehicleModel().N)
        try:
            if args.filters_only:
                index, filt = None, write_filters(target, args.workers)
            else:
                header = index_tables(target, args.workers, cmd.strip())
                index, filt = header["index"], header["filters"]
        except TableError as exc:
            sys.stderr.write(f"hil-controller build: {exc}\n")
            return 2
        sys.stdout.write(
            json.dumps({"out": str(target), "index": index, "filters": filt}, default=float) + "\n"
        )
        return 0
    model = VehicleModel.from_yaml(args.model) if args.model else VehicleModel()
    if args.horizon:
        model = VehicleModel.from_mapping({"N": args.horizon}, model)
    out = Path(args.out) if args.out else default_table_path(model.N)
    header = build_tables(
        out,
        model,
        None,
        model.N,
        BuildOptions(n_check=args.n_check, max_regions=args.max_regions, max_seconds=args.max_seconds),
        workers=args.workers,
        command=cmd.strip(),
        subsystems=tuple(args.subsystems.split(",")),
    )
    summary = {k: sum(v["regions"]) for k, v in header["tables"].items()}
    # a partition its budget cut off is said so, with what would finish it (the controller then solves
    # that one sequence online where it has no region: n_partial_online)
    incomplete = [
        f"{k} {seq}: {st.get('regions', 0):.0f} regions, {st.get('holes_last_round', 0):.0f} uncovered of "
        f"{args.n_check} samples in the last round after {st.get('cpu_seconds', 0):.0f} s CPU "
        f"(--max-seconds {args.max_seconds:g}; a larger --max-seconds finishes it)"
        for k, v in header["tables"].items()
        for seq, st in zip(v["sequences"], v["stats"], strict=True)
        if st.get("complete", 1.0) < 0.5
    ]
    for line in incomplete:
        log.warning("incomplete partition: %s", line)
    sys.stdout.write(
        json.dumps(
            {
                "out": str(out),
                "seconds": header["build"]["seconds"],
                "bytes": header["build"]["file_bytes"],
                "regions": summary,
                "incomplete": incomplete,
            }
        )
        + "\n"
    )
    return 0
