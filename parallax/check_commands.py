"""``parallax check`` and ``parallax diff``: CI checks on baked assets (docs/CHECKS.md).

Exit codes: 0 every check passed, 1 a check failed (or a diff is over tolerance), 2 it could not
run (bad arguments or config, missing folder, a check crashed).
"""

import argparse
import sys

from pipeline.errors import UserError

EPILOG_CHECK = """thresholds: defaults, overridden by [tool.parallax.check] in the nearest pyproject.toml
or by --config FILE, then by --set NAME=VALUE. See docs/CHECKS.md.
exit status: 0 all checks passed, 1 a check failed, 2 could not run."""

EPILOG_DIFF = """tolerances: defaults, overridden by [tool.parallax.diff] in the nearest pyproject.toml
or by --config FILE, then by --set NAME=VALUE. See docs/CHECKS.md.
exit status: 0 within tolerance, 1 over tolerance, 2 could not run."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``check`` and ``diff`` subcommands to ``subparsers``."""
    p = subparsers.add_parser(
        "check",
        help="check baked asset folders (for CI)",
        epilog=EPILOG_CHECK,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Validate baked asset folders: manifest, hashes, formats, maps, "
        "normal-map convention, coverage, padding, GLB, optional renders.",
    )
    p.add_argument("assets", nargs="+", metavar="ASSET_DIR", help="folders written by `parallax bake --out`")
    _common(p)
    p.add_argument(
        "--golden",
        metavar="DIR",
        help="compare headless renders with golden images in DIR "
        "(one subfolder per asset name); writes diff images there on failure",
    )
    p.add_argument(
        "--update-golden", action="store_true", help="write the renders into --golden DIR instead of comparing"
    )
    p.add_argument("--strict", action="store_true", help="treat warnings (e.g. glTF-Validator not run) as failures")
    p.set_defaults(func=run_check_command)

    d = subparsers.add_parser(
        "diff",
        help="compare two bakes of the same asset, map by map",
        epilog=EPILOG_DIFF,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Compare NEW against OLD: max/mean abs differences of every map and "
        "percentiles of the normal angle difference, with tolerances.",
    )
    d.add_argument("old", metavar="OLD_DIR")
    d.add_argument("new", metavar="NEW_DIR")
    _common(d)
    d.set_defaults(func=run_diff_command)


def _common(p):
    p.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file of thresholds (default: [tool.parallax.*] of the nearest pyproject.toml)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override one threshold (repeatable), e.g. --set min_coverage=0.5",
    )
    p.add_argument("--json", metavar="FILE", help="write the report as JSON ('-' = stdout, replaces the table)")
    p.add_argument("--junit", metavar="FILE", help="write the report as JUnit XML ('-' = stdout)")
    p.add_argument("-q", "--quiet", action="store_true", help="no table, only the exit status and files")
    p.add_argument("-v", "--verbose", action="store_true", help="show what to do for passing rows too")


def _emit(reports, args, tool, config, source):
    from pipeline.check.report import print_table, write_json, write_junit

    to_stdout = "-" in (args.json, args.junit)
    if not args.quiet and not to_stdout:
        print_table(reports, title=tool, verbose=args.verbose)
        if source:
            print(f"thresholds from {source}")
    if args.json:
        write_json(reports, args.json, tool=tool, config=config, config_source=source)
    if args.junit:
        write_junit(reports, args.junit, tool=tool)


def run_check_command(args: argparse.Namespace) -> int:
    """``parallax check``: every check on every folder, plus the golden renders with ``--golden``.

    Returns
    -------
    int
        0 all passed, 1 a check failed (or warned, with ``--strict``), 2 a check could not run.

    Raises
    ------
    UserError
        A folder is missing, ``--update-golden`` without ``--golden``, or a bad configuration.
    """
    from pathlib import Path

    from pipeline.check.config import apply_overrides, load_check_config
    from pipeline.check.report import overall_exit_code
    from pipeline.check.runner import check_asset

    config, source = load_check_config(args.config)
    config = apply_overrides(config, args.overrides)
    if args.update_golden and not args.golden:
        raise UserError("--update-golden needs --golden DIR")
    for folder in args.assets:
        path = Path(folder)
        if not path.is_dir():
            raise UserError("asset folder not found" if not path.exists() else "is not a folder", folder)
    if args.golden and not args.update_golden and not Path(args.golden).is_dir():
        raise UserError("golden folder not found (create it with --update-golden)", args.golden)
    extra = ()
    if args.golden:
        import functools

        from viewer.golden import check_golden

        extra = (functools.partial(check_golden, golden=args.golden, update=args.update_golden),)
    reports = [check_asset(folder, config, extra=extra) for folder in args.assets]
    _emit(reports, args, "parallax check", config, source)
    code = overall_exit_code(reports, strict=args.strict)
    if code and args.quiet:
        for report in reports:
            for row in report.results:
                if row.status in ("fail", "error") or (args.strict and row.status == "warn"):
                    print(f"{row.status.upper()} {row.label}: {row.message}", file=sys.stderr)
    return code


def run_diff_command(args: argparse.Namespace) -> int:
    """``parallax diff``: compare two bakes map by map.

    Returns
    -------
    int
        0 within tolerance, 1 over tolerance.

    Raises
    ------
    UserError
        A folder or its manifest or a map is unusable (exit 2).
    """
    from pipeline.check.config import apply_overrides, load_diff_config
    from pipeline.check.diff import diff_assets

    config, source = load_diff_config(args.config)
    config = apply_overrides(config, args.overrides)
    report = diff_assets(args.old, args.new, config)
    _emit([report], args, "parallax diff", config, source)
    if report.exit_code and args.quiet:
        for row in report.results:
            if row.status == "fail":
                print(f"FAIL {row.label}: {row.message}", file=sys.stderr)
    return report.exit_code
