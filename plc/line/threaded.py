"""A line server's lifecycle: an asyncio server on a daemon thread with its own event loop.

pymodbus and asyncua each need a running loop in their thread; the scan's side never touches it.
A subclass gives `_run()` (it creates the loop, sets `_loop` and `_stop_event`, sets `_address` and
`_ready` once listening, or `_start_error` and `_ready` when it cannot) and names itself.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Self


class ThreadedServer:
    error: type[Exception] = RuntimeError  # what start/stop/address raise
    kind = "line"  # "Modbus", "OPC UA": for the messages
    thread_name = "line-server"
    start_timeout_s = 5.0
    stop_timeout_s = 5.0
    _thread: threading.Thread | None
    _loop: asyncio.AbstractEventLoop | None
    _stop_event: asyncio.Event | None
    _ready: threading.Event
    _start_error: BaseException | None
    _address: tuple[str, int] | None

    def _init_thread(self) -> None:
        self._thread = None
        self._loop = None
        self._stop_event = None
        self._ready = threading.Event()
        self._start_error = None
        self._address = None

    def _run(self) -> None:
        raise NotImplementedError

    def _where(self) -> str:
        """Where it was asked to listen (for the start error)."""
        raise NotImplementedError

    def _before_start(self) -> None:
        """Reset what a start must begin from (called before the thread starts)."""

    def start(self) -> None:
        if self._thread is not None:
            raise self.error("already started")
        self._ready.clear()
        self._start_error = None
        self._address = None
        self._before_start()
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()
        if not self._ready.wait(self.start_timeout_s):
            raise self.error(f"{self.kind} server did not start in time")
        if self._start_error is not None:
            self._thread.join(self.stop_timeout_s)
            self._thread = None
            raise self.error(f"cannot serve {self.kind} on {self._where()}: {self._start_error}") from self._start_error

    def stop(self) -> None:
        """End the server and its thread; the port is free after."""
        thread, loop, ev = self._thread, self._loop, self._stop_event
        if thread is None:
            return
        if loop is not None and ev is not None and thread.is_alive():
            loop.call_soon_threadsafe(ev.set)
        thread.join(self.stop_timeout_s)
        if thread.is_alive():
            raise self.error(f"{self.kind} server thread did not stop")
        self._thread = None

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port) once started."""
        if self._address is None:
            raise self.error("not started")
        return self._address

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()
