"""Scenario mutants: hostile variations of the shipped scenarios, to show that loading one never gives a
traceback or a hang and that running one never gives a false PASS (``hil bench mutants``).

A mutant is a shipped scenario's YAML tree with one to three edits: a leaf replaced by a hostile value
(NaN, infinities, huge or negative numbers, the wrong type, a string outside the font, a path, control
characters, a deep list), a key deleted, or a misspelt key added. Mutants are drawn from a seeded
``random.Random``, so a figure can be reproduced from its seed.

Loaded mutants are run as real runs (:func:`hil.runner.run` with the built-in controller) on the warm
worker pool (:mod:`hil.workers`), each with a CPU-time bound (``RLIMIT_CPU`` of its worker): a run over
it is interrupted (its recording finished, verdict "interrupted by SIGXCPU") and counted as a hang. The
ground station gets a free port and neither waits for a GCS nor paces the run (``gcs.wait_s`` 0,
``gcs.max_rtf`` off: both only spend wall time and change no outcome).

The runs are resumable: each has a key (:func:`hil.campaign.store.run_key` of the mutant as run, its seed
and the code version) and its outcome is appended to ``OUT/runs.jsonl`` as it ends. A bench reads that
file first (a line torn by a kill is cut off), skips the runs already there with the same key and runs the
rest in a fixed order, at most ``max_runs`` of them, so sessions run disjoint slices of one plan. Its
run totals cover every planned run in the file; a run in flight when the bench was killed is run again.
"""

from __future__ import annotations

import copy
import fcntl
import json
import math
import random
import shutil
import signal
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from hil.campaign.store import code_version, run_key
from hil.errors import InputError
from hil.scenario import Scenario, ScenarioError, parse_scenario

__all__ = [
    "HOSTILE",
    "MutantStats",
    "PlannedMutant",
    "bench_mutants",
    "leaf_paths",
    "mutants",
    "read_runs",
    "set_at",
]

#: values a mutant puts in place of a leaf
HOSTILE: tuple[Any, ...] = (
    math.nan,
    math.inf,
    -math.inf,
    1e300,
    -1e300,
    1e7,
    -1.0,
    0,
    0.0,
    2**64,
    -(2**63),
    1e-300,
    True,
    None,
    "",
    "名前",
    "../..",
    "a\x00b",
    "n" * 300,
    [],
    {},
    [[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]],
    {"misson": 1},
)

Path_ = tuple[str | int, ...]


