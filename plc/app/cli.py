"""`cablecell`: the cell controller's command line (one module per verb in plc/app/verbs/)."""

from __future__ import annotations

import argparse
import shutil
import sys
import textwrap
from typing import NoReturn

from plc.app.exits import EXIT_CONFIG, EXIT_INTERRUPTED
from plc.app.verbs import verbs
from plc.core.processes import exit_now


class _Parser(argparse.ArgumentParser):
    """A bad argument is one line on stderr and exit status 2 (argparse's default prints the usage too)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    from plc.app.about import package_version

    ap = _Parser(prog="cablecell", description="Cell controller for a planar cable-driven "
                 "pick-and-place robot: the swing method, its PTP baseline, the plant FMU, the line.")
    ap.add_argument("--version", action="version", version=f"cablecell {package_version()}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="VERB", parser_class=_Parser)
    for v in verbs():
        # the description wrapped as argparse wraps the options; the epilog (exit codes, examples) as written
        width = max(40, min(shutil.get_terminal_size().columns - 2, 100))
        p = sub.add_parser(v.name, help=v.help, description=textwrap.fill(v.description, width), epilog=v.epilog,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        v.add_arguments(p)
        p.set_defaults(_verb=v)
    return ap


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # the `cablecell` process itself (not a caller's main([...])): it may re-execute
        from plc.app.native import NativeError, reexec_if_asked

        try:
            reexec_if_asked()
        except NativeError as exc:
            print(f"cablecell: {exc}", file=sys.stderr)
            return EXIT_CONFIG
    args = _parser().parse_args(argv)
    try:
        code = int(args._verb.run(args))
    except KeyboardInterrupt:  # a run's trace.csv holds what was scanned (its writer closes on the way out)
        print(f"cablecell {args._verb.name}: interrupted", file=sys.stderr)
        code = EXIT_INTERRUPTED
    if argv is None and args._verb.exit_at_once:
        exit_now(code)  # no interpreter teardown after the verb's work (Verb.exit_at_once)
    return code


if __name__ == "__main__":
    sys.exit(main())
