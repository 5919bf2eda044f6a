"""Explicit hybrid MPC: a small-horizon (N = 2) table built here agrees with fresh online solves;
Algorithm 1 and the index agree; corrupt or mismatched tables are refused with a clear error."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from controllers.base import ControlInput, Reference
from controllers.hybrid.automaton import Mode
from controllers.hybrid.bench_explicit import verify_explicit
from controllers.hybrid.controller import HybridOnline
from controllers.hybrid.explicit import BuildOptions, HybridExplicit, sample_envelope, table_traversal
from controllers.hybrid.lookup_kernel import STATUS_OFF_MANIFOLD, run
from controllers.hybrid.mpc import build_specs
from controllers.hybrid.tables import (
    TableError,
    build_main,
    build_tables,
    default_table_path,
    filters_path,
    header_path,
    load_tables,
)
from controllers.model import VehicleModel

N = 2
MODEL = VehicleModel.from_mapping({"N": N})


@pytest.fixture(scope="module")
def table(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tables") / f"hybrid_explicit_N{N}.npz.zst"
    build_tables(out, MODEL, None, N, BuildOptions(n_check=300, max_rounds=5), workers=2, command="test")
    return out


@pytest.mark.timeout(300)
def test_explicit_equals_online_on_random_states(table: Path) -> None:
    res = verify_explicit(1000, seed=11, model=MODEL, table_path=table)
    for sub in ("lon", "lat", "alt"):
        r = res[sub]
        assert r["compared"] == 1000, r  # drawn past the states the table cannot answer
        assert r["off_manifold"] + r["no_region"] <= 50, r  # those: online fallback
        assert r["sampled"] == 1000 + r["off_manifold"] + r["no_region"]
        assert r["exact_over_tol"] == 0, r  # |u_explicit - u_exact| <= 1e-6 on every in-domain state
        assert r["exact_max_du"] < 1e-6
        assert r["sequential_vs_indexed_differ"] == 0  # the index returns Algorithm 1's input


def test_algorithm1_out_of_domain_keeps_previous_input(table: Path) -> None:
    tables = load_tables(table, build_specs(MODEL))
    t = tables["lon"][Mode.FF]
    zeta = np.array(t.spec.hi) + 1.0  # outside the envelope box
    theta = np.zeros(t.T.shape[1])
    assert table_traversal(t, zeta, theta, 0.123) == (0.123, False, -1)
    # the compiled kernel: a v whose reference is off the table's manifold, and one on it with no region
    assert t.evaluate(t.v_c + 1.0, -1, 0.123)[1] == STATUS_OFF_MANIFOLD
    specs = build_specs(MODEL)
    x0, mref = sample_envelope(t.spec, MODEL, specs.config, N, np.random.default_rng(0))
    x0[0] = 5.0  # 5 m behind the wall: on the manifold, outside every region
    assert t.parameters(x0, mref) is not None
    assert t.evaluate(np.concatenate([x0, t.layout.vec(mref)]), -1, 0.123) == (0.123, 0, -1)


def test_warm_load_maps_the_packed_kernels(
    table: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A second load maps the tables and their packed kernels from the cache: equal to packing afresh."""
    monkeypatch.setenv("AERIAL_HIL_CACHE", str(tmp_path))
    load_tables(table, build_specs(MODEL))  # computes and stores
    tables = load_tables(table, build_specs(MODEL))
    for by_mode in tables.values():
        for t in by_mode.values():
            k = t.kernel()
            assert isinstance(k.F.base, np.memmap) and isinstance(t.Hc.base, np.memmap)
            t._kernel = None
            fresh = t.kernel()  # lookup_kernel.pack on the mapped table arrays
            for f in ("F", "I", "Hc", "law", "screen", "leaf_ids", "seq_index"):
                assert np.array_equal(getattr(k, f), getattr(fresh, f)), f
            assert k.hits.size == fresh.hits.size and (k.u_max, k.R_p) == (fresh.u_max, fresh.R_p)
            assert run(k, t.v_c, -1, 0.3) == run(fresh, t.v_c, -1, 0.3)


def test_controller_matches_online_at_hover(table: Path) -> None:
    ex = HybridExplicit(MODEL, table_path=str(table))
    on = HybridOnline(MODEL)
    assert ex.name == "hybrid-explicit"
    for k in range(5):
        inp = ControlInput(
            t=0.02 * k,
            x_lon=np.array([-0.8, 0.05, -0.01, 0.1]),
            x_lat=np.array([0.02, 0.0, 0.01, 0.0]),
            x_alt=np.array([-1.0, 0.05]),
            psi=0.0,
            contact=False,
            ref=Reference(x=-0.75, y=0.0, z=-1.0, vx=0.1),
        )
        a, b = ex.step(inp), on.step(inp)
        assert a.internals["out_of_domain"] == 0.0
        assert (
            abs(a.pitch - b.pitch) < 1e-6 and abs(a.roll - b.roll) < 1e-6 and abs(a.thrust - b.thrust) < 1e-6
        )


