"""hil review on real recordings (finished, failing, killed with SIGKILL), two-run comparison, figures,
and MCAP conformance of every recording with the Python reader and Foxglove's TypeScript reader."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from matplotlib import image as mpimg
from mcap.reader import make_reader
from mcap.records import DataEnd, Footer
from mcap.stream_reader import StreamReader

from hil import cli, plots
from hil.record import read_json, recover, summary
from tests._faultruns import run_faults
from tests._hilruns import Recordings, get, get_fault_run, hil

TS_DIR = Path(__file__).parent / "ts"
MCAP_NPM = ("@mcap/core@2.2.2", "@mcap/nodejs@1.0.2", "@mcap/support@1.1.0")  # the versions checked


@pytest.fixture(scope="module")
def recs(tmp_path_factory: pytest.TempPathFactory) -> Recordings:
    return get(tmp_path_factory)


def review_json(capsys: pytest.CaptureFixture[str], path: Path, *extra: str) -> tuple[int, dict]:
    """``hil review PATH --json`` in-process (the subprocess runs below cover the real CLI)."""
    capsys.readouterr()
    rc = cli.main(["review", str(path), "--json", *extra])
    out = capsys.readouterr().out
    assert rc in (0, 1)
    return rc, json.loads(out)


# ---- hil review -------------------------------------------------------------------------------------------


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
@pytest.mark.parametrize("which", ["hover", "dock"])
def test_review_finished_run(recs: Recordings, which: str, capsys: pytest.CaptureFixture[str]) -> None:
    path = getattr(recs, which)
    rc, data = review_json(capsys, path)
    assert rc == recs.run_rc[which] == data["exit_code"]  # review's exit code is the run's verdict
    assert data["finished"] and data["indexed"] and data["status"].startswith("finished and indexed")
    assert data["verdict"]["passed"] is (rc == 0)
    assert all(c["passed"] for c in data["checks"]) is (rc == 0)
    s = summary(path)
    rows = {r["topic"]: r for r in data["topics"]}
    assert set(rows) == set(s.channels)
    for topic, ch in s.channels.items():  # counts agree with the file's own statistics
        assert rows[topic]["count"] == ch.message_count, topic
        assert rows[topic]["schema"] == ch.schema_name
    truth = rows["/sim/truth/state"]
    assert truth["rate_hz"] == pytest.approx(100.0, rel=1e-3) and truth["max_gap_s"] == pytest.approx(0.01)
    assert rows["/bus/mavlink/ATTITUDE_QUATERNION"]["rate_hz"] == pytest.approx(250.0, rel=1e-3)
    assert rows["/scene/static"]["count"] == 1 and rows["/scene/reference_path"]["count"] == 1
    names = {a["name"] for a in data["attachments"]}
    assert {"scenario.yaml", "model.xml", "controller.log", "foxglove-layout.json"} <= names
    assert data["metadata"]["run"]["scenario"] == ("hover" if which == "hover" else "dock_wall")
    meta_checks = json.loads(data["metadata"]["verdict"]["checks"])
    assert [c["name"] for c in data["checks"]] == [c["name"] for c in meta_checks]
    assert [c["measured"] for c in data["checks"]] == [c["measured"] for c in meta_checks]
    assert data["faults"]["events"] == [] and data["faults"]["windows"] == []  # no fault in these scenarios
    text = hil("review", str(path))
    assert text.returncode == rc
    assert (
        "finished and indexed" in text.stdout
        and ("verdict: PASS" if rc == 0 else "verdict: FAIL") in text.stdout
    )
    assert "/sim/truth/state" in text.stdout
    assert "faults: none" in text.stdout or "no /fault/state" in text.stdout


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_review_failing_run_exits_1(recs: Recordings, capsys: pytest.CaptureFixture[str]) -> None:
    rc, data = review_json(capsys, recs.failing)
    assert rc == 1 and data["verdict"]["passed"] is False
    [check] = data["checks"]
    assert check["name"] == "position_rmse" and check["passed"] is False and check["bound"] == 1e-6
    assert "verdict: FAIL" in hil("review", str(recs.failing)).stdout


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_review_sigkilled_partial(
    recs: Recordings, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, data = review_json(capsys, recs.partial, "--plots", str(tmp_path))
    assert rc == 1, "no verdict in a killed run: not a pass"
    assert not data["finished"] and not data["indexed"] and data["truncated"]
    assert "NOT finished" in data["status"] and "SIGKILL" in data["status"]
    assert data["verdict"] is None and data["checks"] == []
    rows = {r["topic"]: r for r in data["topics"]}
    n_truth = rows["/sim/truth/state"]["count"]
    assert n_truth > 50 and 0.5 < data["end_s"] < 16.0
    assert rows["/sim/truth/state"]["rate_hz"] == pytest.approx(100.0, rel=1e-2)
    assert data["metadata"]["run"]["scenario"] == "dock_wall"
    assert {"scenario.yaml", "model.xml"} <= {a["name"] for a in data["attachments"]}
    # what review shows is what `hil recover` keeps
    fixed = tmp_path / "fixed.mcap"
    rep = recover(recs.partial, fixed)
    assert rep.truncated and rep.messages == sum(r["count"] for r in data["topics"])
    for name in ("wall_plane", "timeseries", "modes", "estimator"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    text = hil("review", str(recs.partial))
    assert text.returncode == 1
    assert (
        "NOT finished" in text.stdout and "verdict: none" in text.stdout and "/sim/truth/state" in text.stdout
    )


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_review_unreadable_input_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap at all, just some bytes\n" * 10)
    for path in (bad, tmp_path / "missing.mcap", tmp_path):
        res = hil("review", str(path))
        assert res.returncode == 2, res.stdout + res.stderr
        assert res.stdout == "" and len(res.stderr.strip().splitlines()) == 1 and str(path) in res.stderr


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_against_same_dynamics_never_diverge(recs: Recordings, capsys: pytest.CaptureFixture[str]) -> None:
    """hover_failing is hover with another check: same seed, same lockstep loop, same trajectory."""
    rc, data = review_json(capsys, recs.failing, "--against", str(recs.hover))
    assert rc == 1  # exit code is A's verdict
    cmp = data["compare"]
    d = cmp["divergence"]
    assert d["diverge_s"] is None and d["max_distance_m"] < 0.01  # same loop; mm-level differences only
    assert d["compared_s"][1] == pytest.approx(2.99, abs=0.011)
    by = {r["name"]: r for r in cmp["checks"]}
    assert by["position_rmse"]["passed_a"] is False and by["position_rmse"]["passed_b"] is True
    assert by["position_rmse"]["bound_a"] == 1e-6 and by["position_rmse"]["bound_b"] == 0.03
    assert by["final_position"]["measured_a"] is None and by["final_position"]["passed_b"] is True


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_against_dock_vs_hover_diverges_when_the_approach_starts(
    recs: Recordings, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, data = review_json(capsys, recs.dock, "--against", str(recs.hover), "--plots", str(tmp_path))
    assert rc == recs.run_rc["dock"]
    d = data["compare"]["divergence"]
    # dock_wall hovers at the start for settle_s = 1 s, then the reference ramps at 0.25 m/s
    assert 1.0 < d["diverge_s"] < 1.6, d
    assert d["max_distance_m"] > 1.0 and "0.02 m" in d["tolerance"]
    _, tight = review_json(capsys, recs.dock, "--against", str(recs.hover), "--tol-m", "0.005")
    assert tight["compare"]["divergence"]["diverge_s"] < d["diverge_s"]
    for name in ("compare_timeseries", "compare_wall_plane"):
        assert Path(data["figures"][name]).exists()
    text = hil("review", str(recs.dock), "--against", str(recs.hover))
    assert "divergence" in text.stdout and "first at sim t =" in text.stdout


# ---- figures ----------------------------------------------------------------------------------------------


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_figures_have_their_size_and_content(
    recs: Recordings, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, data = review_json(capsys, recs.dock, "--plots", str(tmp_path), "--against", str(recs.failing))
    figs = data["figures"]
    assert set(figs) == {
        "wall_plane",
        "timeseries",
        "modes",
        "estimator",
        "compare_timeseries",
        "compare_wall_plane",
    }
    for name, p in figs.items():
        path = Path(p)
        assert path.stat().st_size > 10_000, name
        with open(path, "rb") as f:
            head = f.read(24)
        assert head[:8] == b"\x89PNG\r\n\x1a\n"
        w, h = struct.unpack(">II", head[16:24])
        assert (w, h) == plots.pixel_size(name), name
        img = mpimg.imread(path)
        assert img.shape[:2] == (h, w)
        # drawn, not blank: many distinct colours and a good share of non-white pixels
        flat = (img[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
        assert len(np.unique(flat, axis=0)) > 50, name
        assert (flat.min(axis=1) < 200).mean() > 0.01, name


# ---- MCAP conformance -------------------------------------------------------------------------------------


def _conformance_python(path: Path) -> dict[str, int]:
    """Check a finished file against the MCAP spec; returns message counts per topic."""
    raw = path.read_bytes()
    magic = b"\x89MCAP0\r\n"
    assert raw[:8] == magic and raw[-8:] == magic
    # footer: opcode 0x02, length 20, summary_start, summary_offset_start, summary_crc
    op, length, summary_start, summary_offset_start, summary_crc = struct.unpack("<BQQQI", raw[-8 - 29 : -8])
    assert op == 0x02 and length == 20 and summary_start > 0 and summary_offset_start > summary_start
    assert summary_crc != 0 and zlib.crc32(raw[summary_start : len(raw) - 8 - 4]) == summary_crc
    # every record CRC (chunks, attachments, data end) through a full linear read
    records = list(StreamReader(open(path, "rb"), validate_crcs=True).records)  # noqa: SIM115
    assert isinstance(records[-1], Footer)
    [data_end] = [r for r in records if isinstance(r, DataEnd)]
    data_end_offset = summary_start - (1 + 8 + 4)
    assert raw[data_end_offset] == 0x0F
    assert data_end.data_section_crc != 0 and zlib.crc32(raw[:data_end_offset]) == data_end.data_section_crc
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summ = reader.get_summary()
        assert summ is not None and summ.statistics is not None and summ.chunk_indexes
        stats = summ.statistics
        assert stats.channel_count == len(summ.channels) and stats.schema_count == len(summ.schemas)
        assert stats.attachment_count == len(summ.attachment_indexes) and stats.metadata_count == len(
            summ.metadata_indexes
        )
        # every channel has a schema with a stable name that decodes as what it claims to be
        for ch in summ.channels.values():
            sc = summ.schemas[ch.schema_id]
            assert ch.schema_id != 0 and sc.name
            if sc.encoding == "jsonschema":
                assert ch.message_encoding == "json" and isinstance(json.loads(sc.data), dict)
            else:
                assert (sc.encoding, ch.message_encoding) == ("protobuf", "protobuf"), ch.topic
                fds = descriptor_pb2.FileDescriptorSet.FromString(sc.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                message_factory.GetMessageClass(pool.FindMessageTypeByName(sc.name))
        # message indexes: each chunk's per-channel index points at real messages, and they add up
        indexed: dict[int, int] = {}
        for ci in summ.chunk_indexes:
            assert ci.message_index_offsets, "chunk without message indexes"
            for cid, off in ci.message_index_offsets.items():
                op, length, ch_id, n_bytes = struct.unpack_from("<BQHI", raw, off)
                assert op == 0x07 and ch_id == cid and n_bytes % 16 == 0
                entries = [struct.unpack_from("<QQ", raw, off + 15 + 16 * i) for i in range(n_bytes // 16)]
                assert all(ci.message_start_time <= t <= ci.message_end_time for t, _ in entries)
                indexed[cid] = indexed.get(cid, 0) + len(entries)
        assert indexed == {k: v for k, v in stats.channel_message_counts.items() if v}
        counts: dict[str, int] = {}
        for _, ch, _ in reader.iter_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
        assert sum(counts.values()) == stats.message_count
        assert len(list(reader.iter_attachments())) == stats.attachment_count
    return counts


def _all_recordings(recs: Recordings, tmp_path: Path) -> list[Path]:
    fixed = tmp_path / "recovered.mcap"
    recover(recs.partial, fixed)
    return [recs.hover, recs.dock, recs.failing, fixed]


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_every_recording_conforms_python(recs: Recordings, tmp_path: Path) -> None:
    for path in _all_recordings(recs, tmp_path):
        counts = _conformance_python(path)
        s = summary(path)
        assert counts == {t: c.message_count for t, c in s.channels.items() if c.message_count}, path


@pytest.fixture(scope="module")
def mcap_ts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory with @mcap/core, @mcap/nodejs and @mcap/support and the check script.

    HIL_MCAP_TS_DIR (set by .ci/run after `npm install` there) is used as is; otherwise npm installs
    into a temporary directory. Skipped, with the reason, only when node/npm are missing or the
    registry cannot be reached."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node/npm not installed: Foxglove TypeScript reader check not run")
    pre = os.environ.get("HIL_MCAP_TS_DIR")
    d = Path(pre) if pre else tmp_path_factory.mktemp("mcap_ts")
    if not (d / "node_modules/@mcap/core").exists():
        (d / "package.json").write_text('{"name": "hil-mcap-check", "private": true, "type": "module"}\n')
        try:
            res = subprocess.run(
                ["npm", "install", "--no-audit", "--no-fund", "--loglevel=error", *MCAP_NPM],
                cwd=d,
                capture_output=True,
                text=True,
                timeout=240,
            )
        except subprocess.TimeoutExpired:
            pytest.skip("npm install @mcap/core timed out: registry unreachable")
        if res.returncode != 0:
            if any(
                s in res.stderr for s in ("ENOTFOUND", "EAI_AGAIN", "ECONNREFUSED", "ETIMEDOUT", "network")
            ):
                pytest.skip(f"npm registry unreachable: {res.stderr.strip().splitlines()[-1]}")
            pytest.fail(f"npm install failed: {res.stderr}")
    shutil.copy(TS_DIR / "mcap_check.mjs", d / "mcap_check.mjs")
    return d


def _ts_check(d: Path, paths: list[Path]) -> dict:
    res = subprocess.run(
        ["node", "mcap_check.mjs", *map(str, paths)], cwd=d, capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_every_recording_conforms_typescript(recs: Recordings, tmp_path: Path, mcap_ts: Path) -> None:
    paths = _all_recordings(recs, tmp_path)
    got = _ts_check(mcap_ts, paths)
    for path in paths:
        r = got[str(path)]
        assert r["errors"] == [], (path, r["errors"])
        s = summary(path)
        want = {t: c.message_count for t, c in s.channels.items() if c.message_count}
        assert r["counts"] == want
        assert {t: n for t, n in r["statistics"]["counts"].items() if n} == want
        assert r["messages"] == r["statistics"]["messageCount"] == s.message_count
        assert set(r["schemas"]) == set(s.channels)
        assert all(v["name"] == s.channels[t].schema_name for t, v in r["schemas"].items())
        assert r["stream"]["footer"] and r["stream"]["done"]
        assert r["dataSectionCrc"] == r["stream"]["dataEndCrc"] != 0
        assert sorted(r["attachments"]) == sorted(s.attachments)
        assert set(r["metadata"]) == set(s.metadata)


@pytest.mark.timeout(240)  # includes the shared fixture runs when first
def test_typescript_check_catches_a_corrupt_chunk(recs: Recordings, tmp_path: Path, mcap_ts: Path) -> None:
    """The TS check is not a rubber stamp: one flipped byte inside a chunk fails it."""
    raw = bytearray(recs.hover.read_bytes())
    with open(recs.hover, "rb") as f:
        summ = make_reader(f).get_summary()
    assert summ is not None
    ci = summ.chunk_indexes[0]
    raw[ci.chunk_start_offset + ci.chunk_length // 2] ^= 0xFF
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(raw))
    r = _ts_check(mcap_ts, [bad])[str(bad)]
    assert r["errors"], "a corrupt chunk must be reported"


@pytest.mark.timeout(240)
def test_review_fault_timeline_and_blackout_figure(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A real fault run: the /fault/state window is shown and the estimator figure reports the same
    largest error in the blackout as the run's own estimator_error check."""
    path, run_rc = get_fault_run(tmp_path_factory)
    rc, data = review_json(capsys, path, "--plots", str(tmp_path))
    assert rc == run_rc
    [w] = [w for w in data["faults"]["windows"] if "mocap" in w["detail"]]
    assert 0 < w["start_s"] < w["end_s"] < data["end_s"]
    assert any(e["active"] is None for e in data["faults"]["events"])  # the end-of-run summary
    est = {c["name"]: c for c in data["checks"]}.get("estimator_error")
    if est is not None:
        from hil import plots as p
        from hil.record.reader import load

        run = load(path)
        internal, tr = run.internal(), run.truth()
        t = internal["t"]
        e = p.ned_to_world(np.column_stack([internal[f"est_{c}"] for c in "xyz"])) - np.column_stack(
            [np.interp(t, tr["t"], tr["pos"][:, i]) for i in range(3)]
        )
        sel = (t >= w["start_s"]) & (t <= w["end_s"])
        assert np.linalg.norm(e[sel], axis=1).max() == pytest.approx(est["measured"], rel=0.05)
    assert (tmp_path / "estimator.png").stat().st_size > 10_000
    text = hil("review", str(path)).stdout
    assert "fault timeline" in text and w["fault"] in text


