"""Logging for `serve` and the line servers: stdlib `logging`, written off the caller's thread.

`setup_logging()` puts one `QueueHandler` on the root logger and a `QueueListener` thread behind
it that formats and writes (stderr or `--log-file`, `text` or `json`). A `logger.info()` from the
scan costs one record put on a bounded queue; when the queue is full (the writer is stuck on a
full disk, a blocked pipe) the record is dropped and counted, never waited for. Nothing happens at
import: call `setup_logging()` (or `setup_from_args()`), and `stop()` the returned handle (or use
it as a context manager) to flush and restore the previous root logger.

    --log-level  DEBUG|INFO|WARNING|ERROR (default INFO)
    --log-file   PATH (appended; default stderr)
    --log-format text|json (json: one object per line: ts, level, logger, thread, msg, and any
                 `extra={...}` fields, plus exc for a traceback)

Libraries that log every request at INFO (asyncua, pymodbus) are held at WARNING unless the level
is DEBUG.
"""

from __future__ import annotations

import argparse
import copy
import datetime
import json
import logging
import logging.handlers
import queue
import sys
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TextIO

LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
FORMATS = ("text", "json")
QUEUE_SIZE = 10_000
STOP_TIMEOUT_S = 30.0  # stop() waits this long for the writer to make room
CHATTY_LIBRARIES = ("asyncua", "pymodbus")
TEXT_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"

# The attributes every LogRecord has; anything else on a record came from `extra=`.
_RECORD_FIELDS = frozenset(vars(logging.LogRecord("", 0, "", 0, "", (), None))) | {"message", "asctime"}


_TRACEBACKS = logging.Formatter()


class JsonFormatter(logging.Formatter):
    """One JSON object per record, on one line."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": datetime.datetime.fromtimestamp(record.created, datetime.UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "thread": record.threadName,
            "msg": record.getMessage(),
        }
        for key, value in vars(record).items():
            if key not in _RECORD_FIELDS and not key.startswith("_"):
                out[key] = value
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        elif record.exc_text:
            out["exc"] = record.exc_text
        if record.stack_info:
            out["stack"] = self.formatStack(record.stack_info)
        return json.dumps(out, default=str, ensure_ascii=False)


class _DroppingQueueHandler(logging.handlers.QueueHandler):
    """A QueueHandler that never blocks: a full queue drops the record and counts it."""

    def __init__(self, q: queue.Queue[logging.LogRecord]) -> None:
        super().__init__(q)
        self.dropped = 0

    def prepare(self, record: logging.LogRecord) -> logging.LogRecord:
        """Merge the arguments now (they may change after the call) and keep the traceback as text,
        but leave the formatting to the writer's formatter (text or json)."""
        record = copy.copy(record)
        record.message = record.getMessage()
        record.msg, record.args = record.message, None
        if record.exc_info:
            if not record.exc_text:
                record.exc_text = _TRACEBACKS.formatException(record.exc_info)
            record.exc_info = None
        return record

    def enqueue(self, record: logging.LogRecord) -> None:
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1


class _Listener(logging.handlers.QueueListener):
    """stop() waits for room for its sentinel (the queue may be full of records still to write)."""

    def enqueue_sentinel(self) -> None:
        self.queue.put(self._sentinel, timeout=STOP_TIMEOUT_S)  # type: ignore[attr-defined]  # a queue.Queue; the stub hides _sentinel


class LoggingHandle:
    """What setup_logging() installed; stop() flushes the queue, closes the file, restores root."""

    def __init__(self, handler: _DroppingQueueHandler, listener: _Listener,
                 sink: logging.Handler, previous_level: int, library_levels: dict[str, int]) -> None:
        self.handler = handler
        self.listener = listener
        self.sink = sink
        self._previous_level = previous_level
        self._library_levels = library_levels
        self._lock = threading.Lock()
        self._stopped = False

    @property
    def dropped(self) -> int:
        """Records dropped because the queue was full."""
        return self.handler.dropped

    def stop(self) -> None:
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
        root = logging.getLogger()
        root.removeHandler(self.handler)
        root.setLevel(self._previous_level)
        for name, level in self._library_levels.items():
            logging.getLogger(name).setLevel(level)
        self.listener.stop()  # writes what is still queued, then ends the thread
        if self.handler.dropped:
            self.sink.handle(logging.makeLogRecord({
                "name": __name__, "levelno": logging.WARNING, "levelname": "WARNING",
                "msg": "%d log records dropped (queue full)", "args": (self.handler.dropped,),
            }))
        self.sink.close()

    def __enter__(self) -> LoggingHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def setup_logging(level: str | int = "INFO", file: Path | str | None = None, fmt: str = "text", *,
                  stream: TextIO | None = None, queue_size: int = QUEUE_SIZE,
                  quiet: Iterable[str] = CHATTY_LIBRARIES) -> LoggingHandle:
    """Route every logger through a queue to one writer thread. `stream` (default stderr) is used
    when `file` is None."""
    numeric = _level(level)
    if fmt not in FORMATS:
        raise ValueError(f"log format {fmt!r}: expected one of {', '.join(FORMATS)}")
    sink: logging.Handler
    if file is not None:
        path = Path(file)
        path.parent.mkdir(parents=True, exist_ok=True)
        sink = logging.FileHandler(path, mode="a", encoding="utf-8")
    else:
        sink = logging.StreamHandler(stream if stream is not None else sys.stderr)
    sink.setFormatter(JsonFormatter() if fmt == "json" else logging.Formatter(TEXT_FORMAT))
    q: queue.Queue[logging.LogRecord] = queue.Queue(maxsize=queue_size)
    handler = _DroppingQueueHandler(q)
    listener = _Listener(q, sink, respect_handler_level=False)
    root = logging.getLogger()
    previous = root.level
    library_levels: dict[str, int] = {}
    if numeric > logging.DEBUG:
        for name in quiet:
            lib = logging.getLogger(name)
            library_levels[name] = lib.level
            if lib.level < logging.WARNING:
                lib.setLevel(logging.WARNING)
    root.setLevel(numeric)
    root.addHandler(handler)
    listener.start()
    return LoggingHandle(handler, listener, sink, previous, library_levels)


def add_logging_arguments(parser: argparse.ArgumentParser) -> None:
    """--log-level, --log-file, --log-format on `parser`."""
    parser.add_argument("--log-level", default="INFO", type=str.upper, choices=LEVELS,
                        help="least severe level logged (default INFO)")
    parser.add_argument("--log-file", type=Path, default=None, help="append the log here (default stderr)")
    parser.add_argument("--log-format", default="text", choices=FORMATS, help="text (default) or json lines")


def setup_from_args(args: argparse.Namespace, **kwargs: Any) -> LoggingHandle:
    return setup_logging(args.log_level, args.log_file, args.log_format, **kwargs)


def _level(level: str | int) -> int:
    if isinstance(level, int):
        return level
    name = level.upper()
    if name not in LEVELS:
        raise ValueError(f"log level {level!r}: expected one of {', '.join(LEVELS)}")
    return int(getattr(logging, name))
