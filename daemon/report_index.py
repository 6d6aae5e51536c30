"""Report folders that never overwrite each other, and the static ``index.html`` that shows them.

A report folder (``scorbotctl simulate|report|compare --report DIR``) holds one subfolder per
report, named after what it shows (``dhp-nominal-seed0``, ``pd-mnn-dhp-realism-seeds0-9``); a
second report of the same name gets ``-2``, ``-3``, ... (the folder is created exclusively, as
run directories are), so a second report into the same folder never replaces the first one's
Figs. 15-16 or ``indices.csv``.  Each subfolder has ``report.json`` (title, command line, time,
files); ``DIR/index.html`` is rebuilt from all of them after every report and shows every figure
and table with the command line that made it.  It needs no server and loads nothing from outside.
"""
from __future__ import annotations

import datetime as _dt
import html
import json
import re
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from controller.indices import INDEX_NAMES, INDEX_UNITS, QualityIndices
from daemon.report_tables import IndexSummary, index_rows

MANIFEST = "report.json"
INDEX_HTML = "index.html"
MAX_SAME_NAME = 1000


def report_name(controllers: Sequence[str], *, realism: bool | None, seeds: Sequence[int] = (),
                plant: str | None = None) -> str:
    """A file-system-safe name for a report: ``pd-mnn-dhp-realism-plant-heavy-seeds0-9``."""
    parts = ["-".join(controllers)]
    if realism is not None:
        parts.append("realism" if realism else "nominal")
    if plant:
        parts.append(f"plant-{plant}")
    s = list(seeds)
    if len(s) == 1:
        parts.append(f"seed{s[0]}")
    elif s and s == list(range(s[0], s[0] + len(s))):
        parts.append(f"seeds{s[0]}-{s[-1]}")
    elif s:
        parts.append("seeds" + "_".join(str(v) for v in s[:8]) + ("_more" if len(s) > 8 else ""))
    return re.sub(r"[^A-Za-z0-9._-]+", "_", "-".join(parts))[:120]


