"""Scenario mutants: hostile variations of the shipped scenarios, to show that loading one never gives a
traceback or a hang and that running one never gives a false PASS (``hil bench mutants``).

A mutant is a shipped scenario's YAML tree with one to three edits: a leaf replaced by a hostile value
(NaN, infinities, huge or negative numbers, the wrong type, a string outside the font, a path, control
characters, a deep list), a key deleted, or a misspelt key added. Mutants are drawn from a seeded
``random.Random``, so a figure can be reproduced from its seed.

Loaded mutants are run as real runs (:func:`hil.runner.run` with the built-in controller) on the warm
worker pool (:mod:`hil.workers`), each with a CPU-time bound (``RLIMIT_CPU`` of its worker): a run over
it is interrupted (its recording finished, verdict "interrupted by SIGXCPU") and counted as a hang. The ground station gets a free port and neither waits for a GCS nor paces the
run (``gcs.wait_s`` 0, ``gcs.max_rtf`` off: both only spend wall time and change no outcome).
"""

from __future__ import annotations

import copy
import json
import math
import random
import signal
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from hil.scenario import Scenario, ScenarioError, parse_scenario

__all__ = ["HOSTILE", "MutantStats", "bench_mutants", "leaf_paths", "mutants", "set_at"]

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
    run_cpu_s: list[float] = field(default_factory=list)  # CPU seconds of each run (harness + controller)
    load_wall_s: float = 0.0
    examples: list[str] = field(default_factory=list)  # first tracebacks / hangs / false passes

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _false_pass(duration_s: float, entry: Any) -> bool:
    """A PASS with a check not evaluated, a non-finite measurement, or a run cut short."""
    if not entry.passed:
        return False
    bad = [
        c for c in entry.checks if not c.get("evaluated", False) or not _finite(c.get("measured", math.nan))
    ]
    return bool(bad) or entry.sim_time_s + 1e-6 < duration_s


def _finite(v: Any) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _interleave(groups: list[list[Scenario]]) -> list[Scenario]:
    """One of each group in turn (a sample drawn from every scenario, not only the first)."""
    out: list[Scenario] = []
    for i in range(max((len(g) for g in groups), default=0)):
        out.extend(g[i] for g in groups if i < len(g))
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
) -> dict[str, Any]:
    """Load ``n`` mutants of every scenario in ``paths``; run ``run`` of those that load (-1: all, drawn
    in turn from every scenario), each for its whole duration or cut to ``run_s`` sim seconds, on
    ``jobs`` warm workers with ``run_cpu_s`` CPU seconds each at most; recordings in ``out``. Figures
    per scenario and in total (JSON-ready), with the CPU time of each run; each run's outcome is also
    appended to ``out/runs.jsonl`` as it ends."""
    per: dict[str, MutantStats] = {}
    loaded: list[list[Scenario]] = []
    # CPU time (ITIMER_PROF), not wall time: on a loaded machine a starved process is not a hang
    old = signal.signal(signal.SIGPROF, _alarm)
    try:
        for k, p in enumerate(paths):
            base = yaml.safe_load(Path(p).read_text())
            st = per.setdefault(Path(p).stem, MutantStats())
            group: list[Scenario] = []
            loaded.append(group)
            t0 = time.monotonic()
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
                    group.append(sc)
            st.load_wall_s = time.monotonic() - t0
    finally:
        signal.signal(signal.SIGPROF, old)
    total = MutantStats()
    runnable = _interleave(loaded)
    if run >= 0:
        runnable = runnable[:run]
    if runnable:
        _run_mutants(runnable, run_s, out or Path("runs/mutants"), total, jobs, run_cpu_s)
    runs = ("runs", "run_passed", "run_failed", "run_errors", "false_passes", "run_refused", "run_hangs")
    for st in per.values():
        for name, value in asdict(st).items():
            if name == "examples":
                total.examples.extend(value[: max(0, 10 - len(total.examples))])
            elif name not in (*runs, "run_cpu_s"):
                setattr(total, name, getattr(total, name) + value)
    result: dict[str, Any] = {
        "n_per_scenario": n,
        "seed": seed,
        "run_s": run_s,
        "run_cpu_bound_s": run_cpu_s,
        "jobs": jobs,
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


def _run_mutants(
    scenarios: list[Scenario], run_s: float | None, out: Path, st: MutantStats, jobs: int, cpu_s: float
) -> None:
    from hil.workers import Job, WorkerPool

    todo: list[Job] = []
    for sc in scenarios:
        update: dict[str, Any] = {
            "gcs": sc.gcs.model_copy(update={"port": 0, "wait_s": 0.0, "max_rtf": None})
        }
        if run_s is not None:
            update["duration_s"] = min(sc.duration_s, run_s)
        todo.append(Job(sc.model_copy(update=update), out, cpu_limit_s=cpu_s))
    out.mkdir(parents=True, exist_ok=True)
    with WorkerPool(jobs) as pool, open(out / "runs.jsonl", "a") as progress:
        for i, entry in pool.imap_unordered(todo):
            sc = todo[i].scenario
            # one line per run as it ends, so a long bench can be followed (and its CPU cost planned)
            progress.write(json.dumps({"i": i, **asdict(entry)}) + "\n")
            progress.flush()
            st.runs += 1
            st.run_cpu_s.append(round(entry.cpu_s, 3))
            if entry.exit_code == 2:
                st.run_refused += 1
                if "\n" in entry.reason:
                    st.multi_line_errors += 1
            elif (
                entry.reason.startswith("interrupted by SIGXCPU") or "RunInterrupted: SIGXCPU" in entry.reason
            ):
                st.run_hangs += 1
                _example(st, f"run over {cpu_s:g} s CPU: {sc.name}")
            elif entry.reason.startswith(("run error:", "worker died")):
                st.run_errors += 1
                _example(st, f"run {sc.name}: {entry.reason}")
            elif entry.passed:
                st.run_passed += 1
            else:
                st.run_failed += 1
            if _false_pass(sc.duration_s, entry):
                st.false_passes += 1
                _example(st, f"false PASS {sc.name}: {entry.reason}")


def _example(st: MutantStats, text: str) -> None:
    if len(st.examples) < 10:
        st.examples.append(text[:300])


def _brief(data: Any) -> str:
    return repr(data)[:200]
