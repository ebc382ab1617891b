"""Trace: one row per scan (time, state, the whole image, and ground truth on simulated targets).

Rows are captured in memory during the scan (a tuple append) and written out in blocks; floats
are written with repr(), the shortest text that reads back bit for bit, so the same config gives
the same file. Pending rows are written and fsync'd at least every `flush_every_s` of wall time, so a killed run
leaves a readable trace.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

from plc.core.images import INPUT_COLUMNS, OUTPUT_COLUMNS, InputImage, OutputImage, input_row, output_row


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
        self._fmt = ",".join(["%r"] * len(self.columns)) + "\n"  # one C-level format per row: 2× map(repr)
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

    @rows.setter
    def rows(self, rows: list[tuple]) -> None:  # a trace read back from trace.csv
        self._rows = list(rows)
        self._raw = [()] * len(self._rows)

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
