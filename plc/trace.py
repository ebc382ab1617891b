"""Trace: one row per scan (time, state, the whole image, and ground truth on simulated targets).

Rows are captured in memory during the scan (a tuple append) and written out in blocks; floats
are written with repr(), the shortest text that reads back bit for bit, so the same config gives
the same file. `flush_every` rows are written and fsync'd at a time so a killed run leaves a
readable trace.
"""

from __future__ import annotations

import os
from pathlib import Path

from .image import INPUT_COLUMNS, OUTPUT_COLUMNS, InputImage, OutputImage, input_row, output_row


class TraceWriter:
    def __init__(self, path: Path | None, truth_names: tuple[str, ...], flush_every: int):
        self.columns = ("t", "state", "monitor", *INPUT_COLUMNS[1:], *OUTPUT_COLUMNS, *truth_names)
        self.rows: list[tuple] = []
        self.flush_every = max(1, flush_every)
        self.path = path
        self._fh = None
        self.rows_written = 0
        if path is not None:
            self._fh = open(path, "w", buffering=1 << 20)  # noqa: SIM115 (kept open for the run)
            self._fh.write(",".join(self.columns) + "\n")

    def record(self, img: InputImage, out: OutputImage, state: int, monitor: int, truth: tuple) -> None:
        row = (img.t_s, state, monitor, *input_row(img)[1:], *output_row(out), *truth)
        self.rows.append(row)
        if self._fh is not None and len(self.rows) - self.rows_written >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        if self._fh is None:
            return
        write = self._fh.write
        for row in self.rows[self.rows_written:]:
            write(",".join(map(repr, row)) + "\n")
        self.rows_written = len(self.rows)
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self.flush()
            self._fh.close()
            self._fh = None

    def column(self, name: str) -> list:
        i = self.columns.index(name)
        return [r[i] for r in self.rows]
