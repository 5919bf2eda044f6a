"""On-disk cache of arrays derived deterministically from the model (e.g. the LQR terminal sets).

Computing the hybrid MPC's terminal sets takes ~1,500 LPs (seconds of CPU) at every controller start,
for a result fixed by the model's matrices. The result is stored under the cache directory keyed by a
hash of the inputs and of the source file of the code that computes it, so a change to either computes
afresh. A cache that cannot be read or written is ignored: the value is computed, never refused.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "cached_arrays", "digest", "mapped_arrays"]


def cache_dir() -> Path:
    """``$AERIAL_HIL_CACHE`` or ``$XDG_CACHE_HOME/aerial-hil`` (default ``~/.cache/aerial-hil``)."""
    env = os.environ.get("AERIAL_HIL_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "aerial-hil"


def digest(parts: Iterable[np.ndarray | str | bytes | float], source: str | Path) -> str:
    """sha256 over ``source``'s bytes and every part (array dtype, shape and bytes; strings; floats)."""
    h = hashlib.sha256(Path(source).read_bytes())
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
        elif isinstance(p, bytes):
            h.update(p)
        else:
            h.update(repr(p).encode())
        h.update(b"\x00")
    return h.hexdigest()


def cached_arrays(
    kind: str, key: str, compute: Callable[[], dict[str, np.ndarray]], root: Path | None = None
) -> dict[str, np.ndarray]:
    """The arrays stored for (``kind``, ``key``), else ``compute()``'s, stored for the next process."""
    path = (root or cache_dir()) / kind / f"{key}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):  # absent, unreadable or truncated: compute it
        pass
    arrays = compute()
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # write then rename: concurrent controller processes never read a half-written file
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy stubs type **kwds as allow_pickle
        os.replace(tmp, path)
    except OSError:  # a read-only home: the value is still right, only not reused
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    return arrays


def mapped_arrays(
    kind: str, key: str, compute: Callable[[], dict[str, np.ndarray]], root: Path | None = None
) -> dict[str, np.ndarray]:
    """Like :func:`cached_arrays`, stored uncompressed (one ``.npy`` per array) and memory-mapped on load.

    For large arrays read sparsely (the explicit tables: ~170 MB): a warm start maps the files instead of
    decompressing and copying them; pages are read when first touched. The arrays are copy-on-write
    (writeable, changes stay in the process) and plain ``np.ndarray`` views (numba types them as arrays).
    Names may contain ``/`` (stored as ``.``, so a name must not contain ``.``).
    """
    path = (root or cache_dir()) / kind / key
    try:
        names = (path / "names.txt").read_text().split("\n")  # written last: present means complete
        return {n: _map(path / f"{n.replace('/', '.')}.npy") for n in names}
    except (OSError, ValueError):  # absent, unreadable or truncated: compute it
        pass
    arrays = compute()
    tmp: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=path.parent, suffix=".tmp"))
        for n, a in arrays.items():
            np.save(tmp / f"{n.replace('/', '.')}.npy", np.asarray(a), allow_pickle=False)
        (tmp / "names.txt").write_text("\n".join(arrays))
        os.replace(tmp, path)  # a concurrent writer's directory, if first, stays (rename fails: ignored)
        tmp = None
    except OSError:  # a read-only home or a concurrent writer: the value is still right, only not reused
        pass
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return arrays


def _map(file: Path) -> np.ndarray:
    """``file`` memory-mapped copy-on-write, as a plain ndarray view (0-size arrays are read)."""
    try:
        a = np.load(file, mmap_mode="c", allow_pickle=False)
    except ValueError:  # an empty array cannot be mapped
        return np.asarray(np.load(file, allow_pickle=False))
    return a.view(np.ndarray) if isinstance(a, np.memmap) else np.asarray(a)
