"""Shared fixtures: scenario files written to tmp_path, and a helper to run ``hil`` as users do."""

from __future__ import annotations

import os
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
