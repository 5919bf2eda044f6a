"""``hil campaign report DIR``: the failure envelope of a campaign as one static HTML page and PNGs.

From ``results.parquet``: the failure rate against each parameter with Wilson 95 % intervals, a heat map
for each pair of parameters, the boundary where the verdict changes (adjacent bins whose failure rate
crosses one half), and the failing runs grouped by the check that failed. ``summary.json`` and
``summary.md`` beside the page hold the same numbers for scripts and docs. matplotlib is imported only here.
"""

from __future__ import annotations

import html
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hil.campaign.store import Store
from hil.errors import InputError

__all__ = ["envelope", "markdown", "wilson", "write_report"]

Z95 = 1.959964


def wilson(failures: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (failures of n), as (low, high)."""
    if n == 0:
        return 0.0, 1.0
    p = failures / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def _numeric_params(rows: list[dict[str, Any]]) -> list[str]:
    names = sorted({k for r in rows for k in r if k.startswith("param.")})
    out = []
    for k in names:
        vals = [r.get(k) for r in rows]
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals) and len(set(vals)) > 1:
            out.append(k)
    return out


def _edges(values: np.ndarray, bins: int) -> np.ndarray:
    uniq = np.unique(values)
    if len(uniq) <= bins:  # a grid or a list: one bin per value
        mids = (uniq[1:] + uniq[:-1]) / 2
        return np.concatenate([[uniq[0] - 1e-9], mids, [uniq[-1] + 1e-9]])
    return np.linspace(values.min(), values.max() + 1e-12, bins + 1)


def envelope(rows: list[dict[str, Any]], bins: int = 8) -> dict[str, Any]:
    """The numbers of the report: per parameter bins (n, failures, rate, Wilson), boundaries, checks."""
    failed = np.array([not r["passed"] for r in rows], bool)
    params = _numeric_params(rows)
    per: dict[str, Any] = {}
    for k in params:
        v = np.array([float(r[k]) for r in rows])
        e = _edges(v, bins)
        idx = np.clip(np.searchsorted(e, v, side="right") - 1, 0, len(e) - 2)
        rows_k: list[dict[str, Any]] = []
        for b in range(len(e) - 1):
            sel = idx == b
            n, f = int(sel.sum()), int(failed[sel].sum())
            lo, hi = wilson(f, n)
            rows_k.append(
                {
                    "low": float(e[b]),
                    "high": float(e[b + 1]),
                    "n": n,
                    "failures": f,
                    "rate": f / n if n else math.nan,
                    "wilson": [lo, hi],
                }
            )
        boundary = [  # a seed has no order: no boundary along it
            {"between": [a["low"], b["high"]], "rate": [a["rate"], b["rate"]]}
            for a, b in itertools.pairwise([x for x in rows_k if x["n"]])
            if (a["rate"] < 0.5) != (b["rate"] < 0.5) and k != "param.seed"
        ]
        per[k.removeprefix("param.")] = {"bins": rows_k, "boundary": boundary}
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if not r["passed"]:
            groups.setdefault(r.get("failed_check") or "run_error", []).append(r)
    by_check = {}
    for name, rs in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        ranges = {k.removeprefix("param."): [min(r[k] for r in rs), max(r[k] for r in rs)] for k in params}
        by_check[name] = {"count": len(rs), "param_ranges": ranges, "runs": [r["run_id"] for r in rs]}
    # Which check fails first: every check that failed in any run (not only the first in the list).
    check_fail = {}
    for k in sorted({k for r in rows for k in r if k.startswith("passed.")}):
        n = sum(1 for r in rows if r.get(k) is False)
        if n:
            check_fail[k.removeprefix("passed.")] = n
    return {
        "runs": len(rows),
        "failures": int(failed.sum()),
        "failure_rate": float(failed.mean()) if len(rows) else math.nan,
        "failure_wilson": list(wilson(int(failed.sum()), len(rows))),
        "wall_time_s_total": float(sum(r.get("wall_time_s") or 0.0 for r in rows)),
        "parameters": per,
        "by_failed_check": by_check,
        "check_failures": check_fail,
    }


def _plots(rows: list[dict[str, Any]], env: dict[str, Any], outdir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pngs = []
    failed = np.array([not r["passed"] for r in rows], bool)
    for name, d in env["parameters"].items():
        bs = [b for b in d["bins"] if b["n"]]
        x = [(b["low"] + b["high"]) / 2 for b in bs]
        y = [b["rate"] for b in bs]
        err = [
            [max(0.0, b["rate"] - b["wilson"][0]) for b in bs],
            [max(0.0, b["wilson"][1] - b["rate"]) for b in bs],
        ]
        fig, ax = plt.subplots(figsize=(5, 3.2))
        ax.errorbar(x, y, yerr=err, fmt="o-", capsize=3)
        ax.set_xlabel(name)
        ax.set_ylabel("failure rate (Wilson 95 %)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = outdir / f"rate_{_slug(name)}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        pngs.append(p)
    names = [n for n in env["parameters"] if n != "seed"] or list(env["parameters"])
    for a, b in itertools.combinations(names, 2):
        va = np.array([float(r[f"param.{a}"]) for r in rows])
        vb = np.array([float(r[f"param.{b}"]) for r in rows])
        ea, eb = _edges(va, 6), _edges(vb, 6)
        n, _, _ = np.histogram2d(va, vb, [ea, eb])
        f, _, _ = np.histogram2d(va[failed], vb[failed], [ea, eb])
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.where(n > 0, f / n, np.nan)
        fig, ax = plt.subplots(figsize=(5, 4))
        m = ax.pcolormesh(ea, eb, rate.T, cmap="RdYlGn_r", vmin=0, vmax=1, shading="flat")
        fig.colorbar(m, ax=ax, label="failure rate")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        fig.tight_layout()
        p = outdir / f"heat_{_slug(a)}__{_slug(b)}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        pngs.append(p)
    return pngs


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in s)


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else html.escape(str(v))


def markdown(env: dict[str, Any]) -> str:
    """The envelope as Markdown tables (what docs/campaigns.md quotes)."""
    lo, hi = env["failure_wilson"]
    out = [
        f"{env['runs']} runs, {env['failures']} failed (rate {env['failure_rate']:.3f}, Wilson 95 % {lo:.3f}-{hi:.3f}).",
        "",
    ]
    for name, d in env["parameters"].items():
        if name == "seed":
            continue
        out += [
            f"`{name}`:",
            "",
            "| bin | runs | failed | rate | Wilson 95 % |",
            "| --- | --- | --- | --- | --- |",
        ]
        for b in d["bins"]:
            if b["n"]:
                w = b["wilson"]
                out.append(
                    f"| {b['low']:.3g}-{b['high']:.3g} | {b['n']} | {b['failures']} | {b['rate']:.2f} | {w[0]:.2f}-{w[1]:.2f} |"
                )
        if d["boundary"]:
            out.append("")
            out.append(
                "verdict changes (rate crosses 0.5): "
                + "; ".join(f"{x['between'][0]:.3g}-{x['between'][1]:.3g}" for x in d["boundary"])
            )
        out.append("")
    out += ["| first failing check | runs | parameter ranges of those runs |", "| --- | --- | --- |"]
    for c, g in env["by_failed_check"].items():
        ranges = ", ".join(
            f"{k} {_fmt(v[0])}-{_fmt(v[1])}" for k, v in g["param_ranges"].items() if k != "seed"
        )
        out.append(f"| {c} | {g['count']} | {ranges} |")
    out += [
        "",
        "Runs in which each check failed (any position): "
        + ", ".join(f"{k} {v}" for k, v in env["check_failures"].items()),
    ]
    return "\n".join(out) + "\n"


def write_report(directory: Path, out: Path | None = None) -> Path:
    """Write ``DIR/report/index.html`` (or ``out``), its PNGs and ``summary.json``; return the page."""
    store = Store(directory)
    if not store.runs_dir.is_dir() or not store.done_keys():
        raise InputError(f"{directory}: no finished runs (expected a campaign directory with runs/*.json)")
    rows = store.table()
    env = envelope(rows)
    page = out or directory / "report" / "index.html"
    page.parent.mkdir(parents=True, exist_ok=True)
    (page.parent / "summary.json").write_text(json.dumps(env, indent=1))
    (page.parent / "summary.md").write_text(markdown(env))
    pngs = _plots(rows, env, page.parent)
    meta = (
        json.loads((directory / "campaign.json").read_text())
        if (directory / "campaign.json").exists()
        else {}
    )
    name = meta.get("campaign", {}).get("name", directory.name)
    css = (
        "body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px;color:#222}"
        "table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccc;padding:3px 8px}"
        "th{background:#f2f2f2}img{max-width:48%;border:1px solid #ddd;margin:.3em}"
    )
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>campaign {html.escape(name)}</title>"
        f"<style>{css}</style></head><body><h1>campaign {html.escape(name)}</h1>",
        f"<p>{env['runs']} runs, {env['failures']} failed (rate {env['failure_rate']:.3f}, Wilson 95 % "
        f"{env['failure_wilson'][0]:.3f}-{env['failure_wilson'][1]:.3f}).</p>",
        "<h2>Failure rate against each parameter</h2>",
    ]
    for pname, d in env["parameters"].items():
        parts.append(
            f"<h3>{html.escape(pname)}</h3><table><tr><th>bin</th><th>runs</th><th>failed</th><th>rate</th><th>Wilson 95 %</th></tr>"
        )
        for b in d["bins"]:
            if b["n"]:
                parts.append(
                    f"<tr><td>{b['low']:.4g} - {b['high']:.4g}</td><td>{b['n']}</td><td>{b['failures']}</td>"
                    f"<td>{b['rate']:.3f}</td><td>{b['wilson'][0]:.3f} - {b['wilson'][1]:.3f}</td></tr>"
                )
        parts.append("</table>")
        if d["boundary"]:
            parts.append(
                "<p>verdict changes (failure rate crosses 0.5): "
                + "; ".join(f"between {x['between'][0]:.4g} and {x['between'][1]:.4g}" for x in d["boundary"])
                + "</p>"
            )
        else:
            parts.append("<p>no bin boundary where the failure rate crosses 0.5</p>")
    parts.append(
        "<h2>Failing runs by the check that failed</h2><table><tr><th>check</th><th>runs</th><th>parameter ranges</th><th>run ids</th></tr>"
    )
    for c, g in env["by_failed_check"].items():
        ranges = ", ".join(
            f"{html.escape(k)} {_fmt(v[0])}-{_fmt(v[1])}" for k, v in g["param_ranges"].items()
        )
        ids = " ".join(g["runs"][:8]) + (" ..." if len(g["runs"]) > 8 else "")
        parts.append(
            f"<tr><td>{html.escape(c)}</td><td>{g['count']}</td><td>{ranges}</td><td><code>{ids}</code></td></tr>"
        )
    parts.append("</table><h2>Figures</h2>")
    for p in pngs:
        parts.append(f"<img alt='{html.escape(p.stem)}' src='{html.escape(p.name)}'>")
    parts.append("</body></html>")
    page.write_text("\n".join(parts))
    return page
