"""The Khronos glTF-Validator as a check: find (or install) node and the ``gltf-validator`` npm
package, run it on the asset's GLB, and turn its report into a row (docs/CHECKS.md).

The validator is only ever given the GLB the manifest lists, resolved inside the asset folder
(:meth:`CheckedAsset.file_path` refuses any other path).
"""

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Union

from pipeline.check.asset import CheckedAsset
from pipeline.check.config import CheckConfig
from pipeline.check.results import CheckResult, NotRun, make_result, one_line

# Version of the validator we install and test against.
GLTF_VALIDATOR_PACKAGE = "gltf-validator@2.0.0-dev.3.10"
GLTF_VALIDATOR_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "parallax" / "node"
REPO_ROOT = Path(__file__).resolve().parents[2]


def find_gltf_validator() -> tuple:
    """Locate node and the ``gltf-validator`` npm package.

    Looks in ``$PARALLAX_GLTF_VALIDATOR`` (the package folder), ``~/.cache/parallax/node``,
    ``tools/node_modules`` of this checkout (``tools/setup.sh`` installs it there) and of the current
    directory, then node's own resolution.

    Returns
    -------
    (node, package) : (str or None, str or None)
        Paths; None where not found.
    """
    node = shutil.which("node")
    candidates = []
    if os.environ.get("PARALLAX_GLTF_VALIDATOR"):
        candidates.append(Path(os.environ["PARALLAX_GLTF_VALIDATOR"]))
    candidates += [
        GLTF_VALIDATOR_CACHE / "node_modules" / "gltf-validator",
        REPO_ROOT / "tools" / "node_modules" / "gltf-validator",
        Path.cwd() / "tools" / "node_modules" / "gltf-validator",
    ]
    for path in candidates:
        if (path / "package.json").is_file():
            return node, str(path)
    if node:
        try:
            out = subprocess.run(
                [node, "-e", "console.log(require.resolve('gltf-validator'))"],
                capture_output=True,
                text=True,
                timeout=30,
            )
            if out.returncode == 0 and out.stdout.strip():
                return node, str(Path(out.stdout.strip()).parent)
        except (OSError, subprocess.SubprocessError):
            pass
    return node, None


