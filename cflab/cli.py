"""Command line: ``python -m cflab <command>``.

Commands
--------
reproduce   execute every notebook in order (headless) and write figures/REPORT.md
report      rebuild figures/REPORT.md from the fragments the notebooks wrote
version     print the cflab version
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from . import __version__

log = logging.getLogger("cflab")


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .notebooks import list_notebooks, run_notebook
    from .report import write_report

    params = {"QUICK": True} if args.quick else {}
    runs = []
    for nb in list_notebooks(args.notebooks):
        if args.only and not any(nb.name.startswith(o) for o in args.only):
            continue
        run = run_notebook(nb, Path(args.out) / nb.name, params)
        runs.append(run)
        log.info("%-40s %7.1f s", nb.name, run.wall_s)
    path = write_report(args.figures)
    total = sum(r.wall_s for r in runs)
    for r in runs:
        sys.stdout.write(f"{r.source.name:40s} {r.wall_s:8.1f} s\n")
    sys.stdout.write(f"{'total':40s} {total:8.1f} s\nreport: {path}\n")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from .report import write_report

    sys.stdout.write(f"{write_report(args.figures)}\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m cflab``."""
    p = argparse.ArgumentParser(prog="python -m cflab", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true", help="DEBUG logging")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("reproduce", help="execute all notebooks and write figures/REPORT.md")
    r.add_argument("--notebooks", default="notebooks")
    r.add_argument("--out", default="build/notebooks", help="folder for executed copies")
    r.add_argument("--figures", default="figures")
    r.add_argument("--quick", action="store_true", help="run in quick mode (small sizes)")
    r.add_argument("--only", nargs="*", help="notebook number prefixes to run, e.g. 00 02")
    r.set_defaults(func=_cmd_reproduce)

    rep = sub.add_parser("report", help="rebuild figures/REPORT.md from the fragments")
    rep.add_argument("--figures", default="figures")
    rep.set_defaults(func=_cmd_report)

    v = sub.add_parser("version", help="print the version")
    v.set_defaults(func=lambda a: sys.stdout.write(f"{__version__}\n") and 0)

    args = p.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return int(args.func(args) or 0)