def test_corrupt_table_is_refused(table: Path, tmp_path: Path) -> None:
    bad = tmp_path / table.name
    shutil.copy(table, bad)
    shutil.copy(header_path(table), header_path(bad))
    data = bytearray(bad.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(TableError, match="checksum mismatch") as exc:
        HybridExplicit(MODEL, table_path=str(bad))
    assert str(bad) in str(exc.value) and "\n" not in str(exc.value)


def test_mismatched_problem_is_refused(table: Path, tmp_path: Path) -> None:
    with pytest.raises(TableError, match=r"model\.c_pitch") as exc:
        HybridExplicit(VehicleModel.from_mapping({"N": N, "c_pitch": 480.0}), table_path=str(table))
    assert str(table) in str(exc.value)
    with pytest.raises(TableError, match=r"N = 2, this controller has 3"):
        load_tables(table, build_specs(VehicleModel.from_mapping({"N": 3})))
    # a header edited to claim the current problem but with another fingerprint is refused too
    hdr = json.loads(header_path(table).read_text())
    hdr["fingerprint"] = "0" * 64
    other = tmp_path / table.name
    shutil.copy(table, other)
    header_path(other).write_text(json.dumps(hdr))
    with pytest.raises(TableError, match="fingerprint"):
        load_tables(other, build_specs(MODEL))
    with pytest.raises(TableError, match="missing"):
        load_tables(tmp_path / "nothing.npz.zst", build_specs(MODEL))


def _arrays(path: Path) -> dict[str, np.ndarray]:
    from controllers.hybrid.tables import _open

    npz = _open(path, path.read_bytes())
    return {k: npz[k] for k in npz.files}


@pytest.mark.timeout(300)
def test_rebuilt_partition_equals_a_full_build(
    table: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """hil-controller build --partition: a partition first cut short, then rebuilt with the file's build
    options, gives the file (regions, trees, filters) a fresh full build writes."""
    out = tmp_path / table.name
    shutil.copy(table, out)
    shutil.copy(header_path(table), header_path(out))
    shutil.copy(filters_path(table), filters_path(out))
    hdr = json.loads(header_path(table).read_text())
    assert "FF" in hdr["tables"]["lon/FF"]["sequences"] and len(hdr["tables"]["lon/FF"]["sequences"]) > 1
    argv = ["--out", str(out), "--workers", "2", "--partition", "lon/FF/FF^2"]
    assert build_main([*argv, "--max-seconds", "0.02"]) == 0
    assert build_main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    got = json.loads(lines[-1])
    assert got["partition"] == "lon/FF/FF^2" and got["complete"] is True
    assert (
        got["regions"] == hdr["tables"]["lon/FF"]["regions"][hdr["tables"]["lon/FF"]["sequences"].index("FF")]
    )
    fresh, rebuilt = _arrays(table), _arrays(out)
    assert sorted(fresh) == sorted(rebuilt)
    for k in fresh:
        assert np.array_equal(fresh[k], rebuilt[k]), k
    with np.load(filters_path(table)) as a, np.load(filters_path(out)) as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            if k != "table_sha256":
                assert np.array_equal(a[k], b[k]), k
        assert str(b["table_sha256"]) == json.loads(header_path(out).read_text())["sha256"]
    assert (
        json.loads(header_path(out).read_text())["tables"]["lon/FF"]["regions"]
        == hdr["tables"]["lon/FF"]["regions"]
    )
    load_tables(out, build_specs(MODEL))  # checksum and problem accepted
    # bad input: one line, exit 2
    for bad in ("lon/FF/PI^2", "lon/XX/FF^2", "lon/FF/FF^3", "lon/FF"):
        assert build_main(["--out", str(out), "--partition", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hil-controller build: "), err


@pytest.mark.timeout(300)
def test_shipped_tables_kernel_equals_algorithm1() -> None:
    """The shipped N = 10 tables: the compiled, tree-indexed lookup returns Algorithm 1's input and region
    (every region in order) on seeded envelope states of every table."""
    model = VehicleModel()
    specs = build_specs(model)
    tables = load_tables(default_table_path(model.N), specs)
    rng = np.random.default_rng(5)
    n_in = 0
    for sub, by_mode in tables.items():
        for mode, t in by_mode.items():
            for _ in range(25):
                x0, mref = sample_envelope(t.spec, model, specs.config, model.N, rng)
                par = t.parameters(x0, mref)
                assert par is not None
                u, status, r = t.evaluate(np.concatenate([x0, t.layout.vec(mref)]), -1, 0.5)
                u1, ok1, r1 = table_traversal(t, par[0], par[1], 0.5)
                assert (status == 1, r) == (ok1, r1), (sub, mode, x0)
                assert abs(u - u1) <= 1e-12, (sub, mode, x0)  # the same affine law, summed in another order
                n_in += int(status == 1)
    assert n_in >= 100  # most envelope states lie in some region


def test_shipped_table_has_every_partition_complete() -> None:
    """issue #17 "A complete table": no mode-sequence partition of the shipped file was cut off at its
    build budget, so the controller never solves a sequence online (n_partial_online stays 0)."""
    hdr = json.loads(header_path(default_table_path(VehicleModel().N)).read_text())
    cut = [
        f"{key} {seq}"
        for key, t in hdr["tables"].items()
        for seq, st in zip(t["sequences"], t["stats"], strict=True)
        if st.get("complete", 1.0) < 0.5
    ]
    assert not cut, cut
