"""The on-disk cache of model-derived arrays (terminal sets, the table fingerprint)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.cache import cached_arrays, digest, mapped_arrays
from controllers.hybrid import terminal_set
from controllers.hybrid.terminal_set import lqr_terminal_set, max_positively_invariant

pytestmark = pytest.mark.unit


def _counting(value: dict[str, np.ndarray]) -> tuple[list[int], object]:
    calls: list[int] = []

    def compute() -> dict[str, np.ndarray]:
        calls.append(1)
        return value

    return calls, compute


def test_computed_once_then_read_back(tmp_path):
    calls, compute = _counting({"H": np.arange(6.0).reshape(2, 3), "h": np.ones(2)})
    a = cached_arrays("k", "abc", compute, root=tmp_path)  # type: ignore[arg-type]
    b = cached_arrays("k", "abc", compute, root=tmp_path)  # type: ignore[arg-type]
    assert calls == [1]
    assert np.array_equal(a["H"], b["H"]) and np.array_equal(a["h"], b["h"])
    assert [p.name for p in (tmp_path / "k").iterdir()] == ["abc.npz"]  # no temporary file left


def test_mapped_arrays_computed_once_then_mapped(tmp_path):
    value = {"a/H": np.arange(6.0).reshape(2, 3), "a/i": np.arange(4), "empty": np.zeros((0, 3))}
    calls, compute = _counting(value)
    mapped_arrays("k", "abc", compute, root=tmp_path)  # type: ignore[arg-type]
    got = mapped_arrays("k", "abc", compute, root=tmp_path)  # type: ignore[arg-type]
    assert calls == [1] and sorted(got) == sorted(value)
    for k, a in value.items():
        assert np.array_equal(got[k], a) and got[k].dtype == a.dtype and type(got[k]) is np.ndarray
    assert got["a/H"].flags.writeable and isinstance(got["a/H"].base, np.memmap)  # mapped, copy-on-write
    got["a/H"][0, 0] = 99.0  # changes stay in the process
    assert mapped_arrays("k", "abc", compute, root=tmp_path)["a/H"][0, 0] == 0.0  # type: ignore[arg-type]
    assert [p.name for p in (tmp_path / "k").iterdir()] == ["abc"]  # no temporary directory left


def test_mapped_arrays_incomplete_entry_is_recomputed(tmp_path):
    calls, compute = _counting({"x": np.ones(1000)})
    mapped_arrays("k", "key", compute, root=tmp_path)  # type: ignore[arg-type]
    (tmp_path / "k" / "key" / "x.npy").write_bytes(b"\x93NUMPY")  # truncated
    assert np.array_equal(mapped_arrays("k", "key", compute, root=tmp_path)["x"], np.ones(1000))  # type: ignore[arg-type]
    assert calls == [1, 1]
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the cache directory would be")
    assert np.array_equal(mapped_arrays("k", "key", compute, root=blocker)["x"], np.ones(1000))  # type: ignore[arg-type]


def test_truncated_file_is_recomputed(tmp_path):
    calls, compute = _counting({"x": np.ones(1000)})
    cached_arrays("k", "key", compute, root=tmp_path)  # type: ignore[arg-type]
    f = tmp_path / "k" / "key.npz"
    f.write_bytes(f.read_bytes()[:100])
    got = cached_arrays("k", "key", compute, root=tmp_path)  # type: ignore[arg-type]
    assert calls == [1, 1] and np.array_equal(got["x"], np.ones(1000))


def test_unwritable_cache_still_gives_the_value(tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the cache directory would be")
    calls, compute = _counting({"x": np.zeros(3)})
    got = cached_arrays("k", "key", compute, root=blocker)  # type: ignore[arg-type]
    assert calls == [1] and np.array_equal(got["x"], np.zeros(3))


def test_digest_depends_on_every_part(tmp_path):
    src = tmp_path / "src.py"
    src.write_text("x = 1\n")
    base = digest([np.eye(2), "a"], src)
    assert digest([np.eye(2), "a"], src) == base
    assert digest([np.eye(2) * 2, "a"], src) != base
    assert digest([np.eye(2).astype(np.float32), "a"], src) != base  # dtype
    assert digest([np.eye(2), "b"], src) != base
    src.write_text("x = 2\n")  # the code that computes the value changed
    assert digest([np.eye(2), "a"], src) != base


def test_terminal_set_from_cache_equals_the_computed_set(tmp_path, monkeypatch):
    monkeypatch.setenv("AERIAL_HIL_CACHE", str(tmp_path))
    A = np.array([[1.0, 0.02], [0.0, 1.0]])
    B = np.array([[0.0002], [0.02]])
    Q, R = np.diag([10.0, 1.0]), np.array([[0.1]])
    Hx = np.vstack([np.eye(2), -np.eye(2)])
    hx = np.array([1.0, 2.0, 1.0, 2.0])
    first = lqr_terminal_set(A, B, Q, R, Hx, hx, 5.0)
    assert len(list((tmp_path / "mpi").glob("*.npz"))) == 1
    second = lqr_terminal_set(A, B, Q, R, Hx, hx, 5.0)
    K, _ = terminal_set.dlqr(A, B, Q, R)
    C = np.vstack([Hx, -K, K])
    d = np.concatenate([hx, [5.0, 5.0]])
    direct = max_positively_invariant(A - B @ K, C, d)
    for ts in (first, second):
        assert np.array_equal(ts.H_e, direct.H) and np.array_equal(ts.h, direct.h)
    # a different constraint is a different set, not the cached one
    other = lqr_terminal_set(A, B, Q, R, Hx, hx * 0.5, 5.0)
    assert len(list((tmp_path / "mpi").glob("*.npz"))) == 2
    assert not np.array_equal(other.h, first.h)
