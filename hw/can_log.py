"""`--can-log FILE`: every CAN frame the cell sends and receives, through python-can's `can.Logger`, the
format from the suffix (`.log` candump -L, `.asc` Vector ASCII, `.blf` Vector binary, `.csv`, `.trc`, `.mf4`,
`.db`, `.txt`; text formats also as `.gz`).

The VESC driver hands every frame to the log: its own setpoints after a successful send (stamped with
time.time() when sent) and every frame it drains from the bus (stamped by the bus on receipt), so a log
holds both directions with wall-clock times (Tx/Rx from `is_rx`). The cell has one CAN segment, so every
frame is logged on one channel: the bus's name in candump logs, channel 1 in the numbered formats (the
name of a virtual cell's private segment, "cablecell-<hex>", means nothing as a number). `stop()` flushes
and closes the file (BLF writes its header there): call it once the bus is quiet.
"""

from __future__ import annotations

import gzip
from datetime import datetime
from pathlib import Path

import can
from can.io.logger import MESSAGE_WRITERS

_NO_GZIP = (".blf", ".db")  # python-can cannot gzip these


class CanLogError(ValueError):
    """An unusable --can-log path (unknown format, missing directory)."""


def _format(path: Path) -> str:
    """The log format's suffix ("" if python-can has no writer for it): `.asc` for can.asc and can.asc.gz."""
    suffixes = [s.lower() for s in path.suffixes]
    fmt = suffixes[-1] if suffixes else ""
    if fmt == ".gz":
        fmt = suffixes[-2] if len(suffixes) >= 2 else ""
        return fmt if fmt in MESSAGE_WRITERS and fmt not in _NO_GZIP else ""
    return fmt if fmt in MESSAGE_WRITERS else ""


def check_can_log_path(path: Path) -> Path:
    """The path if python-can can write a log there, else CanLogError naming the formats; checked before
    anything starts, so a typo costs no run."""
    path = Path(path)
    if not _format(path):
        known = ", ".join(sorted(MESSAGE_WRITERS))
        raise CanLogError(f"{path}: unknown CAN log format {''.join(path.suffixes) or '(no suffix)'!r} "
                          f"(python-can writes {known}; text formats also .gz)")
    if path.is_dir():
        raise CanLogError(f"{path}: is a directory (name the file)")
    if not path.parent.is_dir():
        raise CanLogError(f"{path}: directory {path.parent} does not exist")
    return path


class AscWriter(can.ASCWriter):
    """python-can's ASC writer with the header's milliseconds written as three digits: 4.6.1 writes
    18:29:39.030 as "18:29:39.30", which its own reader (and CANoe) take for 300 ms, so one log in ten
    started up to 0.9 s late. The format is python-can's own, made to pad."""

    def _format_header_datetime(self, dt: datetime) -> str:
        return dt.strftime(self.FORMAT_DATE.format(f"{dt.microsecond // 1000:03d}"))


class CanLog:
    """A python-can writer chosen by the suffix; call it with every frame (the VESC driver's `logger=`)."""

    def __init__(self, path: Path, channel: str):
        path = check_can_log_path(path)
        fmt = _format(path)
        writer = MESSAGE_WRITERS[fmt]
        # candump logs name the channel (a string); the numbered formats default to channel 1
        kwargs = {"channel": channel} if writer is can.CanutilsLogWriter else {}
        self.path = path
        self.frames = 0
        if fmt == ".asc":
            gz = path.suffix.lower() == ".gz"
            self._writer: can.io.generic.MessageWriter = AscWriter(gzip.open(path, "wt") if gz else path)
        else:
            self._writer = can.Logger(path, **kwargs)

    def __call__(self, msg: can.Message) -> None:
        msg.channel = None  # one segment, one channel: the writer's (the frame is the driver's, decoded after this)
        self._writer.on_message_received(msg)
        self.frames += 1

    def stop(self) -> None:
        self._writer.stop()
