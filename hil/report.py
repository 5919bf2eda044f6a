"""``hil report DIR``: one static HTML page for a directory of recordings (a suite run).

For every ``*.mcap`` (and ``*.mcap.partial`` left by a crash) in DIR: the verdict, the file's status,
the check table, the fault windows and the figures of :mod:`hil.plots`. The figures are written as
PNG files next to the page (``report_files/<recording>/``), or embedded as base64 with ``--inline``
so that the page is a single file. A file that cannot be read is listed with its error.
"""

from __future__ import annotations

import argparse
import base64
import html
from pathlib import Path
from typing import Any

from rich.console import Console

from hil import plots
from hil.record import RecordingError
from hil.record.reader import load
from hil.review import review_data

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px;color:#222}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}
th{background:#f2f2f2}.pass{color:#187a2f;font-weight:600}.fail{color:#b3261e;font-weight:600}
.warn{color:#a15c00}img{max-width:100%;border:1px solid #ddd;margin:.4em 0}section{margin-top:2.5em}
code{background:#f5f5f5;padding:0 3px}
"""


def recordings(directory: Path) -> list[Path]:
    """Recordings in ``directory`` (not recursive), finished ones and ``.partial`` files, sorted."""
    return sorted([*directory.glob("*.mcap"), *directory.glob("*.mcap.partial")])


def _esc(v: Any) -> str:
    return html.escape("" if v is None else str(v))


def _verdict_html(v: dict[str, Any] | None) -> str:
    if v is None:
        return '<span class="fail">NO VERDICT</span>'
    cls, word = ("pass", "PASS") if v.get("passed") else ("fail", "FAIL")
    return f'<span class="{cls}">{word}</span>'


def _value(v: Any, unit: str) -> str:
    if isinstance(v, int | float) and not isinstance(v, bool):
        return _esc(f"{v:.4g} {unit}".strip())
    return _esc(v)


def _img(path: Path, page_dir: Path, inline: bool) -> str:
    if inline:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        return f'<img alt="{_esc(path.stem)}" src="data:image/png;base64,{data}">'
    return f'<img alt="{_esc(path.stem)}" src="{_esc(path.relative_to(page_dir).as_posix())}">'


def _section(
    data: dict[str, Any], figures: dict[str, Path], page_dir: Path, inline: bool, anchor: str
) -> str:
    meta = data["metadata"].get("run", {})
    parts = [
        f'<section id="{anchor}"><h2>{_esc(meta.get("scenario", Path(data["file"]).name))} '
        f"(seed {_esc(meta.get('seed', '?'))}) {_verdict_html(data['verdict'])}</h2>",
        f"<p><code>{_esc(data['file'])}</code><br>",
        f'<span class="{"" if data["finished"] and data["indexed"] and not data["recovered"] else "warn"}">{_esc(data["status"])}</span></p>',
    ]
    if data["verdict"] is not None:
        parts.append(f"<p>verdict: {_esc(data['verdict'].get('reason', ''))}</p>")
    if data["checks"]:
        parts.append(
            "<table><tr><th>check</th><th>measured</th><th>bound</th><th>result</th><th>detail</th></tr>"
        )
        for c in data["checks"]:
            unit = str(c.get("unit", ""))
            ok = c.get("passed")
            res = '<span class="pass">PASS</span>' if ok else '<span class="fail">FAIL</span>'
            parts.append(
                f"<tr><td>{_esc(c.get('name'))}</td><td>{_value(c.get('measured'), unit)}</td>"
                f"<td>{_value(c.get('bound'), unit)}</td><td>{res}</td><td>{_esc(c.get('detail', ''))}</td></tr>"
            )
        parts.append("</table>")
    else:
        parts.append("<p>no checks recorded</p>")
    windows = data["faults"]["windows"]
    if windows:
        parts.append("<table><tr><th>fault</th><th>start s</th><th>end s</th><th>detail</th></tr>")
        for w in windows:
            end = "still active" if w["end_s"] is None else f"{w['end_s']:.3f}"
            parts.append(
                f"<tr><td>{_esc(w['fault'])}</td><td>{w['start_s']:.3f}</td><td>{end}</td>"
                f"<td>{_esc(w['detail'])}</td></tr>"
            )
        parts.append("</table>")
    elif data["faults"]["recorded"]:
        parts.append("<p>faults: none active</p>")
    parts.extend(_img(p, page_dir, inline) for p in figures.values())
    parts.append("</section>")
    return "\n".join(parts)


def build_report(
    directory: Path, out: Path | None = None, inline: bool = False
) -> tuple[Path, list[dict[str, Any]]]:
    """Write the HTML page; returns (page path, one summary row per recording)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise RecordingError(f"{directory}: not a directory of recordings")
    files = recordings(directory)
    if not files:
        raise RecordingError(f"{directory}: no .mcap recordings in it")
    page = Path(out) if out is not None else directory / "report.html"
    page_dir = page.parent
    fig_root = page_dir / "report_files"
    rows: list[dict[str, Any]] = []
    sections: list[str] = []
    for i, f in enumerate(files):
        anchor = f"run{i}"
        try:
            run = load(f)
        except RecordingError as e:
            rows.append({"file": str(f), "anchor": anchor, "error": str(e), "verdict": None})
            sections.append(
                f'<section id="{anchor}"><h2>{_esc(f.name)}</h2><p class="fail">{_esc(e)}</p></section>'
            )
            continue
        data = review_data(run)
        figures = plots.run_figures(run, fig_root / f.name.replace(".", "_"))
        sections.append(_section(data, figures, page_dir, inline, anchor))
        if inline:
            for p in figures.values():
                p.unlink(missing_ok=True)
        meta = data["metadata"].get("run", {})
        rows.append(
            {
                "file": str(f),
                "anchor": anchor,
                "scenario": meta.get("scenario", ""),
                "seed": meta.get("seed", ""),
                "status": data["status"],
                "verdict": data["verdict"],
                "failed_checks": [c.get("name") for c in data["checks"] if c.get("passed") is False],
            }
        )
    if inline and fig_root.exists():
        for d in sorted(fig_root.glob("*"), reverse=True):
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
        if not any(fig_root.iterdir()):
            fig_root.rmdir()
    n_pass = sum(1 for r in rows if r["verdict"] and r["verdict"].get("passed"))
    summary = [
        "<table><tr><th>recording</th><th>scenario</th><th>seed</th><th>verdict</th><th>reason</th></tr>"
    ]
    for r in rows:
        reason = r.get("error") or (r["verdict"] or {}).get("reason", r.get("status", ""))
        summary.append(
            f'<tr><td><a href="#{r["anchor"]}">{_esc(Path(r["file"]).name)}</a></td><td>{_esc(r.get("scenario"))}</td>'
            f"<td>{_esc(r.get('seed'))}</td><td>{_verdict_html(r['verdict'])}</td><td>{_esc(reason)}</td></tr>"
        )
    summary.append("</table>")
    doc = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>aerial-hil report: {_esc(directory)}</title>"
        f"<style>{_CSS}</style></head><body><h1>aerial-hil report</h1>"
        f"<p><code>{_esc(directory.resolve())}</code>: {len(rows)} recordings, {n_pass} passed, "
        f"{len(rows) - n_pass} not.</p>" + "\n".join(summary) + "\n".join(sections) + "</body></html>\n"
    )
    page_dir.mkdir(parents=True, exist_ok=True)
    page.write_text(doc)
    return page, rows


def cmd_report(args: argparse.Namespace, console: Console) -> int:
    """``hil report``: write the page; exit 0 when every recording passed, else 1."""
    page, rows = build_report(Path(args.directory), Path(args.out) if args.out else None, args.inline)
    n_pass = sum(1 for r in rows if r["verdict"] and r["verdict"].get("passed"))
    console.print(
        f"report: {page} ({len(rows)} recordings, {n_pass} passed)", highlight=False, soft_wrap=True
    )
    return 0 if n_pass == len(rows) else 1


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``hil report`` to the CLI."""
    p = sub.add_parser("report", help="one static HTML page for a directory of recordings")
    p.add_argument("directory")
    p.add_argument("--out", metavar="FILE", help="page path (default DIR/report.html)")
    p.add_argument("--inline", action="store_true", help="embed the figures (base64) instead of PNG files")
    p.set_defaults(func=cmd_report)
