"""Waiting on a condition with a timeout — the one way the tests wait (never a bare sleep).

Every wait returns as soon as its condition holds, so a long timeout costs nothing when things work;
MIN_WAIT_S is the floor of every timeout, generous for a loaded 2-core CI machine.
"""

from __future__ import annotations

import time
from collections.abc import Callable

MIN_WAIT_S = 60.0


def wait_until(cond: Callable[[], object], timeout_s: float = 2.0, poll: Callable[[], object] | None = None,
               interval_s: float = 0.0005) -> bool:
    """True as soon as cond() holds (calling poll() before each check), False after timeout_s (at least
    MIN_WAIT_S)."""
    deadline = time.monotonic() + max(timeout_s, MIN_WAIT_S)
    while time.monotonic() < deadline:
        if poll is not None:
            poll()
        if cond():
            return True
        time.sleep(interval_s)
    return False


def wait_for(predicate: Callable[[], object], timeout_s: float = 5.0, what: str = "condition",
             interval_s: float = 0.002) -> object:
    """predicate()'s first truthy value; AssertionError naming `what` after timeout_s (at least MIN_WAIT_S)."""
    timeout_s = max(timeout_s, MIN_WAIT_S)
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)
