"""The batch's outputs: ``library.json`` (machines), ``junit.xml`` (CI), ``report.html`` (people).

JUnit mapping: one ``<testsuite>`` per asset holding a ``bake`` testcase (``<failure>`` when the
asset failed) and one testcase per check row, mapped as ``parallax check --junit`` maps them
(``pipeline.check.report.junit_tree``).

``report.html`` is one self-contained page: thumbnails are ``data:`` URIs, the style and the
sorting script are inline, links are relative, so it opens from the file system without a
server. Clicking a column header sorts by it (again: reversed); ``report.html#sort=KEY`` or
``#sort=KEY:desc`` opens it sorted (KEY: a header's ``data-key``).
"""

from __future__ import annotations

import html
import json
import os
from datetime import UTC, datetime
from types import SimpleNamespace
from typing import Any
from urllib.parse import quote

LIBRARY_JSON = "library.json"
JUNIT_XML = "junit.xml"
REPORT_HTML = "report.html"
TOOL = "parallax batch"


def _junit_tree():
    """``pipeline.check.report.junit_tree``: the one place it is imported."""
    from pipeline.check.report import junit_tree

    return junit_tree


def write_text(path: str, text: str) -> None:
    """The check reports' atomic UTF-8 writer (one for every report)."""
    from pipeline.check.report import write_text as write

    write(path, text)


def totals(assets: list[dict[str, Any]]) -> dict[str, int]:
    """Counts per status, assets whose checks failed, and the exit code (1 if any failed)."""
    out = {"assets": len(assets), "baked": 0, "up-to-date": 0, "failed": 0, "check_failed": 0}
    for a in assets:
        out[a["status"]] += 1
        if a["status"] != "failed" and (a.get("check") or {}).get("exit_code", 0) != 0:
            out["check_failed"] += 1
    out["exit_code"] = 1 if out["failed"] or out["check_failed"] else 0
    return out


def library_document(run: dict[str, Any], library_path: str) -> dict[str, Any]:
    """The ``library.json`` document.

    Parameters
    ----------
    run : dict
        :func:`parallax.batch.run_batch`'s result.
    library_path : str

    Returns
    -------
    dict
        ``tool``, ``version``, ``library``, ``engine``, ``scheduler``, ``workers``,
        ``threads_per_bake``, ``memory_limit``, ``finished``, ``seconds``, ``totals``, ``cleaned``
        and ``assets``: per asset ``name``, ``status``, ``folder``, ``message``, ``inputs``
        (role -> path, sha256), ``key_sha256``, ``baked_at``, ``timings``, ``stats``, ``check``
        (exit code, counts, failed labels), ``worker``, ``thumbnails``.
    """
    from pipeline import __version__

    assets = []
    for a in run["assets"]:
        entry = {
            k: a.get(k)
            for k in ("name", "status", "message", "inputs", "key_sha256", "baked_at", "timings", "stats", "worker")
        }
        entry["folder"] = a["name"] if a["status"] != "failed" else None
        check = a.get("check")
        entry["check"] = None if check is None else {k: check[k] for k in ("exit_code", "counts", "failed", "seconds")}
        entry["thumbnails"] = sorted(a.get("thumbnails", {}))
        assets.append(entry)
    return {
        "tool": TOOL,
        "version": __version__,
        "library": library_path,
        **{k: run[k] for k in ("engine", "scheduler", "workers", "threads_per_bake", "memory_limit")},
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "seconds": round(run["seconds"], 3),
        "totals": totals(run["assets"]),
        "cleaned": run["cleaned"],
        "assets": assets,
    }


def junit_reports(assets: list[dict[str, Any]]) -> list[SimpleNamespace]:
    """Report-like objects for ``junit_tree``: per asset a ``bake`` row then its check rows."""
    reports = []
    for a in assets:
        status = "fail" if a["status"] == "failed" else "pass"
        message = (
            a["message"]
            if status == "fail"
            else (
                "up to date: inputs, options and versions unchanged, folder passes its hashes"
                if a["status"] == "up-to-date"
                else f"baked in {a['timings'].get('bake_s', 0):.2f} s"
            )
        )
        seconds = float(a["timings"].get("bake_s", a["timings"].get("total_s", 0.0)))
        advice = "fix the input named in the message" if status == "fail" else ""
        rows = [
            SimpleNamespace(
                name="bake",
                label="bake",
                status=status,
                message=message,
                measured="",
                threshold="",
                advice=advice,
                details={},
                seconds=seconds,
            )
        ]
        for r in (a.get("check") or {}).get("rows", []):
            rows.append(
                SimpleNamespace(
                    **{
                        k: r.get(k) or ("" if k != "details" else {})
                        for k in ("name", "label", "status", "message", "measured", "threshold", "advice", "details")
                    },
                    seconds=float(r.get("seconds") or 0.0),
                )
            )
        reports.append(SimpleNamespace(path=a["name"], results=rows, seconds=sum(r.seconds for r in rows)))
    return reports


