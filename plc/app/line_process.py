"""`python -m plc.app.line_process`: the line-server process `serve` starts (plc/line/server_process.py).

Its options come as one JSON object on stdin. Logging goes where serve's goes (--log-level,
--log-file, --log-format), through the same queued handler."""

from __future__ import annotations

import contextlib
import os
import signal
import sys

from plc.app.logs import setup_logging
from plc.line.server_process import ServerOptions, die_with_parent, raise_file_limit, serve_line

LINE_NICE = 10


def main() -> int:
    opts = ServerOptions.from_json(sys.stdin.read())
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the scan process: it stops us in order
    raise_file_limit()
    # below the scan process in the CPU scheduler: a client flood makes this process busy, and on a
    # machine with few cores that must not take the scan's core (CFS weight ≈ 1/10 at nice 10)
    with contextlib.suppress(OSError):
        os.nice(LINE_NICE)
    handle = setup_logging(opts.log_level, opts.log_file, opts.log_format)
    try:
        return serve_line(opts)
    finally:
        handle.stop()


if __name__ == "__main__":
    sys.exit(main())
