"""IEC 61131-3 standard function blocks the program needs, with IEC semantics."""

from __future__ import annotations


class R_TRIG:
    """Rising edge: Q is true for the one call in which CLK goes from false to true."""

    __slots__ = ("_m", "Q")

    def __init__(self) -> None:
        self._m = False
        self.Q = False

    def __call__(self, clk: bool) -> bool:
        self.Q = clk and not self._m
        self._m = clk
        return self.Q


class F_TRIG:
    """Falling edge: Q is true for the one call in which CLK goes from true to false."""

    __slots__ = ("_m", "Q")

    def __init__(self) -> None:
        self._m = False
        self.Q = False

    def __call__(self, clk: bool) -> bool:
        self.Q = (not clk) and self._m
        self._m = clk
        return self.Q


class TON:
    """On-delay timer: Q goes true once IN has been true for PT; IN false resets ET and Q.

    Time is passed in (the scan's time), so the block is deterministic in co-simulation.
    """

    __slots__ = ("PT", "_start", "IN", "Q", "ET")

    def __init__(self, pt_s: float) -> None:
        self.PT = pt_s
        self._start: float | None = None
        self.IN = False  # the last input: a timer whose IN is false is at rest (a False call changes nothing)
        self.Q = False
        self.ET = 0.0

    def __call__(self, in_: bool, t_s: float) -> bool:
        self.IN = in_
        if not in_:
            self._start = None
            self.Q = False
            self.ET = 0.0
            return False
        if self._start is None:
            self._start = t_s
        self.ET = min(t_s - self._start, self.PT)
        self.Q = t_s - self._start >= self.PT - 1e-12
        return self.Q
