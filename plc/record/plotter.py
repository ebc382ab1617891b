"""A run's plots drawn in a process of their own, beside the run.

Drawing the three PNGs of a run directory costs more than the scan loop that made them (measured on
the 2-core VM: matplotlib's import 0.36 s, the drawing 0.6 s, the loop 0.66 s of a default run).
`RunPlotter` starts a process (multiprocessing, spawn: nothing inherited but what it imports) when
the run starts; it imports matplotlib on the other core while the scan runs, and draws once the
summary exists, while this process writes trace.csv. It gets only the columns the plots read, as
numpy arrays (one pickle of ≈ 1 MB), and draws with the same functions as the in-process path
(plc.record.report.write_run_plots): the same PNG bytes.

If the process cannot start, dies or fails, the plots are drawn here instead and one warning line says
why: the run directory is complete either way. Not for runs inside a daemonic worker (a sweep's
processes may not have children): the caller asks for it (the `run` verb does).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from plc.core.processes import sigint_ignored
from plc.record.report import plot_columns, write_run_plots
from plc.record.trace import Columns, Trace

log = logging.getLogger(__name__)

DRAW_TIMEOUT_S = 120.0  # three PNGs take ≈ 1 s; this is for a machine busy with other work


def _serve(conn: Connection) -> None:
    """The plot process: import the drawing stack, draw one run's plots, answer, exit."""
    from plc.record.figures import preload

    preload()
    try:
        msg = conn.recv()
    except EOFError:
        return  # the run ended without plots (it failed before its summary)
    if msg is None:
        return
    out_dir, summary, trace = msg
    try:
        conn.send(("ok", write_run_plots(out_dir, summary, trace)))
    except Exception as exc:  # noqa: BLE001 - reported to the run's process, which draws the plots itself
        conn.send(("err", f"{type(exc).__name__}: {exc}"))


class RunPlotter:
    def __init__(self) -> None:
        self._conn: Connection | None = None
        self._proc: mp.process.BaseProcess | None = None
        self._request: tuple[Path, dict, Columns] | None = None
        try:
            ctx = mp.get_context("spawn")
            self._conn, child = ctx.Pipe()
            self._proc = ctx.Process(target=_serve, args=(child,), name="cablecell-plots", daemon=True)
            with sigint_ignored():  # a terminal's Ctrl-C is for the run: it stops us in order
                self._proc.start()
            child.close()
        except (OSError, AssertionError) as exc:  # AssertionError: a daemonic process may not have children
            log.warning("plots drawn in this process: the plot process did not start (%s)", exc)
            self.close()

    def draw(self, out_dir: Path, summary: dict, trace: Columns) -> None:
        """Hand the plots over; wait() collects them (or draws them here)."""
        self._request = (out_dir, summary, trace)
        if self._conn is None:
            return
        names = plot_columns(trace.columns)
        subset = Trace(names, {n: np.asarray(trace.column(n)) for n in names})
        try:
            self._conn.send((out_dir, summary, subset))
        except (OSError, ValueError) as exc:
            log.warning("plots drawn in this process: the plot process is gone (%s)", exc)
            self.close()

    def wait(self) -> list[str]:
        """The plot files written (names in the run directory), by the plot process or here."""
        if self._request is None:
            raise RuntimeError("RunPlotter.wait() before draw()")
        reply = None
        if self._conn is not None:
            try:
                if self._conn.poll(DRAW_TIMEOUT_S):
                    reply = self._conn.recv()
                else:
                    log.warning("plots drawn in this process: the plot process took over %.0f s", DRAW_TIMEOUT_S)
            except (EOFError, OSError) as exc:
                log.warning("plots drawn in this process: the plot process ended without them (%s)",
                            exc or "no reply")
        self.close()
        if reply is not None and reply[0] == "ok":
            return list(reply[1])
        if reply is not None:
            log.warning("plots drawn in this process: the plot process failed (%s)", reply[1])
        return write_run_plots(*self._request)

    def close(self) -> None:
        """Stop the process (it exits by itself after answering) and release the pipe."""
        if self._conn is not None:
            with contextlib.suppress(OSError, ValueError):
                self._conn.send(None)  # not needed any more (a run that failed before its summary)
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
            self._proc = None