def leaf_paths(node: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every path to a value in a YAML tree (mappings and lists included, the root excluded)."""
    out: list[Path_] = []
    items: Any = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out.extend(leaf_paths(v, (*prefix, k)))
    return out


def set_at(tree: Any, path: Path_, value: Any, delete: bool = False) -> None:
    """Put ``value`` at ``path`` in ``tree`` (in place), or delete that entry."""
    node = tree
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value


def _mutate(data: dict[str, Any], rng: random.Random) -> dict[str, Any]:
    out = copy.deepcopy(data)
    for _ in range(rng.randint(1, 3)):
        paths = leaf_paths(out)
        if not paths:
            break
        path = rng.choice(paths)
        op = rng.random()
        if op < 0.75:
            set_at(out, path, copy.deepcopy(rng.choice(HOSTILE)))
        elif op < 0.9:
            set_at(out, path, None, delete=True)
        else:
            parent: Any = out
            for k in path[:-1]:
                parent = parent[k]
            if isinstance(parent, dict):
                key = str(path[-1])
                parent[key[:-1] + "x" if key else "x"] = 1  # a misspelt sibling key
    return out


def mutants(base: dict[str, Any], n: int, seed: int) -> Iterator[dict[str, Any]]:
    """``n`` mutants of the scenario tree ``base``, drawn from ``seed``."""
    rng = random.Random(seed)
    for _ in range(n):
        yield _mutate(base, rng)


class _Hang(Exception):
    pass


def _alarm(_signum: int, _frame: Any) -> None:
    raise _Hang


@dataclass
class MutantStats:
    """Outcomes of one bench: loads (exit 2 with one line, or a model), tracebacks, hangs, runs."""

    mutants: int = 0
    refused: int = 0  # ScenarioError: exit 2 with one line
    loaded: int = 0
    tracebacks: int = 0
    hangs: int = 0  # a load that took more CPU time than the bound
    multi_line_errors: int = 0
    runs: int = 0
    run_passed: int = 0
    run_failed: int = 0
    run_errors: int = 0  # an exception out of the runner (a traceback in ``hil run``)
    false_passes: int = 0  # PASS with a check not evaluated, a non-finite measurement, or cut short
    run_refused: int = 0  # runs that ended exit 2 with one line (e.g. a CAN interface that is not here)
    run_hangs: int = 0  # runs over their CPU-time bound (interrupted by SIGXCPU)
    run_exit_codes: dict[str, int] = field(default_factory=dict)  # runs by exit code ("0", "1", "2")
    run_cpu_s: list[float] = field(default_factory=list)  # CPU seconds of each run (harness + controller)
    load_wall_s: float = 0.0
    load_cpu_s: float = 0.0  # CPU seconds of the loads (this process)
    examples: list[str] = field(default_factory=list)  # first tracebacks / hangs / false passes

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


#: the MutantStats fields a scenario's loads add to the total (the run figures come from runs.jsonl)
_LOAD_FIGURES = (
    "mutants",
    "refused",
    "loaded",
    "tracebacks",
    "hangs",
    "multi_line_errors",
    "load_wall_s",
    "load_cpu_s",
)


@dataclass(frozen=True)
class PlannedMutant:
    """One real run of the bench: its place in the run order, its key, and the scenario as run."""

    index: int
    key: str
    scenario: Scenario  # the mutant as loaded, with a free GCS port, no pacing, its duration cut


def _false_pass(duration_s: float, line: dict[str, Any]) -> bool:
    """A PASS with a check not evaluated, a non-finite measurement, or a run cut short (sim s)."""
    if not line.get("passed"):
        return False
    bad = [
        c
        for c in line.get("checks", [])
        if not c.get("evaluated", False) or not _finite(c.get("measured", math.nan))
    ]
    return bool(bad) or float(line.get("sim_time_s", 0.0)) + 1e-6 < duration_s


def _finite(v: Any) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _interleave(groups: list[list[Any]]) -> list[Any]:
    """One of each group in turn (a sample drawn from every scenario, not only the first)."""
    out: list[Any] = []
    for i in range(max((len(g) for g in groups), default=0)):
        out.extend(g[i] for g in groups if i < len(g))
    return out


def _plan(
    loaded: list[tuple[str, dict[str, Any], Scenario]], run_s: float | None, cpu_s: float
) -> list[PlannedMutant]:
    """The runs in bench order, one per distinct key (two mutants drawn alike are one run).

    The key hashes what decides the run: the scenario file's name, the mutant's tree, the settings the
    bench overrides (GCS port, wait, pacing; the duration in sim s), the CPU bound (s), the seed and the
    code version."""
    out: list[PlannedMutant] = []
    seen: set[str] = set()
    for name, data, sc in loaded:
        gcs = {"port": 0, "wait_s": 0.0, "max_rtf": None}
        duration_s = float(sc.duration_s if run_s is None else min(sc.duration_s, run_s))
        resolved = {
            "file": name,
            "mutant": data,
            "gcs": gcs,
            "duration_s": duration_s,
            "cpu_limit_s": float(cpu_s),
        }
        key = run_key(resolved, sc.seed)
        if key in seen:
            continue
        seen.add(key)
        update: dict[str, Any] = {"gcs": sc.gcs.model_copy(update=gcs), "duration_s": duration_s}
        out.append(PlannedMutant(len(out), key, sc.model_copy(update=update)))
    return out


def read_runs(f: Any) -> list[dict[str, Any]]:
    """The lines of an open ``runs.jsonl`` (binary, read and append); a last line without its newline
    (the bench was killed while writing it) is cut off the file, so the next line starts clean."""
    f.seek(0)
    raw = f.read()
    if raw and not raw.endswith(b"\n"):
        f.truncate(raw.rfind(b"\n") + 1)
        raw = raw[: raw.rfind(b"\n") + 1]
    out = []
    for text in raw.splitlines():
        try:
            line = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue  # cannot happen with the bench's own writes; a hand-edited line is skipped
        if isinstance(line, dict):
            out.append(line)
    return out


def bench_mutants(
    paths: list[Path],
    n: int,
    seed: int = 0,
    run: int = 0,
    run_s: float | None = None,
    out: Path | None = None,
    load_timeout_s: float = 5.0,
    jobs: int = 1,
    run_cpu_s: float = 600.0,
    max_runs: int | None = None,
    keep: str = "failures",
) -> dict[str, Any]:
    """Load ``n`` mutants of every scenario in ``paths``; run ``run`` of those that load (-1: all, drawn
    in turn from every scenario), each for its whole duration or cut to ``run_s`` sim seconds, on
    ``jobs`` warm workers with ``run_cpu_s`` CPU seconds each at most; recordings in
    ``out/recordings/KEY`` (``keep``: all, failures (all but clean PASSes), none).

    Runs already in ``out/runs.jsonl`` with the same key are not run again; of the rest, the first
    ``max_runs`` (None: all) in the bench's order are run, each appended to the file as it ends. Figures
    per scenario (loads) and in total (loads, and the runs of every planned run in the file), JSON-ready,
    with the CPU time of each run, and ``planned``, ``resumed`` (found in the file), ``ran`` (now) and
    ``remaining``."""
    per: dict[str, MutantStats] = {}
    loaded: list[list[tuple[str, dict[str, Any], Scenario]]] = []
    # CPU time (ITIMER_PROF), not wall time: on a loaded machine a starved process is not a hang
    old = signal.signal(signal.SIGPROF, _alarm)
    try:
        for k, p in enumerate(paths):
            base = yaml.safe_load(Path(p).read_text())
            st = per.setdefault(Path(p).stem, MutantStats())
            group: list[tuple[str, dict[str, Any], Scenario]] = []
            loaded.append(group)
            t0, c0 = time.monotonic(), time.process_time()
            for data in mutants(base, n, seed * 1000 + k):
                st.mutants += 1
                signal.setitimer(signal.ITIMER_PROF, load_timeout_s)
                try:
                    sc = parse_scenario(data, str(p))
                except ScenarioError as exc:
                    st.refused += 1
                    if "\n" in str(exc):
                        st.multi_line_errors += 1
                    continue
                except _Hang:
                    st.hangs += 1
                    _example(st, f"hang > {load_timeout_s:g} s: {_brief(data)}")
                    continue
                except Exception as exc:  # noqa: BLE001 - counting what escapes is the point of the bench
                    st.tracebacks += 1
                    _example(st, f"{type(exc).__name__}: {exc}: {_brief(data)}")
                    continue
                finally:
                    signal.setitimer(signal.ITIMER_PROF, 0)
                st.loaded += 1
                if run:
                    group.append((Path(p).name, data, sc))
            st.load_wall_s = time.monotonic() - t0
            st.load_cpu_s = time.process_time() - c0
    finally:
        signal.signal(signal.SIGPROF, old)
    total = MutantStats()
    runnable = _interleave(loaded)
    if run >= 0:
        runnable = runnable[:run]
    planned = _plan(runnable, run_s, run_cpu_s)
    resumed = ran = other = 0
    if planned:
        resumed, ran, other = _run_mutants(
            planned, out or Path("runs/mutants"), total, jobs, run_cpu_s, max_runs, keep
        )
    for st in per.values():
        for name, value in asdict(st).items():
            if name == "examples":
                total.examples.extend(value[: max(0, 10 - len(total.examples))])
            elif name in _LOAD_FIGURES:
                setattr(total, name, getattr(total, name) + value)
    result: dict[str, Any] = {
        "n_per_scenario": n,
        "seed": seed,
        "run_s": run_s,
        "run_cpu_bound_s": run_cpu_s,
        "jobs": jobs,
        "code_version": code_version(),
        "planned": len(planned),
        "duplicates": len(runnable) - len(planned),  # mutants drawn alike: one run for them all
        "resumed": resumed,
        "ran": ran,
        "remaining": len(planned) - total.runs,
        "other_lines": other,  # lines of runs.jsonl not in this plan (another code version or bench)
        "total": total.as_dict(),
        "per_scenario": {k: v.as_dict() for k, v in per.items()},
    }
    cpu = sorted(total.run_cpu_s)
    if cpu:
        result["run_cpu"] = {
            "runs": len(cpu),
            "total_s": sum(cpu),
            "mean_s": sum(cpu) / len(cpu),
            "median_s": cpu[len(cpu) // 2],
            "p90_s": cpu[min(len(cpu) - 1, int(0.9 * len(cpu)))],
            "max_s": cpu[-1],
        }
    return result


def _in_flight(line: dict[str, Any]) -> bool:
    """A run ended by the bench's own stop (SIGINT/SIGTERM), not by its input: run again next time."""
    reason = str(line.get("reason", ""))
    return reason.startswith("interrupted") and "SIGXCPU" not in reason


def _run_mutants(
    planned: list[PlannedMutant],
    out: Path,
    st: MutantStats,
    jobs: int,
    cpu_s: float,
    max_runs: int | None,
    keep: str,
) -> tuple[int, int, int]:
    """Run what ``out/runs.jsonl`` lacks (at most ``max_runs``), count every planned run in the file in
    ``st``; return (resumed, ran, other lines)."""
    from hil.workers import Job, WorkerPool

    out.mkdir(parents=True, exist_ok=True)
    path = out / "runs.jsonl"
    by_key = {p.key: p for p in planned}
    done: dict[str, dict[str, Any]] = {}
    ran = other = 0
    with open(path, "a+b") as progress:
        try:
            fcntl.flock(progress, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(f"{path}: another hil bench mutants is writing it") from None
        for line in read_runs(progress):
            key = line.get("key")
            if key in by_key and key not in done and line.get("code_version") == code_version():
                done[str(key)] = line
            else:
                other += 1
        resumed = len(done)
        todo = [p for p in planned if p.key not in done]
        if max_runs is not None:
            todo = todo[: max(0, max_runs)]
        jobs_ = []
        for p in todo:
            rec = out / "recordings" / p.key
            shutil.rmtree(rec, ignore_errors=True)  # what a killed attempt of this run left
            jobs_.append(Job(p.scenario, rec, cpu_limit_s=cpu_s))
        if jobs_:
            with WorkerPool(jobs) as pool:
                for i, entry in pool.imap_unordered(jobs_):
                    p = todo[i]
                    line = {
                        "key": p.key,
                        "code_version": code_version(),
                        "index": p.index,
                        "duration_s": p.scenario.duration_s,
                        **asdict(entry),
                    }
                    if _in_flight(line):
                        continue
                    clean = bool(entry.passed) and not _false_pass(p.scenario.duration_s, line)
                    if keep == "none" or (keep == "failures" and clean):
                        shutil.rmtree(out / "recordings" / p.key, ignore_errors=True)
                        line["recording"] = ""
                    # one line per run as it ends: a killed bench loses only the runs in flight
                    progress.write((json.dumps(line) + "\n").encode())
                    progress.flush()
                    done[p.key] = line
                    ran += 1
    for p in planned:  # the totals in plan order, from the lines (the same whether run now or before)
        if p.key in done:
            _count(st, p, done[p.key], cpu_s)
    return resumed, ran, other


def _count(st: MutantStats, p: PlannedMutant, line: dict[str, Any], cpu_s: float) -> None:
    """Add one run's outcome (a line of runs.jsonl) to ``st``."""
    name = p.scenario.name
    reason = str(line.get("reason", ""))
    code = int(line.get("exit_code", 1))
    st.runs += 1
    st.run_exit_codes[str(code)] = st.run_exit_codes.get(str(code), 0) + 1
    st.run_cpu_s.append(round(float(line.get("cpu_s", 0.0)), 3))
    if code == 2:
        st.run_refused += 1
        if "\n" in reason:
            st.multi_line_errors += 1
    elif reason.startswith("interrupted by SIGXCPU") or "RunInterrupted: SIGXCPU" in reason:
        st.run_hangs += 1
        _example(st, f"run over {cpu_s:g} s CPU: {name}")
    elif reason.startswith(("run error:", "worker died")):
        st.run_errors += 1
        _example(st, f"run {name}: {reason}")
    elif line.get("passed"):
        st.run_passed += 1
    else:
        st.run_failed += 1
    if _false_pass(p.scenario.duration_s, line):
        st.false_passes += 1
        _example(st, f"false PASS {name}: {reason}")


def _example(st: MutantStats, text: str) -> None:
    if len(st.examples) < 10:
        st.examples.append(text[:300])


def _brief(data: Any) -> str:
    return repr(data)[:200]
