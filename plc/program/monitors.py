"""Declarative monitors: (signal, bound or predicate, hold time) → event, per task state.

A monitor watches one signal of the estimator while the FSM is in one of its states and raises
its event once the condition has held for `hold_s`. Coordination only: no control maths here.
Task monitors raise a `TaskEvent` (the paper's circled numbers), fault monitors a `FaultCode`:
two types, so a fault can never be taken for a transition.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from plc.core.faults import FaultCode
from plc.core.iec import TON
from plc.program.estimator import Estimator
from plc.program.fsm import TaskEvent

Event = TaskEvent | FaultCode


@dataclass(frozen=True)
class Monitor:
    event: Event
    name: str
    signal: Callable[[Estimator], float]
    states: frozenset[int] = frozenset()  # filled in by the program from the state spec it sits in
    above: float | None = None
    below: float | None = None
    when: Callable[[Estimator], bool] | None = None  # extra predicate that must also hold
    hold_s: float = 0.0
    bound_fn: Callable[[Estimator], float] | None = None  # a bound computed per scan
    reset: Callable[[], None] | None = None  # clears the monitor's own memory when its state is entered

    @property
    def fault(self) -> bool:
        return isinstance(self.event, FaultCode)


@dataclass
class Firing:
    event: Event
    name: str
    t_s: float
    value: float

    @property
    def fault(self) -> bool:
        return isinstance(self.event, FaultCode)


def _compile(m: Monitor) -> Callable[[Estimator], bool]:
    """One closure per monitor, built once: the scan evaluates ~10 of them every millisecond."""
    sig, when, bound_fn = m.signal, m.when, m.bound_fn
    test: Callable[[Estimator], bool]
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
        self._resets = {s: [m.reset for m in monitors if s in m.states and m.reset is not None] for s in states}
        self._state: int | None = None

    def evaluate(self, est: Estimator, state: int, t_s: float) -> list[Firing]:
        if state != self._state:
            self.reset()  # a monitor's hold time starts anew with every state
            for clear in self._resets.get(state, ()):
                clear()
            self._state = state
        fired: list[Firing] = []
        for m, test, ton in self._by_state.get(state, ()):
            hit = test(est)
            if ton is not None and (hit or ton.IN):  # a timer at rest that sees False stays at rest
                hit = ton(hit, t_s)
            if hit:
                fired.append(Firing(m.event, m.name, t_s, m.signal(est)))
        return fired

    def reset(self) -> None:
        for ton in self._timers:
            ton(False, 0.0)
