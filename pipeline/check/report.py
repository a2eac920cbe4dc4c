"""Writers for check and diff reports: a rich table for people, JSON and JUnit XML for machines.

A report is any object with ``path`` (str), ``results`` (sequence of ``pipeline.check.CheckResult``),
``seconds`` (float), ``exit_code`` (int) and ``to_dict()``: ``pipeline.check.AssetReport`` and
``pipeline.diff.DiffReport`` both are.

JUnit mapping (what CI systems display): one ``<testsuite>`` per report, one ``<testcase>`` per
row; ``fail`` -> ``<failure>``, ``error`` -> ``<error>``, ``warn`` and ``skip`` -> ``<skipped>``
(a warning is not a pass: e.g. the glTF-Validator did not run).
"""

import json
import os
import sys
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from typing import IO, Any

STYLE = {"pass": "green", "warn": "yellow", "skip": "dim", "fail": "bold red", "error": "bold magenta"}
WORD = {"pass": "PASS", "warn": "WARN", "skip": "SKIP", "fail": "FAIL", "error": "ERROR"}


def summary(reports: Sequence[Any]) -> dict[str, int]:
    """Counts of every status over all reports, and the overall exit code.

    Returns
    -------
    dict
        ``{'pass': int, 'warn': int, 'skip': int, 'fail': int, 'error': int, 'exit_code': int}``.
    """
    counts = {s: 0 for s in WORD}
    for report in reports:
        for row in report.results:
            counts[row.status] += 1
    counts["exit_code"] = overall_exit_code(reports)
    return counts


def overall_exit_code(reports: Sequence[Any], strict: bool = False) -> int:
    """2 when any could not run (an ``error`` row), else 1 when any row failed (or, with
    ``strict``, warned), else 0.
    """
    codes = [r.exit_code for r in reports]
    if 2 in codes:
        return 2
    if 1 in codes or (strict and any(row.status == "warn" for r in reports for row in r.results)):
        return 1
    return 2 if 2 in codes else 0


def print_table(
    reports: Sequence[Any], title: str = "parallax check", file: IO[str] | None = None, verbose: bool = False
) -> None:
    """Print one table per report: check, result, measured, threshold, details, what to do.

    Parameters
    ----------
    reports : sequence of report
    title : str
    file : file object, optional
        Default ``sys.stdout``. When it is not a terminal the table is 160 columns wide, so CI
        logs stay readable.
    verbose : bool
        Show the advice column for passing rows too.
    """
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    file = file or sys.stdout
    is_tty = hasattr(file, "isatty") and file.isatty()
    console = Console(
        file=file,
        width=None if is_tty else 160,
        no_color=not is_tty and "FORCE_COLOR" not in os.environ,
        highlight=False,
        soft_wrap=False,
    )
    for report in reports:
        table = Table(title=Text(f"{title}: {report.path}"), title_justify="left", show_lines=False, expand=False)
        table.add_column("check", no_wrap=True)
        table.add_column("result", no_wrap=True)
        table.add_column("measured", overflow="fold", max_width=28)
        table.add_column("threshold", overflow="fold", max_width=22)
        table.add_column("details", overflow="fold", ratio=3)
        table.add_column("what to do", overflow="fold", ratio=2)
        for row in report.results:
            advice = row.advice if (verbose or row.status not in ("pass", "skip")) else ""
            # Text(), not str: rich would read "[normal.png]" in a label as markup
            table.add_row(
                Text(row.label),
                Text(WORD[row.status], style=STYLE[row.status]),
                Text(row.measured),
                Text(row.threshold),
                Text(row.message),
                Text(advice),
            )
        console.print(table)
        counts = {s: report.count(s) for s in WORD} if hasattr(report, "count") else {}
        parts = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
        verdict = {0: "OK", 1: "FAILED", 2: "COULD NOT RUN"}[report.exit_code]
        console.print(
            Text(
                f"{verdict}: {parts} ({report.seconds:.2f} s)", style=STYLE["pass" if report.exit_code == 0 else "fail"]
            )
        )