def install_gltf_validator(timeout: float = 180) -> str:
    """``npm install gltf-validator`` into ``~/.cache/parallax/node``.

    Parameters
    ----------
    timeout : float
        Seconds npm may take.

    Returns
    -------
    str
        The package folder.

    Raises
    ------
    RuntimeError
        npm is missing or failed (with npm's message).
    """
    npm = shutil.which("npm")
    if not npm:
        raise RuntimeError("npm not found")
    GLTF_VALIDATOR_CACHE.mkdir(parents=True, exist_ok=True)
    pkg = GLTF_VALIDATOR_CACHE / "package.json"
    if not pkg.exists():
        pkg.write_text('{"name": "parallax-node-tools", "private": true}\n')
    try:
        out = subprocess.run(
            [npm, "install", "--no-audit", "--no-fund", "--prefix", str(GLTF_VALIDATOR_CACHE), GLTF_VALIDATOR_PACKAGE],
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        raise RuntimeError(f"npm install failed ({one_line(exc)})") from None
    path = GLTF_VALIDATOR_CACHE / "node_modules" / "gltf-validator"
    if out.returncode != 0 or not (path / "package.json").is_file():
        raise RuntimeError(f"npm install failed ({one_line(out.stderr)[-300:]})")
    return str(path)


_VALIDATE_JS = r"""
const fs = require('fs');
const [pkg, file] = process.argv.slice(-2);
const validator = require(pkg);
validator.validateBytes(new Uint8Array(fs.readFileSync(file)),
    {uri: file, maxIssues: 0, writeTimestamp: false})
  .then((r) => { console.log(JSON.stringify({version: validator.version(), issues: r.issues})); },
        (e) => { console.log(JSON.stringify({exception: String(e)})); process.exit(3); });
"""


def run_gltf_validator(path: Union[str, os.PathLike], node: str, package: str, timeout: float = 120) -> dict:
    """Run the Khronos glTF-Validator on ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        The GLB (inside the asset folder: callers resolve it with ``CheckedAsset.file_path``).
    node : str
        The node executable.
    package : str
        The ``gltf-validator`` package folder.
    timeout : float
        Seconds the validator may take.

    Returns
    -------
    dict
        ``{'version': str, 'issues': {'numErrors': int, 'numWarnings': int, 'messages': [...]}}``
        or ``{'exception': str}`` when the validator refused the input.

    Raises
    ------
    RuntimeError
        The validator printed no report.
    """
    out = subprocess.run(
        [node, "-e", _VALIDATE_JS, package, str(path)], capture_output=True, text=True, timeout=timeout
    )
    try:
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        raise RuntimeError(
            f"glTF-Validator did not report (exit {out.returncode}: {one_line(out.stderr)[-300:]})"
        ) from None


def check_gltf_validator(asset: CheckedAsset, config: CheckConfig) -> CheckResult:
    """The Khronos glTF-Validator reports no errors (warnings count with
    ``gltf_validator_fail_on_warnings``). Missing node: a warning ('require': a failure).
    """
    rel = asset.file_name("mesh")
    name = "gltf_validator"
    if config.gltf_validator == "off":
        return CheckResult(name, "skip", f"{rel}: disabled (gltf_validator = 'off')", file=rel)
    path = asset.file_path("mesh")  # NotRun when the manifest points outside the folder
    if not path.is_file():
        raise NotRun(f"{rel} is missing")
    required = config.gltf_validator == "require"
    node, package = find_gltf_validator()
    advice = (
        "install Node.js (the check runs `npm install gltf-validator` into ~/.cache/parallax/node), "
        "or set gltf_validator = 'off'"
    )
    if not node:
        return make_result(
            name, False, f"{rel}: skipped: node not found", "not run", "0 errors", advice, rel, warn=not required
        )
    if not package and config.gltf_validator_install:
        try:
            package = install_gltf_validator()
        except RuntimeError as exc:
            return make_result(
                name,
                False,
                f"{rel}: skipped: gltf-validator is not installed and {exc}",
                "not run",
                "0 errors",
                advice,
                rel,
                warn=not required,
            )
    if not package:
        return make_result(
            name,
            False,
            f"{rel}: skipped: gltf-validator is not installed",
            "not run",
            "0 errors",
            advice,
            rel,
            warn=not required,
        )
    report = run_gltf_validator(path, node, package)
    if "exception" in report:
        return make_result(
            name,
            False,
            f"{rel}: glTF-Validator cannot read it ({one_line(report['exception'])})",
            "unreadable",
            "0 errors",
            "the file is not glTF at all: re-bake",
            rel,
        )
    issues = report["issues"]
    msgs = issues.get("messages", [])
    errors = [m for m in msgs if m.get("severity") == 0]
    warnings = [m for m in msgs if m.get("severity") == 1]
    failing = errors + (warnings if config.gltf_validator_fail_on_warnings else [])
    shown = "; ".join(f"{m.get('code')} at {m.get('pointer', '?')}: {m.get('message')}" for m in failing[:4])
    if len(failing) > 4:
        shown += f"; and {len(failing) - 4} more"
    ver = report.get("version", "?")
    msg = f"{rel}: glTF-Validator {ver}: {len(errors)} error(s), {len(warnings)} warning(s)" + (
        f": {shown}" if failing else ""
    )
    return make_result(
        name,
        not failing,
        msg,
        f"{len(errors)} errors, {len(warnings)} warnings",
        "0 errors" + (", 0 warnings" if config.gltf_validator_fail_on_warnings else ""),
        "fix what the validator names (https://github.khronos.org/glTF-Validator/ explains each "
        "code); a GLB edited by another tool may have broken accessors",
        rel,
        len(failing),
        {"version": ver, "errors": len(errors), "warnings": len(warnings), "messages": msgs[:50]},
    )
