"""`cablecell`: the cell controller's command line (one module per verb in plc/app/verbs/)."""

from __future__ import annotations

import argparse
import sys

from plc.app.verbs import verbs


def _parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("cablecell")
    except PackageNotFoundError:  # run from a source tree that is not installed
        ver = "unknown"
    ap = argparse.ArgumentParser(prog="cablecell", description="Cell controller for a planar cable-driven "
                                 "pick-and-place robot: the swing method, its PTP baseline, the plant FMU, the line.")
    ap.add_argument("--version", action="version", version=f"cablecell {ver}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="VERB")
    for v in verbs():
        p = sub.add_parser(v.name, help=v.help, description=v.description, epilog=v.epilog,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        v.add_arguments(p)
        p.set_defaults(_verb=v)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return int(args._verb.run(args))


if __name__ == "__main__":
    sys.exit(main())
