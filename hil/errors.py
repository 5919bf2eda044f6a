"""The one exception type the CLI turns into exit 2 (bad input), kept import-free so ``hil`` starts fast."""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(Exception):
    """The user's input (a file, a key, a flag) is wrong; the message is the one line the user sees."""
