"""`cablecell run`: one pick-and-place cycle."""

from __future__ import annotations

import argparse
from pathlib import Path

from plc.app.verbs import Verb
from plc.app.verbs.common import EXIT_CODES, add_config_args, can_log_path, config_or_exit, feasible_or_exit


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", choices=("swing", "ptp"), default="swing", help="the method (default swing)")
    p.add_argument("--target", choices=("fmu", "virtual", "hw"), default="fmu",
                   help="the plant FMU (default), the virtual cell (real protocols against emulators) or the real cell")
    p.add_argument("--out", type=Path, metavar="DIR", help="run directory (default runs/<controller>-<target>)")
    p.add_argument("--inject", action="append", default=[], metavar="KIND[:WHERE]@T[+DURATION]",
                   help="inject a fault at cell time T, e.g. camera_dropout@6.0+0.5 (repeatable)")
    p.add_argument("--can-log", type=can_log_path, metavar="FILE",
                   help="record every CAN frame (virtual/hw); format from the suffix: .log, .asc, .blf")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    add_config_args(p)


def _run(args: argparse.Namespace) -> int:
    cfg = config_or_exit(args)
    if isinstance(cfg, int):
        return cfg
    # the PTP takes its time from a swing reference run unless ptp.total_time_s is set: the swing must be possible
    swing_ref = args.controller == "ptp" and cfg.ptp.total_time_s is None
    refused = feasible_or_exit(cfg, (args.controller, "swing") if swing_ref else (args.controller,))
    if refused is not None:
        return refused
    from plc.app.run import run_command

    return run_command(cfg, args)


VERB = Verb("run", "one pick-and-place cycle; writes a run directory",
            "Runs one cycle of the swing method or the PTP baseline and writes summary.json, trace.csv, "
            "report.md and plots into the run directory.", _args, _run,
            f"{EXIT_CODES}\nexample: cablecell run --controller ptp --set payload.mass=25 --out runs/ptp25")
