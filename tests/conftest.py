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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark each test ``unit`` or ``scenario`` (see the module docstring)."""
    for item in items:
        if item.get_closest_marker("unit") is None and item.get_closest_marker("scenario") is None:
            item.add_marker(pytest.mark.scenario if _runs_scenario(item) else pytest.mark.unit)
