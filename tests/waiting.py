"""Waiting on a condition with a timeout — the one way the tests wait (never a bare sleep)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(cond: Callable[[], object], timeout_s: float = 2.0, poll: Callable[[], object] | None = None,
               interval_s: float = 0.0005) -> bool:
    """True as soon as cond() holds (calling poll() before each check), False after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if poll is not None:
            poll()
        if cond():
            return True
        time.sleep(interval_s)
    return False


def wait_for(predicate: Callable[[], object], timeout_s: float = 5.0, what: str = "condition",
             interval_s: float = 0.002) -> object:
    """predicate()'s first truthy value; AssertionError naming `what` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)
