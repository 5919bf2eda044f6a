"""``hil contract``: the controller contract as JSON Schema (the config file) or as the reference page."""

from __future__ import annotations

import argparse
import json
import sys

from rich.console import Console

__all__ = ["register", "reference_page"]


def reference_page() -> str:
    """docs/controller-contract.md: the contract page with the conformance rules."""
    from hil.conformance import RULES
    from hil.links.contract import markdown

    return markdown(list(RULES))


def cmd_contract(args: argparse.Namespace, console: Console) -> int:
    """Print the schema or the page (stdout, for redirection into a file)."""
    from hil.links.contract import json_schema

    if args.json_schema:
        sys.stdout.write(json.dumps(json_schema(), indent=1) + "\n")
    else:
        sys.stdout.write(reference_page())
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil contract`` to the CLI."""
    c = sub.add_parser(
        "contract", help="the controller contract: --json-schema (config) or --markdown (page)"
    )
    g = c.add_mutually_exclusive_group(required=True)
    g.add_argument("--json-schema", action="store_true", help="JSON Schema of the controller config file")
    g.add_argument("--markdown", action="store_true", help="the reference page docs/controller-contract.md")
    c.set_defaults(func=cmd_contract)
