"""Control laws by name: the ``aerial_hil.controllers`` entry points, or ``module:Class``.

A package adds its law with one entry in its own pyproject::

    [project.entry-points."aerial_hil.controllers"]
    my-law = "my_package.law:MyLaw"

Only the chosen law's module is imported (start-up speed). ``python -m controllers.registry --resolve SPEC``
is how the harness checks a ``module:Class`` without importing it itself.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Any

from hil.links.contract import registered_laws

__all__ = ["UnknownLaw", "load", "names"]


class UnknownLaw(LookupError):
    """The name is not registered, or ``module:Class`` cannot be imported; the message is one line."""


def names() -> list[str]:
    """The registered law names, sorted."""
    return sorted(registered_laws())


def load(spec: str) -> Any:
    """The law class (or factory) that ``spec`` names: a registered name or ``module:Class``."""
    laws = registered_laws()
    target = laws.get(spec, spec)
    expected = f"expected one of {', '.join(sorted(laws))} or module:Class"
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise UnknownLaw(f"unknown controller {spec!r}; {expected}")
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise UnknownLaw(f"controller {spec!r}: cannot import {module!r} ({exc}); {expected}") from None
    obj: Any = mod
    for part in attr.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise UnknownLaw(f"controller {spec!r}: module {module!r} has no {attr!r}; {expected}")
    if not callable(obj):
        raise UnknownLaw(f"controller {spec!r}: {target} is not a class or factory; {expected}")
    return obj


def main(argv: list[str] | None = None) -> int:
    """``--resolve SPEC``: exit 0 when the law loads, else 2 with one line on stderr; ``--list``: names."""
    p = argparse.ArgumentParser(prog="python -m controllers.registry", description=main.__doc__)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--resolve", metavar="SPEC")
    g.add_argument("--list", action="store_true")
    args = p.parse_args(argv)
    if args.list:
        sys.stdout.write("\n".join(names()) + "\n")
        return 0
    try:
        load(args.resolve)
    except UnknownLaw as exc:
        sys.stderr.write(f"{exc}\n")
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
