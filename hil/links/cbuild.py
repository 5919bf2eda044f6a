"""Build C controllers: MAVLink 2 C headers from pymavlink's own generator, and the system C compiler.

The one shared C build helper (examples/c_pd, examples/c_explicit, ``hil bench controller --c``). The
headers come from ``pymavlink.generator.mavgen`` (language C, wire protocol 2.0) for the common dialect that
ships inside pymavlink, so the C side speaks exactly the message set (and CRC extras) of the Python side.
They are generated once into a cache directory keyed by pymavlink's version; include them as
``#include "common/mavlink.h"`` with :func:`mavlink_headers` on the include path.

Command-line use (the documented build of a C example)::

    python -m hil.links.cbuild -o build/c_pd examples/c_pd/c_pd.c -- -O2 -lm
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

__all__ = [
    "BuildError",
    "Compiler",
    "compile_c",
    "default_cache_dir",
    "find_compiler",
    "mavlink_headers",
]

#: compilers tried in order when neither ``$CC`` nor an explicit name is given
COMPILER_NAMES = ("cc", "gcc", "clang")
DIALECT = "common"


class BuildError(RuntimeError):
    """Header generation or compilation failed; the message carries the tool's own diagnostics."""


@dataclass(frozen=True)
class Compiler:
    """The C compiler found on this machine: ``path`` is usable, or ``None`` with the ``reason`` why not."""

    path: str | None
    reason: str = ""

    def __bool__(self) -> bool:
        return self.path is not None


def find_compiler(name: str | None = None) -> Compiler:
    """The system C compiler: ``name``, else ``$CC``, else the first of cc, gcc, clang on ``PATH``.

    Never raises: a missing compiler is ``Compiler(None, reason)`` so tests can skip with that reason.
    """
    wanted = [name] if name else ([os.environ["CC"]] if os.environ.get("CC") else list(COMPILER_NAMES))
    for cand in wanted:
        found = shutil.which(cand)
        if found:
            return Compiler(found)
    return Compiler(None, f"no C compiler found (tried {', '.join(wanted)} on PATH; set $CC)")


def default_cache_dir() -> Path:
    """``$AERIAL_HIL_CACHE`` or ``$XDG_CACHE_HOME/aerial-hil`` (default ``~/.cache/aerial-hil``)."""
    if os.environ.get("AERIAL_HIL_CACHE"):
        return Path(os.environ["AERIAL_HIL_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "aerial-hil"


def _pymavlink_version() -> str:
    try:
        return metadata.version("pymavlink")
    except metadata.PackageNotFoundError:  # a source checkout on sys.path
        import pymavlink

        return str(getattr(pymavlink, "__version__", "unknown"))


def mavlink_headers(cache_dir: Path | None = None) -> Path:
    """The include directory holding ``common/mavlink.h`` (MAVLink 2), generating it on first use.

    Keyed by pymavlink's version, so an upgrade regenerates. Generation goes to a temporary sibling and is
    renamed into place, so concurrent builds (``--jobs``, parallel tests) never see half a tree.
    """
    root = (cache_dir or default_cache_dir()) / f"mavlink-c-{_pymavlink_version()}"
    if (root / DIALECT / "mavlink.h").is_file():
        return root
    from pymavlink.generator import mavgen, mavparse

    xml = Path(mavgen.__file__).resolve().parent.parent / "dialects" / "v20" / f"{DIALECT}.xml"
    if not xml.is_file():
        raise BuildError(f"{xml}: pymavlink ships no {DIALECT} dialect definition")
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=root.name + ".", dir=root.parent))
    opts = mavgen.Opts(str(tmp), wire_protocol=mavparse.PROTOCOL_2_0, language="C", validate=False)
    chatter = io.StringIO()  # mavgen prints progress on stdout; keep it for the error message only
    try:
        with contextlib.redirect_stdout(chatter):
            ok = mavgen.mavgen(opts, [str(xml)])
    except Exception as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise BuildError(f"mavgen (C, MAVLink 2) on {xml}: {exc}") from exc
    if not ok or not (tmp / DIALECT / "mavlink.h").is_file():
        shutil.rmtree(tmp, ignore_errors=True)
        raise BuildError(f"mavgen (C, MAVLink 2) on {xml} wrote no {DIALECT}/mavlink.h: {chatter.getvalue()}")
    try:
        tmp.rename(root)
    except OSError:  # another build got there first: theirs is complete, ours is discarded
        shutil.rmtree(tmp, ignore_errors=True)
    return root


def compile_c(
    sources: Sequence[str | Path],
    output: str | Path,
    *,
    include_dirs: Sequence[str | Path] = (),
    flags: Sequence[str] = (),
    object_only: bool = False,
    compiler: Compiler | None = None,
    with_mavlink: bool = True,
) -> Path:
    """Compile C ``sources`` into the executable ``output`` (or an object file with ``object_only``).

    ``with_mavlink`` puts the generated MAVLink headers on the include path first. ``flags`` go after the
    sources (so ``-lm`` links). Raises :class:`BuildError` with the compiler's diagnostics on failure.
    """
    cc = compiler if compiler is not None else find_compiler()
    if cc.path is None:
        raise BuildError(cc.reason)
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)
    incs = ([mavlink_headers()] if with_mavlink else []) + [Path(d) for d in include_dirs]
    cmd = [cc.path, "-std=c99", *(f"-I{d}" for d in incs)]
    # the generated headers cast packed struct members; their warnings say nothing about the user's code
    cmd += ["-Wno-address-of-packed-member"] if "clang" not in Path(cc.path).name else []
    cmd += ["-c"] if object_only else []
    cmd += ["-o", str(out), *(str(s) for s in sources), *flags]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} failed (exit {res.returncode}):\n{res.stderr.strip()}")
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.links.cbuild -o OUT SRC... [-- FLAGS]``: build a C controller against MAVLink 2."""
    rest = sys.argv[1:] if argv is None else argv
    extra: list[str] = []
    if "--" in rest:
        i = rest.index("--")
        rest, extra = rest[:i], rest[i + 1 :]
    p = argparse.ArgumentParser(prog="python -m hil.links.cbuild", description=main.__doc__)
    p.add_argument("sources", nargs="*", help="C source files")
    p.add_argument("-o", "--output", help="the executable (or object file with -c) to write")
    p.add_argument("-I", dest="include", action="append", default=[], help="extra include directory")
    p.add_argument("-c", dest="object_only", action="store_true", help="compile only, write an object file")
    p.add_argument("--headers", action="store_true", help="print the MAVLink include directory and exit")
    args = p.parse_args(rest)
    try:
        if args.headers:
            sys.stdout.write(f"{mavlink_headers()}\n")
            return 0
        if not args.sources or not args.output:
            p.error("give C sources and -o OUTPUT (or --headers)")
        out = compile_c(
            args.sources, args.output, include_dirs=args.include, flags=extra, object_only=args.object_only
        )
    except BuildError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 1
    sys.stdout.write(f"{out}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
