"""Arguments and steps several verbs share."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plc.app.exits import EXIT_CONFIG
from plc.config.schema import CellConfig, ConfigError, load_config

EXIT_CODES = ("exit status: 0 completed, 1 not completed or the target unreachable, 2 bad config or arguments or an "
              "infeasible task (cablecell check; nothing moved), 3 fault")


def add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", action="append", default=[],
                   help="YAML overlay on the default config (repeatable, applied in order)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config value by its dotted path, e.g. payload.mass=25 (repeatable)")


def can_log_path(text: str) -> Path:
    """--can-log FILE: the format follows the suffix (python-can); an unknown one is refused here, before
    anything runs."""
    from hw.can_log import CanLogError, check_can_log_path

    try:
        return check_can_log_path(Path(text))
    except CanLogError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def config_from_args(args: argparse.Namespace) -> CellConfig | None:
    """The validated config, or None after one line on stderr naming the key."""
    try:
        return load_config(args.config, args.overrides)
    except ConfigError as exc:
        print(f"cablecell: config error: {exc}", file=sys.stderr)
        return None


def config_or_exit(args: argparse.Namespace) -> CellConfig | int:
    cfg = config_from_args(args)
    return EXIT_CONFIG if cfg is None else cfg


def feasible_or_exit(cfg: CellConfig, methods: tuple[str, ...]) -> int | None:
    """None when every method can do the task; else EXIT_CONFIG after one line saying why (before anything
    moves: never a fault mid-run)."""
    from plc.control.feasibility import check_task

    for method in methods:
        f = check_task(cfg, method)
        if not f.feasible:
            print(f"cablecell: infeasible task: {f.reason}", file=sys.stderr)
            return EXIT_CONFIG
    return None
