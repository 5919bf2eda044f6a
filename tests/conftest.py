"""Shared fixtures: scenario files written to tmp_path, and a helper to run ``hil`` as users do.

Every test is marked ``unit`` or ``scenario`` (pyproject's markers): ``scenario`` when it, or a fixture
it uses, runs a real scenario (the ``hil run`` CLI, the Runner, the fault helpers, the session's shared
recordings, a controller process); ``unit`` otherwise. ``python -m pytest -m unit`` is the quick check.
A test can carry either mark itself.
"""

from __future__ import annotations

import inspect
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]

# Where the environment says PYTHONDONTWRITEBYTECODE (this machine's does), every `hil` and controller
# process a test starts would compile the project's sources again, and each pytest worker its rewritten
# test modules: the tests write bytecode whatever the environment says.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
SCENARIOS = REPO / "scenarios"


def write_scenario(path: Path, base: str = "hover.yaml", **overrides: object) -> Path:
    """A copy of ``scenarios/<base>`` with top-level keys overridden, written to ``path``."""
    data = yaml.safe_load((SCENARIOS / base).read_text())
    data.update(overrides)
    path.write_text(yaml.safe_dump(data))
    return path


def hil(*args: str, timeout: float = 120, **kw: object) -> subprocess.CompletedProcess[str]:
    """Run the ``hil`` CLI in a subprocess, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "hil.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env={**os.environ, "COLUMNS": "200"},
        **kw,  # type: ignore[arg-type]
    )


#: A 1 s hover as scenario data (the shortest closed loop that still has checks), for campaigns and pools.
HOVER_1S: dict[str, object] = {
    "name": "hover_short",
    "duration_s": 1.0,
    "start": {"pos": [0.5, 0.0, 1.0]},
    "mission": {"hover": {}},
    "controller": "baseline",
    "checks": [
        {"type": "final_position", "tol_m": 0.05},
        {"type": "position_rmse", "bound_m": 0.03},
        {"type": "max_tilt", "bound_deg": 5},
    ],
}


@pytest.fixture
def short_hover(tmp_path: Path) -> Path:
    """A 3 s hover scenario."""
    return write_scenario(tmp_path / "hover3.yaml", duration_s=3)


def sigint_default() -> None:
    """``preexec_fn`` for a child stopped with SIGINT: SIGINT back to its default. A suite started in the
    background (nohup, ``&``) inherits SIGINT ignored, and Python then never raises KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


#: Source text that means "runs a real scenario or a controller process".
_RUNS_SCENARIO = re.compile(
    r"""hil\(\s*"run"|run_faults\(|\bRunner\(|\brun\(\s*(sc|scenario|load_scenario)|_hilruns|get_fault_run\(|"""
    r"""\bget\(tmp_path_factory\)|"controllers\.node"|_run_fault|_start\(tmp_path"""
)


def _source(obj: object) -> str:
    try:
        return inspect.getsource(obj)  # type: ignore[arg-type]
    except (OSError, TypeError):
        return ""


def _with_helpers(func: object, depth: int = 2) -> str:
    """``func``'s source and that of the test-module helpers it calls (``_run(...)`` and the like)."""
    text = _source(func)
    module = inspect.getmodule(func)  # type: ignore[arg-type]
    if depth and module is not None:
        for name in set(re.findall(r"\b([A-Za-z_]\w*)\(", text)):
            helper = getattr(module, name, None)
            if inspect.isfunction(helper) and helper is not func and helper.__module__.startswith("tests"):
                text += _with_helpers(helper, depth - 1)
    return text


def _runs_scenario(item: pytest.Item) -> bool:
    func = getattr(item, "function", None)
    texts = [_with_helpers(func)] if func is not None else []
    info = getattr(item, "_fixtureinfo", None)
    for defs in info.name2fixturedefs.values() if info is not None else ():
        texts += [_with_helpers(d.func) for d in defs if not d.baseid.startswith("..")]
    return any(_RUNS_SCENARIO.search(t) for t in texts)


#: ``from tests._name import ...`` / ``import tests._name``: a helper module holding a per-process cache.
_SHARED_HELPER = re.compile(r"^(?:from|import)\s+tests\.(_\w+)", re.M)


def _helper_groups(items: list[pytest.Item]) -> dict[str, str]:
    """Module name -> group, for modules that import ``tests/_helper`` modules: modules that share a helper,
    directly or through another module, are one group (named after its first helper)."""
    parent: dict[str, str] = {}

    def find(x: str) -> str:
        while parent.setdefault(x, x) != x:
            x = parent[x]
        return x

    modules: dict[str, list[str]] = {}
    for item in items:
        module = getattr(item, "module", None)
        if module is not None and module.__name__ not in modules:
            helpers = _SHARED_HELPER.findall(_source(module))
            modules[module.__name__] = helpers
            for h in helpers[1:]:
                parent[find(h)] = find(helpers[0])
    roots: dict[str, str] = {}
    for helpers in modules.values():
        for h in sorted(helpers):
            roots.setdefault(find(h), h)
    return {name: roots[find(helpers[0])] for name, helpers in modules.items() if helpers}


def _xdist_group(item: pytest.Item, helper_groups: dict[str, str]) -> str | None:
    """The worker group of a test under ``--dist loadgroup`` (pytest-xdist), None to go anywhere.

    A result cached per process must be computed on one worker only: the tests of the modules that share
    a ``tests/_helper`` module (the session's recordings) form one group, and so do the tests of a module
    with a module- or session-scoped fixture of its own.
    """
    module = getattr(item, "module", None)
    if module is None:
        return None
    name = module.__name__
    if name in helper_groups:
        return helper_groups[name]
    info = getattr(item, "_fixtureinfo", None)
    for defs in info.name2fixturedefs.values() if info is not None else ():
        for d in defs:
            if d.scope in ("module", "package", "session") and getattr(d.func, "__module__", "") == name:
                return name
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark each test ``unit`` or ``scenario`` (see the module docstring) and give it its worker group
    (see :func:`_xdist_group`); modules that run scenarios go first, so that the long tests start early."""
    helper_groups = _helper_groups(items)
    for item in items:
        if item.get_closest_marker("unit") is None and item.get_closest_marker("scenario") is None:
            item.add_marker(pytest.mark.scenario if _runs_scenario(item) else pytest.mark.unit)
        group = _xdist_group(item, helper_groups)
        if group is not None and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(group))
    with_runs = {it.nodeid.split("::")[0] for it in items if it.get_closest_marker("scenario")}
    items.sort(key=lambda it: it.nodeid.split("::")[0] not in with_runs)  # stable: modules stay whole