def report_document(
    reports: Sequence[Any], tool: str = "parallax check", config: Any = None, config_source: str | None = None
) -> dict[str, Any]:
    """The JSON document: tool, version, config, summary and every report.

    Returns
    -------
    dict
    """
    from pipeline import __version__

    doc = {"tool": tool, "version": __version__, "summary": summary(reports), "exit_code": overall_exit_code(reports)}
    if config is not None:
        doc["config"] = config.to_dict()
        doc["config_source"] = config_source
    doc["reports"] = [r.to_dict() for r in reports]
    return doc


def write_json(reports: Sequence[Any], path: str | os.PathLike, **kwargs: Any) -> str | os.PathLike:
    """Write :func:`report_document` as JSON to ``path`` ('-' = stdout)."""
    text = json.dumps(report_document(reports, **kwargs), indent=2, allow_nan=False) + "\n"
    if str(path) == "-":
        sys.stdout.write(text)
    else:
        write_text(path, text)
    return path


def junit_tree(reports: Sequence[Any], tool: str = "parallax check") -> ET.ElementTree:
    """JUnit XML for ``reports`` as an ElementTree."""
    root = ET.Element("testsuites", name=tool)
    totals = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
    total_time = 0.0
    for report in reports:
        rows = list(report.results)
        counts = {
            "tests": len(rows),
            "failures": sum(r.status == "fail" for r in rows),
            "errors": sum(r.status == "error" for r in rows),
            "skipped": sum(r.status in ("warn", "skip") for r in rows),
        }
        suite = ET.SubElement(
            root,
            "testsuite",
            name=str(report.path),
            time=f"{report.seconds:.3f}",
            **{k: str(v) for k, v in counts.items()},
        )
        classname = f"{tool.replace(' ', '.')}.{os.path.basename(os.path.normpath(str(report.path))) or 'asset'}"
        for row in rows:
            case = ET.SubElement(
                suite, "testcase", classname=classname, name=row.label, time=f"{getattr(row, 'seconds', 0.0):.3f}"
            )
            advice = row.advice if row.status != "pass" else ""
            text = "\n".join(
                x
                for x in (
                    row.message,
                    f"measured: {row.measured}" if row.measured else "",
                    f"threshold: {row.threshold}" if row.threshold else "",
                    f"what to do: {advice}" if advice else "",
                )
                if x
            )
            if row.status == "fail":
                ET.SubElement(case, "failure", message=row.message, type="CheckFailed").text = text
            elif row.status == "error":
                ET.SubElement(case, "error", message=row.message, type="CheckError").text = (
                    text + "\n" + row.details.get("traceback", "")
                )
            elif row.status in ("warn", "skip"):
                ET.SubElement(
                    case, "skipped", message=f"{'warning' if row.status == 'warn' else 'skipped'}: {row.message}"
                )
            if row.status != "fail":
                ET.SubElement(case, "system-out").text = text
        for k in totals:
            totals[k] += counts[k]
        total_time += report.seconds
    for k, v in totals.items():
        root.set(k, str(v))
    root.set("time", f"{total_time:.3f}")
    return ET.ElementTree(root)


def write_junit(reports: Sequence[Any], path: str | os.PathLike, tool: str = "parallax check") -> str | os.PathLike:
    """Write :func:`junit_tree` to ``path`` ('-' = stdout)."""
    tree = junit_tree(reports, tool)
    ET.indent(tree)
    text = '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(tree.getroot(), encoding="unicode") + "\n"
    if str(path) == "-":
        sys.stdout.write(text)
    else:
        write_text(path, text)
    return path


def write_text(path: str, text: str) -> None:
    """Write a UTF-8 report atomically; an OS error becomes a ``UserError`` naming the file."""
    from pipeline.asset.files import atomic_write
    from pipeline.errors import UserError

    try:
        atomic_write(path, text.encode("utf-8"))
    except OSError as exc:
        raise UserError(f"cannot write report ({exc.strerror})", path) from None
