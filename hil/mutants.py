"""Scenario mutants: hostile variations of the shipped scenarios, to show that loading one never gives a
traceback or a hang and that running one never gives a false PASS (``hil bench mutants``).

A mutant is a shipped scenario's YAML tree with one to three edits: a leaf replaced by a hostile value
(NaN, infinities, huge or negative numbers, the wrong type, a string outside the font, a path, control
characters, a deep list), a key deleted, or a misspelt key added. Mutants are drawn from a seeded
``random.Random``, so a figure can be reproduced from its seed.
"""

from __future__ import annotations

import copy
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
    load_wall_s: float = 0.0
    examples: list[str] = field(default_factory=list)  # first tracebacks / hangs / false passes

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _false_pass(sc: Scenario, res: Any) -> bool:
    if not res.verdict.passed:
        return False
    bad = [c for c in res.verdict.checks if not c.evaluated or not math.isfinite(c.measured)]
    return bool(bad) or res.sim_time_s + 1e-6 < sc.duration_s


def bench_mutants(
    paths: list[Path],
    n: int,
    seed: int = 0,
    run: int = 0,
    run_s: float = 1.0,
    out: Path | None = None,
    load_timeout_s: float = 5.0,
) -> dict[str, Any]:
    """Load ``n`` mutants of every scenario in ``paths``; run the first ``run`` that load, each cut to
    ``run_s`` of sim time, recordings in ``out``. Figures per scenario and in total (JSON-ready)."""
    per: dict[str, MutantStats] = {}
    runnable: list[Scenario] = []
    # CPU time (ITIMER_PROF), not wall time: on a loaded machine a starved process is not a hang
    old = signal.signal(signal.SIGPROF, _alarm)
    try:
        for k, p in enumerate(paths):
            base = yaml.safe_load(Path(p).read_text())
            st = per.setdefault(Path(p).stem, MutantStats())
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
                if len(runnable) < run:
                    runnable.append(sc)
            st.load_wall_s = time.monotonic() - t0
    finally:
        signal.signal(signal.SIGPROF, old)
    total = MutantStats()
    if runnable:
        _run_mutants(runnable, run_s, out or Path("runs/mutants"), total)
    for st in per.values():
        for name, value in asdict(st).items():
            if name == "examples":
                total.examples.extend(value[: max(0, 10 - len(total.examples))])
            elif name not in ("runs", "run_passed", "run_failed", "run_errors", "false_passes"):
                setattr(total, name, getattr(total, name) + value)
    return {
        "n_per_scenario": n,
        "seed": seed,
        "run_s": run_s,
        "total": total.as_dict(),
        "per_scenario": {k: v.as_dict() for k, v in per.items()},
    }


def _run_mutants(scenarios: list[Scenario], run_s: float, out: Path, st: MutantStats) -> None:
    from hil.runner import run

    for sc in scenarios:
        short = sc.model_copy(
            update={
                "duration_s": min(sc.duration_s, run_s),
                "gcs": sc.gcs.model_copy(update={"port": 0, "wait_s": 0.0}),
            }
        )
        st.runs += 1
        try:
            res = run(short, out)
        except ScenarioError:
            st.refused += 1  # e.g. a CAN interface that cannot open here: exit 2 with one line
            continue
        except Exception as exc:  # noqa: BLE001
            st.run_errors += 1
            _example(st, f"run {sc.name}: {type(exc).__name__}: {exc}")
            continue
        if res.verdict.passed:
            st.run_passed += 1
        else:
            st.run_failed += 1
        if _false_pass(short, res):
            st.false_passes += 1
            _example(st, f"false PASS {sc.name}: {res.verdict.reason}")


def _example(st: MutantStats, text: str) -> None:
    if len(st.examples) < 10:
        st.examples.append(text[:300])


def _brief(data: Any) -> str:
    return repr(data)[:200]
