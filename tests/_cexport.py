"""The exported C law, built once per test session for tests/test_export_c.py and test_c_explicit.py.

Compiling the exported tables is the expensive part of those tests (tens of MB of C): each build here
happens once per process (and bench_c's on-disk cache keeps it across sessions while the table and the
generator are unchanged), and so does the draw of the 10,000 --verify states per subsystem (their
online feasibility solves), which the double and the float32 comparison share.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from controllers.hybrid.export_c import c_compiler

ROOT = Path(__file__).resolve().parents[1]
NO_CC_REASON = "no C compiler ($CC, cc, gcc or clang) on PATH"
_CACHE: dict[str, Any] = {}


def _need_cc() -> None:
    if c_compiler() is None:
        pytest.skip(NO_CC_REASON)


def c_build(float32: bool = False) -> Any:
    """bench_c.build_c(float32), once per session."""
    _need_cc()
    key = f"build-{float32}"
    if key not in _CACHE:
        from controllers.hybrid.bench_c import build_c

        _CACHE[key] = build_c(float32)
    return _CACHE[key]


def verify_draw(n_states: int) -> Any:
    """bench_c.verify_cases(n_states, seed 0), once per session."""
    key = f"draw-{n_states}"
    if key not in _CACHE:
        from controllers.hybrid.bench_c import verify_cases

        _CACHE[key] = verify_cases(n_states, 0)
    return _CACHE[key]


def c_controller_binary() -> Path:
    """examples/c_explicit/controller.c linked with the double library, once per session."""
    if "controller" not in _CACHE:
        from controllers.hybrid.bench_c import link_with_library

        lib = c_build(False).lib
        _CACHE["controller"] = link_with_library(
            lib, [ROOT / "examples/c_explicit/controller.c"], lib / "c_explicit", mavlink=True
        )
    return Path(_CACHE["controller"])


@pytest.fixture(scope="session")
def c_library() -> Any:
    """The double library and its driver (skipped without a C compiler)."""
    return c_build(False)


@pytest.fixture(scope="session")
def c_controller() -> Path:
    """The compiled examples/c_explicit controller (skipped without a C compiler)."""
    return c_controller_binary()
