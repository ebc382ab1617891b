"""Real-time mode of a paced scan (`scan.realtime: true`): what a soft-PLC runtime does on Linux.

- SCHED_FIFO at `scan.realtime_priority` for the scan thread only (the other threads and the line
  servers' process stay under the normal scheduler, so they cannot pre-empt the scan);
- the scan thread pinned to one CPU (`scan.realtime_cpu`, default the last one): no migration, warm
  caches;
- `mlockall`: no page fault on the scan's path (the interpreter's heap is locked as it grows);
- the garbage collector's start-up objects frozen (ScanRuntime.run does that in every mode);
- the last `scan.spin_s` before each deadline spent spinning: a sleep wakes up late by the timer
  slack and the scheduler's wake-up latency, a spin leaves the moment the deadline passes.

Where the process may not do this (no CAP_SYS_NICE, RLIMIT_RTPRIO 0, a container without the
capability), one warning line and the plain mode: nothing half-applied.
"""

from __future__ import annotations

import ctypes
import logging
import os
from dataclasses import dataclass

from plc.config.schema import Scan

log = logging.getLogger(__name__)

_MCL_CURRENT, _MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux


@dataclass(frozen=True)
class Realtime:
    """What was applied to the scan thread, to be undone by `leave`."""

    policy: int
    param: os.sched_param
    affinity: set[int]
    locked: bool
    spin_ns: int


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


def enter(scan: Scan) -> Realtime | None:
    """Apply scan.realtime_* to the calling thread; None (and one warning) where it is not allowed."""
    priority, cpu, spin_s = scan.realtime_priority, scan.realtime_cpu, scan.spin_s
    if not hasattr(os, "sched_setscheduler"):
        log.warning("scan.realtime: not available on this platform; running the plain paced scan")
        return None
    policy, param, affinity = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    cpus = sorted(affinity)
    chosen = cpus[-1] if cpu is None else cpu
    try:
        if chosen not in affinity:
            raise OSError(f"CPU {chosen} is not among this process's CPUs {cpus}")
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:  # PermissionError among them
        log.warning("scan.realtime: SCHED_FIFO priority %d not permitted (%s); running the plain paced scan",
                    priority, exc)
        return None
    os.sched_setaffinity(0, {chosen})
    locked = _libc().mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0
    if not locked:
        log.warning("scan.realtime: mlockall failed (%s); pages may fault", os.strerror(ctypes.get_errno()))
    log.info("scan.realtime: SCHED_FIFO %d on CPU %d, memory %slocked, spin %.0f us", priority, chosen,
             "" if locked else "not ", spin_s * 1e6)
    return Realtime(policy, param, affinity, locked, int(spin_s * 1e9))


def leave(rt: Realtime) -> None:
    """Back to the thread's scheduling before `enter` (a run may be followed by other work)."""
    if rt.locked:
        _libc().munlockall()
    os.sched_setaffinity(0, rt.affinity)
    os.sched_setscheduler(0, rt.policy, rt.param)