def write_reports(run: dict[str, Any], out: str, library_path: str) -> dict[str, str]:
    """Write ``library.json``, ``junit.xml`` and ``report.html`` into ``out``; returns their paths."""
    import xml.etree.ElementTree as ET

    junit_tree = _junit_tree()
    doc = library_document(run, library_path)
    paths = {name: os.path.join(out, name) for name in (LIBRARY_JSON, JUNIT_XML, REPORT_HTML)}
    write_text(paths[LIBRARY_JSON], json.dumps(doc, indent=2, allow_nan=False) + "\n")
    tree = junit_tree(junit_reports(run["assets"]), tool=TOOL)
    ET.indent(tree)
    write_text(
        paths[JUNIT_XML],
        '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(tree.getroot(), encoding="unicode") + "\n",
    )
    write_text(paths[REPORT_HTML], report_html(doc, run["assets"]))
    return paths


# --------------------------------------------------------------------------------------------
# report.html
# --------------------------------------------------------------------------------------------

# (data-key, header, data-type): the sortable columns after the two thumbnails
COLUMNS = (
    ("name", "asset", "text"),
    ("status", "status", "text"),
    ("coverage", "coverage", "num"),
    ("miss_rate", "miss rate", "num"),
    ("height", "height range", "num"),
    ("check", "check", "text"),
    ("time", "bake s", "num"),
    ("message", "message", "text"),
)

STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.3em; margin: 0 0 .3em; }
.meta { color: #555; margin-bottom: 1em; }
table { border-collapse: collapse; }
th, td { border-bottom: 1px solid #ddd; padding: 4px 8px; text-align: left; vertical-align: middle; }
th, td.num, td.status { white-space: nowrap; }
th[data-type] { cursor: pointer; user-select: none; background: #f3f3f3; }
th[aria-sort="ascending"]::after { content: " \\25B2"; }
th[aria-sort="descending"]::after { content: " \\25BC"; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.thumb { padding: 2px; width: 128px; height: 128px; background: #111; color: #aaa; text-align: center; }
td.thumb img { display: block; image-rendering: auto; }
.baked { color: #11692f; } .up-to-date { color: #225; } .failed { color: #b00020; font-weight: 600; }
.pass { color: #11692f; } .fail { color: #b00020; font-weight: 600; }
td.message { max-width: 40em; font-size: 12px; color: #444; }
"""

SCRIPT = """
(function () {
  "use strict";
  var table = document.getElementById("assets");
  var body = table.tBodies[0];
  var headers = Array.prototype.slice.call(table.tHead.rows[0].cells);
  function value(row, index, type) {
    var cell = row.cells[index];
    var raw = cell.hasAttribute("data-sort") ? cell.getAttribute("data-sort") : cell.textContent;
    if (type !== "num") { return raw.toLowerCase(); }
    var x = parseFloat(raw);
    return isNaN(x) ? null : x;
  }
  function sortBy(index, descending) {
    var type = headers[index].getAttribute("data-type");
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = value(a, index, type), y = value(b, index, type);
      if (x === y) { return 0; }
      if (x === null) { return 1; }   // rows without a number go last either way
      if (y === null) { return -1; }
      return (x < y ? -1 : 1) * (descending ? -1 : 1);
    });
    rows.forEach(function (row) { body.appendChild(row); });
    headers.forEach(function (h, i) {
      if (h.hasAttribute("data-type")) {
        h.setAttribute("aria-sort", i === index ? (descending ? "descending" : "ascending") : "none");
      }
    });
  }
  headers.forEach(function (h, i) {
    if (h.hasAttribute("data-type")) {
      h.addEventListener("click", function () { sortBy(i, h.getAttribute("aria-sort") === "ascending"); });
    }
  });
  var m = /^#sort=([\\w-]+)(:desc)?$/.exec(window.location.hash);
  if (m) {
    var index = headers.findIndex(function (h) { return h.getAttribute("data-key") === m[1]; });
    if (index >= 0) { sortBy(index, Boolean(m[2])); }
  }
})();
"""


def _cell(text, sort=None, cls=None, raw=False):
    attrs = ""
    if sort is not None:
        attrs += f' data-sort="{html.escape(str(sort))}"'
    if cls:
        attrs += f' class="{cls}"'
    return f"<td{attrs}>{text if raw else html.escape(str(text))}</td>"


def _row(a, thumbs):
    name = a["name"]
    cells = []
    for label, alt in (("normal", "normal mapping"), ("pom", "parallax occlusion mapping")):
        if label in thumbs:
            cells.append(
                _cell(
                    f'<img src="data:image/png;base64,{thumbs[label]}" width="128" height="128" '
                    f'alt="{html.escape(name)}: {alt}">',
                    cls="thumb",
                    raw=True,
                )
            )
        else:
            cells.append(_cell("&mdash;", cls="thumb", raw=True))
    href = quote(name) + "/"
    link = (
        f'<a href="{href}">{html.escape(name)}</a> (<a href="{href}asset.json">asset.json</a>)'
        if a["status"] != "failed" or a.get("stats")
        else html.escape(name)
    )
    cells.append(_cell(link, sort=name, raw=True))
    cells.append(_cell(a["status"], cls=f"status {a['status']}"))
    st = a.get("stats") or {}
    if st:
        cells.append(_cell(f"{st['coverage']:.1%}", sort=st["coverage"], cls="num"))
        cells.append(_cell(f"{st['miss_rate']:.2%}", sort=st["miss_rate"], cls="num"))
        span = st["height_max"] - st["height_min"]
        cells.append(_cell(f"{st['height_min']:.4g} .. {st['height_max']:.4g}", sort=span, cls="num"))
    else:
        cells += [_cell("", sort="", cls="num") for _ in range(3)]
    check = a.get("check")
    if check is None:
        cells.append(_cell("not run", sort="~"))
    else:
        counts = check["counts"]
        ok = check["exit_code"] == 0
        word = "PASS" if ok else "FAIL"
        detail = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        failed = "" if ok else ": " + ", ".join(check["failed"][:6]) + ("..." if len(check["failed"]) > 6 else "")
        cells.append(
            _cell(
                f'<span class="{"pass" if ok else "fail"}">{word}</span> {html.escape(detail + failed)}',
                sort=f"{word} {detail}",
                raw=True,
            )
        )
    bake_s = (a.get("timings") or {}).get("bake_s")
    cells.append(_cell("" if bake_s is None else f"{bake_s:.2f}", sort="" if bake_s is None else bake_s, cls="num"))
    message = a.get("message") or a.get("thumbnail_message") or ""
    cells.append(_cell(message, cls="message"))
    return f'<tr id="asset-{html.escape(quote(name))}" data-status="{a["status"]}">' + "".join(cells) + "</tr>"


def report_html(doc: dict[str, Any], assets: list[dict[str, Any]]) -> str:
    """The page: a header with the run's facts and totals, then one row per asset.

    Parameters
    ----------
    doc : dict
        :func:`library_document`.
    assets : list of dict
        The run's asset results, each with ``thumbnails`` (label -> base64 PNG).

    Returns
    -------
    str
    """
    t = doc["totals"]
    heads = ["<th>normal</th>", "<th>pom</th>"] + [
        f'<th data-key="{key}" data-type="{kind}" aria-sort="none">{html.escape(title)}</th>'
        for key, title, kind in COLUMNS
    ]
    rows = "\n".join(_row(a, a.get("thumbnails") or {}) for a in assets)
    verdict = "OK" if t["exit_code"] == 0 else "FAILED"
    meta = (
        f"{html.escape(doc['library'])} &middot; engine {html.escape(doc['engine'])}, "
        f"scheduler {html.escape(str(doc['scheduler']))}, {doc['workers']} workers &middot; "
        f"{t['assets']} assets: {t['baked']} baked, {t['up-to-date']} up to date, {t['failed']} failed, "
        f"{t['check_failed']} failed checks &middot; {doc['seconds']:.1f} s &middot; "
        f"{html.escape(doc['finished'])}"
    )
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>parallax batch: {html.escape(os.path.basename(doc["library"]))} ({verdict})</title>
<style>{STYLE}</style>
</head>
<body>
<h1>parallax batch: <span id="verdict" class="{"pass" if verdict == "OK" else "fail"}">{verdict}</span></h1>
<p class="meta" id="meta">{meta}</p>
<table id="assets">
<thead><tr>{"".join(heads)}</tr></thead>
<tbody>
{rows}
</tbody>
</table>
<script>{SCRIPT}</script>
</body>
</html>
"""
