"""Dotted scenario paths (``faults[0].trigger.below_m``): parse, read and write them in plain data."""

from __future__ import annotations

import re
from typing import Any

__all__ = ["get_path", "parse_path", "set_path"]

_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def parse_path(path: str) -> list[str | int]:
    """``faults[0].trigger.below_m`` -> ``["faults", 0, "trigger", "below_m"]``; ValueError when malformed."""
    keys: list[str | int] = []
    for part in path.split("."):
        m = _TOKEN.fullmatch(part)
        if m is None:
            raise ValueError(f"{path!r} is not a dotted path (expected e.g. faults[0].trigger.below_m)")
        keys.append(m.group(1))
        keys.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return keys


def get_path(data: Any, path: str) -> Any:
    """The value at ``path`` in nested dicts/lists; KeyError naming the first missing part."""
    cur = data
    for k in parse_path(path):
        if isinstance(k, int):
            if not isinstance(cur, list) or k >= len(cur):
                raise KeyError(f"{path}: no item [{k}]")
        elif not isinstance(cur, dict) or k not in cur:
            raise KeyError(f"{path}: no key {k!r}")
        cur = cur[k]
    return cur


def set_path(data: Any, path: str, value: Any) -> None:
    """Set ``path`` in nested dicts/lists in place; a missing dict key is created (validation decides)."""
    keys = parse_path(path)
    cur = data
    for k, nxt in zip(keys[:-1], keys[1:], strict=True):
        if isinstance(k, int):
            if not isinstance(cur, list) or k >= len(cur):
                raise KeyError(f"{path}: no item [{k}]")
        elif not isinstance(cur, dict):
            raise KeyError(f"{path}: {k!r} is not inside a mapping")
        elif cur.get(k) is None:
            cur[k] = [] if isinstance(nxt, int) else {}
        cur = cur[k]
    last = keys[-1]
    if isinstance(last, int):
        if not isinstance(cur, list) or last >= len(cur):
            raise KeyError(f"{path}: no item [{last}]")
    elif not isinstance(cur, dict):
        raise KeyError(f"{path}: not inside a mapping")
    cur[last] = value
