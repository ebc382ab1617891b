"""Trace: one row per scan (time, state, the whole image, and ground truth on simulated targets).

Rows are captured in memory during the scan (a tuple append) and written out in blocks; floats
are written with repr(), the shortest text that reads back bit for bit, so the same config gives
the same file. Pending rows are written and fsync'd at least every `flush_every_s` of wall time, so a killed run
leaves a readable trace. read_trace() reads a trace.csv back (report, export, replay).
"""

from __future__ import annotations

import contextlib
import csv
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from plc.core.images import INPUT_COLUMNS, OUTPUT_COLUMNS, InputImage, OutputImage, input_row, output_row


class Columns(Protocol):
    """A trace by column: the writer's, or one read back from trace.csv (what reports and plots need)."""

    columns: tuple[str, ...]

    def column(self, name: str) -> list: ...


def _row_format(n: int) -> str:
    """One row of n values: each by repr(), the shortest text that reads back exactly (one C-level format
    per row: 2× map(repr))."""
    return ",".join(["%r"] * n) + "\n"


def format_values(values: tuple) -> list[str]:
    """Each value as the writer writes it in a row."""
    return (_row_format(len(values)) % values)[:-1].split(",")


class TraceWriter:
    def __init__(self, path: Path | None, truth_names: tuple[str, ...], flush_every_s: float,
                 rows_per_scan: int | None = None):
        self.columns = ("t", "state", "monitor", *INPUT_COLUMNS[1:], *OUTPUT_COLUMNS, *truth_names)
        self._raw: list[tuple] = []
        self._rows: list[tuple] = []
        self.flush_every_s = flush_every_s  # wall-clock seconds: a killed process loses at most this much
        # paced scans write at most this many rows per scan (a second's worth all at once would
        # overrun several periods) and fsync on a short-lived thread (fsync releases the GIL)
        self.rows_per_scan = rows_per_scan
        self._draining = False
        self._syncer: threading.Thread | None = None
        self._last_flush = time.monotonic()
        self.path = path
        self._fh = None
        self.rows_written = 0
        self._fmt = _row_format(len(self.columns))
        if path is not None:
            self._fh = open(path, "w", buffering=1 << 20)  # noqa: SIM115 (kept open for the run)
            self._fh.write(",".join(self.columns) + "\n")

    def record(self, img: InputImage, out: OutputImage, state: int, monitor: int, truth: tuple) -> None:
        # images are immutable: keep references now, flatten when writing (a tuple append per scan)
        self._raw.append((img, out, state, monitor, truth))
        if self._fh is None:
            return
        if self._draining:
            self._write_some(self.rows_per_scan)
        elif len(self._raw) % 100 == 0 and time.monotonic() - self._last_flush >= self.flush_every_s:
            if self.rows_per_scan is None:
                self.flush()
            else:
                self._draining = True

    def _write_some(self, limit: int | None) -> None:
        rows = self.rows
        end = len(rows) if limit is None else min(len(rows), self.rows_written + limit)
        fmt = self._fmt
        fh = self._fh
        assert fh is not None  # only called while the file is open
        fh.write("".join([fmt % row for row in rows[self.rows_written:end]]))
        self.rows_written = end
        if end == len(rows):
            self._draining = False
            self._last_flush = time.monotonic()
            fh.flush()
            if self.rows_per_scan is not None and (self._syncer is None or not self._syncer.is_alive()):
                self._syncer = threading.Thread(target=os.fsync, args=(fh.fileno(),), daemon=True)
                self._syncer.start()

    @staticmethod
    def _flat(raw: tuple) -> tuple:
        img, out, state, monitor, truth = raw
        return (img.t_s, state, monitor, *input_row(img)[1:], *output_row(out), *truth)

    @property
    def rows(self) -> list[tuple]:
        """Every recorded row, flattened in column order."""
        if len(self._rows) < len(self._raw):
            flat = self._flat
            self._rows.extend(flat(r) for r in self._raw[len(self._rows):])
        return self._rows

    def add_rows(self, rows: list[tuple]) -> None:
        """Rows already flattened in column order (a run kept in memory, written out later)."""
        self._rows.extend(rows)

    def flush(self) -> None:
        """Write every pending row and fsync."""
        if self._fh is None:
            return
        self._write_some(None)
        if self._syncer is not None:
            self._syncer.join()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self.flush()
            self._fh.close()
            self._fh = None

    def column(self, name: str) -> list:
        i = self.columns.index(name)
        return [r[i] for r in self.rows]


# -- reading back ----------------------------------------------------------------------------------
class TraceError(ValueError):
    """trace.csv cannot be read back; the message is one line naming the file (and line)."""


@dataclass
class Trace:
    """A trace.csv read back: every column as int64 (every value an integer literal: state, monitor,
    flags, modes, the frame counter) or float64 (read by float(): the writer's repr comes back bit for
    bit); `text` holds the cells as written, when asked for."""

    columns: tuple[str, ...]
    data: dict[str, np.ndarray]  # column → one value per scan
    dropped_partial_row: bool = False  # a killed run's last line stopped part way and was dropped
    text: list[list[str]] | None = None

    @property
    def scans(self) -> int:
        return len(self.data[self.columns[0]]) if self.columns else 0

    def column(self, name: str) -> list:
        return self.data[name].tolist()  # Python ints and floats, the values as recorded


def read_trace(path: Path, keep_text: bool = False) -> Trace:
    """trace.csv → columns of int64 / float64, exactly the CSV's values (and its cells as text with
    keep_text). A last line without its newline (a run killed while writing) is dropped; a malformed line
    anywhere else is a TraceError."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise TraceError(f"cannot read {path}: {exc}") from None
    lines = text.split("\n")
    complete = text.endswith("\n")
    if complete:
        lines.pop()  # the empty string after the last newline
    if not lines or not lines[0]:
        raise TraceError(f"{path}: empty, no header")
    rows = list(csv.reader(lines))
    header = tuple(rows.pop(0))
    if len(set(header)) != len(header):
        raise TraceError(f"{path}: duplicate column names in the header")
    if "t" not in header:
        raise TraceError(f"{path}: no time column 't' in the header")
    dropped = False
    if rows and not complete:
        # a run killed while writing: the writer ends every row with its newline, so a last line
        # without one stopped part way — even with every comma there, its last value may be cut short
        rows.pop()
        dropped = True
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise TraceError(f"{path} line {i + 2}: {len(row)} values, the header has {len(header)}")
    if not rows:
        raise TraceError(f"{path}: no scans recorded")
    data = {name: _column(path, name, values) for name, values in zip(header, zip(*rows, strict=True), strict=True)}
    return Trace(header, data, dropped, rows if keep_text else None)


def _column(path: Path, name: str, values: tuple[str, ...]) -> np.ndarray:
    n = len(values)
    with contextlib.suppress(ValueError, OverflowError):
        return np.fromiter(map(int, values), dtype=np.int64, count=n)
    try:
        return np.fromiter(map(float, values), dtype=np.float64, count=n)
    except ValueError:
        for i, v in enumerate(values):
            try:
                float(v)
            except ValueError:
                raise TraceError(f"{path} line {i + 2}, column {name!r}: not a number: {v!r}") from None
        raise
