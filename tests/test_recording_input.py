"""Malformed and truncated recordings (issue #19 "Recording input", #18 item 9).

Every reader (``hil review``, ``hil recover``, ``hil identify``, ``hil export``) must answer a cut or
corrupt file with exit 0, 1 or 2, never a traceback, and exit 2 with one line naming the file. The
recording is one real short run (a 1 s hover with a roll chirp, so identify reads real excitation),
made once per module; the CLIs' ``main`` run in-process over >= 200 truncation points, and a few
offsets go through the real command line too.
"""

from __future__ import annotations

import contextlib
import io
import json
import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from hil import cli
from hil.record import RecordingError, load, recover, summary
from hil.review import review_data
from tests.conftest import hil, write_scenario

MAGIC = b"\x89MCAP0\r\n"


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """The bytes of a finished recording of a 1 s hover with a short roll chirp (real run)."""
    d = tmp_path_factory.mktemp("small")
    sc = write_scenario(
        d / "small.yaml",
        base="identify_attitude.yaml",
        name="small_chirp",
        duration_s=1.0,
        excitation={
            "axes": ["roll"],
            "f0_hz": 2.0,
            "f1_hz": 15.0,
            "amplitude_deg": 2.0,
            "per_axis_s": 0.5,
            "start_s": 0.2,
            "gap_s": 0.1,
            "taper_s": 0.1,
        },
        checks=[{"type": "max_tilt", "bound_deg": 20}],
    )
    res = hil("run", str(sc), "--out", str(d / "runs"), "-q", timeout=240)
    assert res.returncode in (0, 1), res.stdout + res.stderr
    (path,) = sorted((d / "runs").glob("*.mcap"))
    return path.read_bytes()


def _offsets(size: int) -> list[int]:
    """Every offset 0..40 (magic, header, first records), 150 spread evenly over the file and 20 drawn
    (seeded): >= 200 truncation points."""
    rng = random.Random(19)
    spread = {round(i * size / 150) for i in range(150)} | {rng.randrange(size) for _ in range(20)}
    return sorted(set(range(41)) | spread | {size - 1})


