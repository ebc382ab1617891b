"""Declarative monitors: (signal, bound or predicate, hold time, states) → event.

A monitor watches one signal of the estimator while the FSM is in one of its states and raises
its event once the condition has held for `hold_s`. Coordination only: no control maths here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from plc.core.iec import TON
from plc.program.estimator import Estimator


@dataclass(frozen=True)
class Monitor:
    event: int  # task monitors 1..7; fault monitors carry a FaultCode and fault=True
    name: str
    signal: Callable[[Estimator], float]
    states: frozenset[int]
    above: float | None = None
    below: float | None = None
    when: Callable[[Estimator], bool] | None = None  # extra predicate that must also hold
    hold_s: float = 0.0
    fault: bool = False
    bound_fn: Callable[[Estimator], float] | None = field(default=None)  # a bound computed per scan



@dataclass
class Firing:
    event: int
    name: str
    t_s: float
    value: float
    fault: bool


def _compile(m: Monitor) -> Callable[[Estimator], bool]:
    """One closure per monitor, built once: the scan evaluates ~10 of them every millisecond."""
    sig, when, bound_fn = m.signal, m.when, m.bound_fn
    if bound_fn is not None:
        test = (lambda e: sig(e) > bound_fn(e)) if m.above is not None else (lambda e: sig(e) < bound_fn(e))
    elif m.above is not None and m.below is not None:
        lo, hi = m.above, m.below
        test = lambda e: lo < sig(e) < hi  # noqa: E731
    elif m.above is not None:
        above = m.above
        test = lambda e: sig(e) > above  # noqa: E731
    elif m.below is not None:
        below = m.below
        test = lambda e: sig(e) < below  # noqa: E731
    else:
        test = lambda e: True  # noqa: E731
    if when is None:
        return test
    return lambda e: test(e) and when(e)


class MonitorBank:
    """Evaluates, each scan, only the monitors of the current state (indexed once at start-up)."""

    def __init__(self, monitors: list[Monitor]):
        self.monitors = monitors
        self._timers = [TON(m.hold_s) for m in monitors]
        entries = [(m, _compile(m), t if m.hold_s > 0 else None) for m, t in zip(monitors, self._timers, strict=True)]
        states = {s for m in monitors for s in m.states}
        self._by_state = {s: [entry for entry in entries if s in entry[0].states] for s in states}
        self._state: int | None = None

    def evaluate(self, est: Estimator, state: int, t_s: float) -> list[Firing]:
        if state != self._state:
            self.reset()  # a monitor's hold time starts anew with every state
            self._state = state
        fired: list[Firing] = []
        for m, test, ton in self._by_state.get(state, ()):
            hit = test(est)
            if ton is not None:
                hit = ton(hit, t_s)
            if hit:
                fired.append(Firing(m.event, m.name, t_s, m.signal(est), m.fault))
        return fired

    def reset(self) -> None:
        for ton in self._timers:
            ton(False, 0.0)
