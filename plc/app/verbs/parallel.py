"""`--jobs N | --dask ADDRESS`: the arguments of the verbs that run many points (sweep, compare)."""

from __future__ import annotations

import argparse

from plc.studies.executors import cpu_count


def positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return n


def add_executor_args(p: argparse.ArgumentParser, what: str = "points") -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--jobs", type=positive_int, metavar="N",
                   help=f"run the {what} on N local worker processes (default: the CPU count, {cpu_count()} here; "
                        "1: in this process)")
    g.add_argument("--dask", metavar="ADDRESS",
                   help=f"run the {what} on a Dask cluster, e.g. tcp://HOST:8786 (a `dask scheduler`)")