def _main(argv: list[str]) -> tuple[int, str]:
    """``hil ARGV`` in-process: exit code and what it wrote on stdout + stderr. An exception escaping
    ``main`` fails the test (it would be a traceback for the user)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        rc = cli.main(argv)
    return rc, out.getvalue()


@pytest.mark.timeout(900)
def test_every_truncation_point_exits_0_1_or_2(small: bytes, tmp_path: Path) -> None:
    offsets = _offsets(len(small))
    assert len(offsets) >= 200 and set(range(8, 37)) <= set(offsets)
    seen: dict[str, set[int]] = {}
    for n in offsets:
        cut = tmp_path / f"cut{n}.mcap"
        cut.write_bytes(small[:n])
        commands = {
            "review": ["review", str(cut), "--json"],
            "recover": ["recover", str(cut), str(tmp_path / "fixed.mcap")],
            "identify": ["identify", str(cut)],
            "export": ["export", str(cut), "--csv", str(tmp_path / "csv")],
        }
        for name, argv in commands.items():
            rc, text = _main(argv)
            assert rc in (0, 1, 2), (name, n, rc, text)
            assert "Traceback" not in text, (name, n, text)
            if rc == 2:
                err = [ln for ln in text.splitlines() if ln.startswith("error:")]
                assert len(err) == 1 and str(cut) in err[0], (name, n, text)
            seen.setdefault(name, set()).add(rc)
        cut.unlink()
    # the sample reaches both sides: cuts that are refused, and cuts that still give a review
    assert 2 in seen["review"] and 1 in seen["review"] and 0 in seen["recover"], seen


@pytest.mark.timeout(300)
@pytest.mark.parametrize("n", [8, 20, 36])
def test_short_mcap_prefix_is_one_line_from_the_command_line(small: bytes, tmp_path: Path, n: int) -> None:
    """A file of 8-36 bytes starting with the MCAP magic: get_summary seeked before the start (OSError)."""
    cut = tmp_path / "short.mcap"
    cut.write_bytes(small[:n])
    assert cut.read_bytes().startswith(MAGIC)
    for argv in (["review", str(cut)], ["identify", str(cut)], ["export", str(cut), "--csv", str(tmp_path)]):
        res = hil(*argv)
        assert res.returncode == 2, (argv, res.stdout, res.stderr)
        assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert str(cut) in res.stderr


@pytest.mark.timeout(300)
def test_recover_and_review_say_a_truncated_run_never_finished(small: bytes, tmp_path: Path) -> None:
    """#18 item 9: a file rebuilt from a cut recording is finished and indexed, but its run is not."""
    whole = tmp_path / "whole.mcap"
    whole.write_bytes(small)
    with open(whole, "rb") as f:
        summ = make_reader(f).get_summary()
    assert summ is not None
    # cut where the verdict metadata record starts: the run's end is not in the file (the metadata is
    # written at once, ahead of the chunk with the last messages, so a cut by size may keep it)
    verdict_at = next(m.offset for m in summ.metadata_indexes if m.name == "verdict")
    cut = tmp_path / "killed.mcap.partial"
    cut.write_bytes(small[:verdict_at])
    fixed = tmp_path / "fixed.mcap"
    rc, text = _main(["recover", str(cut), str(fixed)])
    assert rc == 0 and "truncated" in text and "never finished" in text, text
    rc, text = _main(["review", str(fixed), "--json"])
    assert rc == 1  # no verdict: not a pass
    status = json.loads(text)["status"]
    assert not status.startswith("finished and indexed"), status
    assert "recovered" in status and "never finished" in status, status
    # a finished recording rewritten by recover still says it finished
    again = tmp_path / "again.mcap"
    rc, text = _main(["recover", str(whole), str(again)])
    assert rc == 0 and "already finished" in text, text
    assert "the run finished" in review_data(load(again))["status"]


# ---- the reader under fuzzed input -------------------------------------------------------------------


def _read_all(path: Path) -> None:
    """What every reader does with a file: summary, load, and the review's views of it."""
    summary(path)
    run = load(path)
    review_data(run)
    run.truth()
    run.reference()
    run.internal()


@pytest.mark.timeout(600)
@settings(
    max_examples=150,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=6),
)
def test_reader_fuzz_only_recording_errors(small: bytes, tmp_path: Path, cut: float, flips: list) -> None:
    """A recording cut anywhere with up to six bytes overwritten anywhere: every read either works or
    raises RecordingError (one line naming the file)."""
    data = bytearray(small[: max(8, round(cut * len(small)))])
    for where, value in flips:
        data[min(len(data) - 1, int(where * len(data)))] = value
    path = tmp_path / "fuzz.mcap"
    path.write_bytes(bytes(data))
    try:
        _read_all(path)
    except RecordingError as e:
        assert str(path) in str(e) and "\n" not in str(e), str(e)


@pytest.mark.timeout(300)
@settings(max_examples=100, derandomize=True, deadline=None)
@given(tail=st.binary(max_size=64))
def test_reader_fuzz_magic_then_garbage(tmp_path_factory: pytest.TempPathFactory, tail: bytes) -> None:
    """The MCAP magic and up to 64 random bytes: a one-line RecordingError from every reader."""
    path = tmp_path_factory.mktemp("magic") / "g.mcap"
    path.write_bytes(MAGIC + tail)
    with pytest.raises(RecordingError, match="g.mcap"):
        _read_all(path)  # no t0 metadata fits in 64 bytes: never a readable run
    try:
        recover(path, path.with_name("out.mcap"))
    except RecordingError as e:
        assert "g.mcap" in str(e) and "\n" not in str(e)