@pytest.mark.timeout(300)
def test_review_fault_timeline_shows_end_counters_whole(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """#18 item 4: a fault window shows the fault's counters at its end (not the start event's zeros),
    every field whole (no cut at 160 characters, in --json and in the table), and the
    fault_took_effect row says how many faults took effect instead of "0 faults"."""
    fault = {
        "name": "blackout",
        "target": "mocap",
        "type": "off",
        "trigger": {"kind": "time", "t_s": 0.5},
        "end": {"kind": "duration", "s": 0.6},
    }
    code, out, path = run_faults(tmp_path, [fault], duration_s=1.5, checks=[])
    assert code == 0, out
    _, data = review_json(capsys, path)
    ends = {d["fault"]: d for _, d in read_json(path, "/fault/state") if d["event"] == "end"}
    [w] = data["faults"]["windows"]
    end = ends[w["fault"]]
    suppressed = end["counters"]["frames_suppressed"]
    assert end["took_effect"] is True and suppressed > 0
    fields = [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in end["counters"].items()]
    fields += [f"end_reason={end['end_reason']}", "took_effect=True", f"trigger={end['trigger']}"]
    for f in fields:
        assert f in w["detail"], (f, w["detail"])
    text = hil("review", str(path)).stdout
    assert f"frames_suppressed={suppressed:g}" in text and "frames_suppressed=0," not in text
    [row] = [c for c in data["checks"] if c["name"] == "fault_took_effect"]
    assert row["passed"] and row["detail"].startswith("1 of 1 took effect"), row
    assert row["unit"] == "faults without effect"


@pytest.mark.timeout(120)
def test_review_fault_detail_is_not_cut(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """#18 item 4: a long fault state (many counters) is shown whole in --json and in the table; it was
    cut at 160 characters, mid-word."""
    from hil.record import Recorder, topics

    counters = {f"counter_number_{i}": float(i + 1) for i in range(12)}
    path = tmp_path / "faults.mcap"
    with Recorder(path, 1_700_000_000_000_000_000) as rec:
        rec.register_json(topics.FAULT_STATE, *topics.JSON_TOPICS[topics.FAULT_STATE])
        for t_us, event in ((100_000, "start"), (900_000, "end")):
            rec.write_json(
                topics.FAULT_STATE,
                t_us,
                {
                    "event": event,
                    "t_s": t_us / 1e6,
                    "fault": "f",
                    "target": "mocap",
                    "type": "off",
                    "counters": counters if event == "end" else {},
                    "took_effect": event == "end",
                },
            )
    _, data = review_json(capsys, path)
    [w] = data["faults"]["windows"]
    whole = ", ".join(f"{k}={v:g}" for k, v in counters.items())
    assert len(w["detail"]) > 160 and whole in w["detail"] and w["detail"].endswith("took_effect=True")
    assert [e["detail"] for e in data["faults"]["events"]][-1] == w["detail"]
    text = hil("review", str(path)).stdout
    assert "counter_number_11=12" in text and "took_effect=True" in text


@pytest.mark.timeout(120)
def test_review_shows_real_time_timing_histograms(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """/link/timing (a real-time or serial-link run, #14): review gives answer latency and step lateness
    as p50 / p99 / max and histograms, counted from the per-tick rows; a run without it shows none."""
    from hil.record import Recorder, topics

    rng = np.random.default_rng(14)
    latency_us = rng.gamma(2.0, 600.0, 400)  # ~1.2 ms typical, a tail to several ms
    lateness_us = rng.normal(50.0, 400.0, 400)  # early (< 0) and late steps
    path = tmp_path / "rt.mcap"
    with Recorder(path, 1_700_000_000_000_000_000) as rec:
        rec.register_json(topics.LINK_TIMING, *topics.LINK_TOPICS[topics.LINK_TIMING])
        for i in range(400):
            rec.write_json(
                topics.LINK_TIMING,
                10_000 * (i + 1),
                {
                    "tick_ms": 10 * i,
                    "step_lateness_us": float(lateness_us[i]),
                    "answer_latency_us": None if i == 0 else float(latency_us[i]),  # first tick: none yet
                    "tx_bytes": 0,
                    "budget_bytes": None,
                    "utilisation": None,
                    "rx_bad": 0,
                    "rx_refused": 0,
                    "tx_over_budget": 0,
                },
            )
    _, data = review_json(capsys, path)
    lat, late = data["timing"]["answer_latency"], data["timing"]["step_lateness"]
    assert lat["ticks"] == 399 and sum(lat["counts"]) == 399 and late["ticks"] == sum(late["counts"]) == 400
    assert lat["p99"] == pytest.approx(np.percentile(latency_us[1:], 99) / 1e3)
    assert lat["max"] == pytest.approx(latency_us[1:].max() / 1e3)
    assert late["counts"][0] == int(np.sum(lateness_us < 0))  # the first bin: steps ahead of the clock
    i = lat["edges"].index(1) - 1  # the bin [0.5, 1) ms
    assert lat["counts"][i] == int(np.sum((latency_us[1:] >= 500) & (latency_us[1:] < 1000)))
    capsys.readouterr()
    cli.main(["review", str(path)])
    text = capsys.readouterr().out
    assert "controller answer latency" in text and "399 ticks" in text and "plant step lateness" in text
    assert f"p99 {lat['p99']:.3g}" in text and "#" * 40 in text
    # a recording without /link/timing (lockstep over UDP): no timing section
    empty = tmp_path / "lockstep.mcap"
    with Recorder(empty, 1_700_000_000_000_000_000) as rec:
        rec.register_json(topics.TRUTH_STATE, *topics.JSON_TOPICS[topics.TRUTH_STATE])
        rec.write_json(topics.TRUTH_STATE, 0, {"pos": [0, 0, 1]})
    _, data = review_json(capsys, empty)
    assert data["timing"] == {}
