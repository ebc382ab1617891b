"""`cablecell` command line: build-fmu, run, compare, serve."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plc.app.exits import EXIT_CONFIG, EXIT_FAILED, EXIT_OK
from plc.config.schema import ConfigError, load_config


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="YAML overlay on the default config/ files")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value by its dotted path (repeatable)")


def _can_log_path(text: str) -> Path:
    """--can-log FILE: the format follows the suffix (python-can); an unknown one is refused here, before
    anything runs."""
    from hw.can_log import CanLogError, check_can_log_path

    try:
        return check_can_log_path(Path(text))
    except CanLogError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="cablecell", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build-fmu", help="compile the plant FMU from fmu/ sources")
    b.add_argument("--out", type=Path, help="where to write CableRobotPlant.fmu (default build/)")

    r = sub.add_parser("run", help="one pick-and-place cycle; writes a run directory")
    r.add_argument("--controller", choices=("swing", "ptp"), default="swing")
    r.add_argument("--target", choices=("fmu", "virtual", "hw"), default="fmu")
    r.add_argument("--out", type=Path, help="run directory (default runs/<controller>-<target>)")
    r.add_argument("--inject", action="append", default=[], metavar="KIND[:WHERE]@T[+DURATION]")
    r.add_argument("--can-log", type=_can_log_path, help="record every CAN frame (virtual/hw)")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    _add_config_args(r)

    c = sub.add_parser("compare", help="run swing and PTP on the same config; write the comparison")
    c.add_argument("--out", type=Path, help="output directory (default runs/compare)")
    c.add_argument("--quiet", action="store_true")
    c.add_argument("--sweep-masses", default="10,14,20,30", metavar="KG,KG,...",
                   help="payload masses for the saving sweep in the report ('' for none)")
    _add_config_args(c)

    s = sub.add_parser("serve", help="run the cell continuously, commanded over Modbus TCP")
    s.add_argument("--target", choices=("fmu", "virtual", "hw"), default="fmu")
    s.add_argument("--modbus", metavar="HOST:PORT", help="listen address (default from config/line.yaml)")
    s.add_argument("--pace", type=float, default=1.0, metavar="REALTIME_FACTOR")
    s.add_argument("--inject", action="append", default=[], metavar="KIND[:WHERE]@T[+DURATION]")
    s.add_argument("--can-log", type=_can_log_path)
    s.add_argument("--state-dir", type=Path, help="where cycle counters persist (default runs/serve)")
    s.add_argument("--max-cycles", type=int, default=0, help="stop after this many cycles (0: never)")
    _add_config_args(s)

    e = sub.add_parser("export", help="a run's trace with units as parquet (pyarrow) or MDF4 (asammdf)")
    e.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory (holds trace.csv)")
    e.add_argument("--format", required=True, choices=("parquet", "mdf4"), help="parquet or mdf4 (MDF 4.10)")
    e.add_argument("--out", type=Path, metavar="FILE", help="default RUN_DIR/trace.parquet or RUN_DIR/trace.mf4")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "export":  # reads a run directory: no config
        from plc.record.export import ExportError, export_run

        try:
            print(f"wrote {export_run(args.run_dir, args.format, args.out)}")
        except ExportError as exc:
            print(f"cablecell: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        return EXIT_OK
    try:
        if args.command == "build-fmu":
            from fmu.build import BuildError, build_fmu
            from plc.app.plant import fmu_parameters

            cfg = load_config()
            out = args.out
            if out is not None and out.is_dir():
                out = out / "CableRobotPlant.fmu"
            try:
                path = build_fmu(fmu_parameters(cfg), out)
            except BuildError as exc:
                print(f"cablecell: FMU build failed: {exc}", file=sys.stderr)
                return EXIT_FAILED
            print(f"built {path}")
            return EXIT_OK
        cfg = load_config(args.config, args.overrides)
    except ConfigError as exc:
        print(f"cablecell: config error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if args.command == "run":
        from plc.app.run import run_command

        return run_command(cfg, args)
    if args.command == "compare":
        from plc.app.run import compare_command

        return compare_command(cfg, args)
    if args.command == "serve":
        from plc.app.serve import serve

        return serve(cfg, args)
    return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
