"""`cablecell serve`: the cell under the line's command."""

from __future__ import annotations

import argparse

from plc.app.verbs import Verb
from plc.app.verbs.common import (
    add_config_args,
    can_log_path,
    config_or_exit,
    count,
    inject_spec,
    out_dir,
    positive_float,
)


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", choices=("fmu", "virtual", "hw"), default="fmu", help="what the cell drives")
    p.add_argument("--modbus", metavar="HOST:PORT", help="Modbus TCP listen address (default from config/line.yaml)")
    p.add_argument("--pace", type=positive_float, default=1.0, metavar="REALTIME_FACTOR",
                   help="cell time per wall time (FMU target; default 1)")
    p.add_argument("--inject", action="append", default=[], type=inject_spec, metavar="KIND[:WHERE]@T[+DURATION]",
                   help="inject a fault at cycle time T in every cycle (repeatable)")
    p.add_argument("--can-log", type=can_log_path, metavar="FILE", help="record every CAN frame (virtual/hw)")
    p.add_argument("--state-dir", type=out_dir, metavar="DIR", help="where cycle counters persist (default runs/serve)")
    p.add_argument("--max-cycles", type=count, default=0, help="stop after this many cycles (0: never)")
    add_config_args(p)


def _run(args: argparse.Namespace) -> int:
    cfg = config_or_exit(args)
    if isinstance(cfg, int):
        return cfg
    from plc.app.serve import serve

    return serve(cfg, args)


VERB = Verb("serve", "run the cell continuously, commanded by the line PLC",
            "Runs the cell under PackML, commanded over Modbus TCP, until stopped (SIGINT/SIGTERM).", _args, _run,
            "exit status: 0 stopped cleanly, 1 failed, 2 bad config or arguments\n"
            "example: cablecell serve --modbus 127.0.0.1:5020 --pace 10")
