"""Rows and reports of ``parallax check``, and the number formatting their messages share.

A check returns :class:`CheckResult` rows (``pass``, ``warn``, ``skip``, ``fail``, ``error``);
:class:`AssetReport` holds every row of one asset folder and its exit code. docs/CHECKS.md says
what each status means.
"""

import math
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

STATUSES = ("pass", "warn", "skip", "fail", "error")


@dataclass(frozen=True)
class CheckResult:
    """One row of the report.

    Attributes
    ----------
    name : str
        Check name (``files``, ``normal_green``, ...; docs/CHECKS.md).
    status : {'pass', 'warn', 'skip', 'fail', 'error'}
    message : str
        What was found; for failures it starts with the file concerned and says the problem.
    measured : str
        The measured value, human-readable ('' when not applicable).
    threshold : str
        The threshold it was compared with ('' when not applicable).
    advice : str
        What to do when it does not pass.
    file : str or None
        The asset file the row is about (relative to the asset folder).
    value : float or None
        The measured value as a number, for machines.
    details : dict
        Extra JSON-serialisable facts (counts, worst texel, ...).
    seconds : float
        Wall time of the check, shared equally by the rows it returned.
    """

    name: str
    status: str
    message: str = ""
    measured: str = ""
    threshold: str = ""
    advice: str = ""
    file: Optional[str] = None
    value: Optional[float] = None
    details: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def label(self) -> str:
        """``name`` or ``name[file]`` when the check runs once per file."""
        return f"{self.name}[{self.file}]" if self.file else self.name

    def to_dict(self) -> dict:
        """The row as JSON-serialisable values (non-finite numbers as strings)."""
        return {
            "name": self.name,
            "label": self.label,
            "status": self.status,
            "file": self.file,
            "message": self.message,
            "measured": self.measured,
            "value": jsonable(self.value),
            "threshold": self.threshold,
            "advice": self.advice,
            "details": jsonable(self.details),
            "seconds": round(self.seconds, 4),
        }


@dataclass(frozen=True)
class AssetReport:
    """Every check's result for one asset folder.

    Attributes
    ----------
    path : str
    results : tuple of CheckResult
    seconds : float
        Wall time of all checks.
    """

    path: str
    results: tuple
    seconds: float = 0.0

    def count(self, status: str) -> int:
        """Number of rows with ``status``."""
        return sum(r.status == status for r in self.results)

    @property
    def failed(self) -> list:
        """The ``fail`` rows."""
        return [r for r in self.results if r.status == "fail"]

    @property
    def exit_code(self) -> int:
        """0 all passed (warnings and skips of optional checks allowed), 1 failed, 2 could not run
        (an ``error`` row: a check crashed, so a pass or fail cannot be told; docs/CHECKS.md).
        """
        if self.count("error"):
            return 2
        if self.count("fail"):
            return 1
        return 0

    def to_dict(self) -> dict:
        """The report as JSON-serialisable values."""
        return {
            "path": self.path,
            "exit_code": self.exit_code,
            "seconds": round(self.seconds, 3),
            "summary": {s: self.count(s) for s in STATUSES},
            "results": [r.to_dict() for r in self.results],
        }


class NotRun(Exception):
    """Raised inside a check when something it needs is missing: the check reports ``skip``."""


def make_result(
    name: str,
    ok: bool,
    message: str,
    measured: str = "",
    threshold: str = "",
    advice: str = "",
    file: Optional[str] = None,
    value: Optional[float] = None,
    details: Optional[dict] = None,
    warn: bool = False,
) -> CheckResult:
    """A row that passes when ``ok``, else fails (or warns, with ``warn``).

    Parameters
    ----------
    name, message, measured, threshold, advice, file, value, details
        As :class:`CheckResult`.
    ok : bool
    warn : bool
        A row that did not pass but is not held against the asset.

    Returns
    -------
    CheckResult
    """
    status = "pass" if ok else ("warn" if warn else "fail")
    return CheckResult(name, status, message, measured, threshold, advice, file, value, details or {})


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars / arrays as plain numbers and lists, NaN and Inf as strings."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else str(value)
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    return value


def fmt(x: Optional[float], digits: int = 4) -> str:
    """A number for a message: ``digits`` significant digits, scientific below 1e-3 and from 1e5."""
    if x is None:
        return ""
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        return str(x)
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
        return f"{x:.{max(digits - 1, 1)}e}"
    return f"{x:.{digits}g}"


def one_line(text: Any) -> str:
    """``str(text)`` with every run of whitespace (newlines included) as one space."""
    return " ".join(str(text).split())
