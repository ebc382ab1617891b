"""Helper processes (the plot process, the virtual cell's plant process) and Ctrl-C.

A terminal's Ctrl-C sends SIGINT to its whole foreground process group: to a spawned helper as well
as to the process that started it. A helper that raised KeyboardInterrupt there would print a
traceback from wherever it was (its imports, its select()) and die under its owner, which stops its
helpers in order on the way out. So helpers start with SIGINT ignored: the disposition survives
exec, and Python then installs no KeyboardInterrupt handler in them.

A process whose work is done and whose output is written may end without the interpreter's teardown
(`exit_now`): with a run's memory or matplotlib loaded, freeing it all took 0.1-0.2 s.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import NoReturn


def exit_now(code: int) -> NoReturn:
    """End this process at once (os._exit): the log handlers closed and stdout/stderr flushed first.
    Only for a process that has stopped every process, thread and file it started itself."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """SIGINT ignored in this process while a helper is started in the block (from the main thread;
    signal handlers are its alone, and a run on another thread is not at a terminal)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
