"""`cablecell report`: a run's (or a comparison's) report and plots again, from its files."""

from __future__ import annotations

import argparse
import sys

from plc.app.verbs import Verb
from plc.app.verbs.common import run_dir


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", type=run_dir, metavar="RUN_DIR",
                   help="a run directory (summary.json, trace.csv) or a compare directory (comparison.json)")
    p.add_argument("--quiet", action="store_true", help="do not list the files written")


def _run(args: argparse.Namespace) -> int:
    from plc.app.exits import EXIT_CONFIG, EXIT_OK
    from plc.record.report import ReportError, recreate_report

    try:
        written = recreate_report(args.run_dir)
    except ReportError as exc:
        print(f"cablecell: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except OSError as exc:  # the directory is readable but not writable, a disk full, ...
        print(f"cablecell: cannot write the report in {args.run_dir}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_CONFIG
    if not args.quiet:
        for path in written:
            print(f"wrote {path}")
    return EXIT_OK


VERB = Verb("report", "re-create report.md and the plots of a run or compare directory",
            "Draws report.md and the PNG plots again from the directory's summary.json and trace.csv (a compare "
            "directory: each run's, then the comparison's from comparison.json). Nothing is run; the report of "
            "an unchanged directory comes out the same.", _args, _run,
            "exit status: 0 written, 2 bad arguments or not a run/compare directory\n"
            "example: cablecell report runs/swing-fmu")
