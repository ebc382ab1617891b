"""Statistics of timing samples, shared by the runtime and the drivers' own profiling."""

from __future__ import annotations

import math
from collections.abc import Iterable


def percentile_us(data: Iterable[int], q: float) -> float:
    """The q-th percentile (nearest rank, rounded up) of nanosecond samples, in µs; data not empty."""
    s = sorted(data)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100 * len(s)) - 1))] / 1000.0