def claim_report_dir(root: Path, name: str) -> Path:
    """Create and return ``root/name``, or ``root/name-2``, ... if taken (never an existing folder).

    Raises:
        OSError: ``root`` cannot be created, or every candidate name is taken.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for n in range(1, MAX_SAME_NAME + 1):
        cand = root / (name if n == 1 else f"{name}-{n}")
        try:
            cand.mkdir()
        except FileExistsError:
            continue
        return cand
    raise OSError(f"{root}: {MAX_SAME_NAME} reports named {name!r} already; choose another folder")


def command_line(argv: Sequence[str]) -> str:
    """The command as a person would retype it (``scorbotctl`` and its arguments, shell-quoted)."""
    return "scorbotctl " + " ".join(shlex.quote(a) for a in argv)


def write_manifest(report_dir: Path, *, title: str, command: str, files: Sequence[Path],
                   indices: Mapping[str, QualityIndices | IndexSummary], context: str = "",
                   extra: Mapping[str, Any] | None = None) -> Path:
    """``report.json`` of one report: what :func:`write_index_html` shows."""
    doc = {"title": title, "command": command, "context": context,
           "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
           "files": [Path(f).name for f in files], "rows": index_rows(indices), **(extra or {})}
    path = Path(report_dir) / MANIFEST
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def read_manifests(root: Path) -> list[tuple[Path, dict[str, Any]]]:
    """(folder, manifest) of every report under ``root``, oldest first; unreadable ones are skipped
    (a folder somebody else put there is not ours to show)."""
    found = []
    for path in sorted(Path(root).glob(f"*/{MANIFEST}")):
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue
        if isinstance(doc, dict) and isinstance(doc.get("files"), list):
            found.append((path.parent, doc))
    return sorted(found, key=lambda item: (str(item[1].get("created_utc", "")), item[0].name))


def write_index_html(root: Path) -> Path:
    """Rebuild ``root/index.html`` from every report's manifest (the folder's table of contents)."""
    root = Path(root)
    reports = read_manifests(root)
    body = [f"<h1>scorbot-dhp reports in {_e(str(root))}</h1>",
            f"<p>{len(reports)} report(s), oldest first. Each shows the command line that made it.</p>", "<ul>"]
    body += [f'<li><a href="#{_e(d.name)}">{_e(d.name)}</a>: {_e(str(m.get("title", "")))}</li>' for d, m in reports]
    body.append("</ul>")
    for folder, doc in reports:
        body.append(f'<section id="{_e(folder.name)}"><h2>{_e(folder.name)}: {_e(str(doc.get("title", "")))}</h2>')
        body.append(f"<p>made {_e(str(doc.get('created_utc', '?')))}"
                    + (f", {_e(str(doc['context']))}" if doc.get("context") else "") + "</p>")
        body.append(f"<pre>{_e(str(doc.get('command', '')))}</pre>")
        rows = doc.get("rows") or []
        if rows:
            body.append(_rows_table(rows))
        files = [str(f) for f in doc["files"]]
        body.append("<p>tables: " + ", ".join(f'<a href="{_e(folder.name)}/{_e(f)}">{_e(f)}</a>'
                                               for f in files if not f.endswith(".png")) + "</p>")
        for f in files:
            if f.endswith(".png"):
                src = f"{folder.name}/{f}"
                body.append(f'<figure><a href="{_e(src)}"><img src="{_e(src)}" alt="{_e(f)}" loading="lazy"></a>'
                            f"<figcaption>{_e(f)}</figcaption></figure>")
        body.append("</section>")
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>scorbot-dhp reports</title>"
            "<style>body{font-family:sans-serif;max-width:1400px;margin:auto;padding:1em}"
            "img{max-width:100%;border:1px solid #ccc}pre{background:#f4f4f4;padding:.5em;white-space:pre-wrap}"
            "table{border-collapse:collapse;font-size:90%;margin:.5em 0}td,th{border:1px solid #bbb;padding:2px 6px;"
            "text-align:right}th:first-child,td:first-child{text-align:left}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")
    path = root / INDEX_HTML
    tmp = root / f".{INDEX_HTML}.tmp"
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(path)          # a reader never sees half a page
    return path


def _rows_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The 12 indices per controller: one row per controller, median (and range when several seeds)."""
    by_ctrl: dict[str, dict[tuple[str, int], Mapping[str, Any]]] = {}
    for r in rows:
        by_ctrl.setdefault(str(r["controller"]), {})[(str(r["index"]), int(r["joint"]))] = r
    head = "".join(f"<th>{_e(i)}{j} [{_e(INDEX_UNITS[i])}]</th>" for i in INDEX_NAMES for j in (1, 2, 3))
    out = [f"<table><tr><th>controller</th>{head}</tr>"]
    for ctrl, cells in by_ctrl.items():
        seeds = max(int(c.get("seeds") or 1) for c in cells.values())
        tds = []
        for i in INDEX_NAMES:
            for j in (1, 2, 3):
                c = cells.get((i, j))
                if c is None:
                    tds.append("<td></td>")
                    continue
                text = f"{c['ours']:.4g}" + (f"<br><small>[{c['min']:.3g}, {c['max']:.3g}]</small>" if seeds > 1 else "")
                tds.append(f"<td>{text}</td>")
        label = ctrl.upper() + (f" (median of {seeds} seeds)" if seeds > 1 else "")
        out.append(f"<tr><td>{_e(label)}</td>{''.join(tds)}</tr>")
        if cells.get(("e_max", 1), {}).get("table1") is not None:
            ref = "".join(f"<td>{cells[(i, j)]['table1']:.4g}</td>" for i in INDEX_NAMES for j in (1, 2, 3))
            out.append(f"<tr><td>{_e(ctrl.upper())} Table 1</td>{ref}</tr>")
    out.append("</table>")
    return "".join(out)


def _e(text: str) -> str:
    return html.escape(text, quote=True)


def publish_report(root: Path, name: str, runs: Mapping[str, Any], *, geometry: Any, title: str, command: str,
                   context: Any = None, seed_indices: Mapping[str, IndexSummary] | None = None,
                   extra: Mapping[str, Any] | None = None) -> tuple[Path, list[Path]]:
    """One report into its own new subfolder of ``root`` (:func:`claim_report_dir`), its manifest,
    and ``root/index.html`` rebuilt.  Returns (the report's folder, the files written, manifest
    and index last).  ``runs``, ``geometry``, ``context`` and ``seed_indices`` as for
    :func:`daemon.report.write_report`.

    Raises:
        ImportError: matplotlib is missing.  ValueError: a run's data cannot be plotted.
        OSError: the folder cannot be written.
    """
    from daemon.report import ReportContext, write_report

    ctx = context or ReportContext()
    folder = claim_report_dir(root, name)
    try:
        files = write_report(folder, runs, geometry=geometry, title=title, context=ctx, seed_indices=seed_indices)
    except BaseException:
        for f in folder.iterdir():      # nothing half-written stays behind under the claimed name
            f.unlink()
        folder.rmdir()
        raise
    indices = seed_indices if seed_indices is not None else {n: r.indices for n, r in runs.items()}
    extra = {**(extra or {}), "settings_changed": dict(ctx.settings_changed)}   # {}: the article's settings
    files.append(write_manifest(folder, title=title, command=command, files=files, indices=indices,
                                context=ctx.describe(all_seeds=True), extra=extra))
    files.append(write_index_html(root))
    return folder, files
