"""Declarative monitors: (signal, bound or predicate, hold time, states) → event.

A monitor watches one signal of the estimator while the FSM is in one of its states and raises
its event once the condition has held for `hold_s`. Coordination only: no control maths here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from .iec import TON
from .signals import Estimator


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

    def condition(self, est: Estimator) -> bool:
        v = self.signal(est)
        if self.bound_fn is not None:
            b = self.bound_fn(est)
            ok = v > b if self.above is not None else v < b
        else:
            ok = (self.above is None or v > self.above) and (self.below is None or v < self.below)
        return ok and (self.when is None or self.when(est))


@dataclass
class Firing:
    event: int
    name: str
    t_s: float
    value: float
    fault: bool


class MonitorBank:
    """Evaluates, each scan, only the monitors of the current state (indexed once at start-up)."""

    def __init__(self, monitors: list[Monitor]):
        self.monitors = monitors
        self._timers = [TON(m.hold_s) for m in monitors]
        states = {s for m in monitors for s in m.states}
        self._by_state = {s: [(m, t) for m, t in zip(monitors, self._timers, strict=True) if s in m.states]
                          for s in states}
        self._state: int | None = None

    def evaluate(self, est: Estimator, state: int, t_s: float) -> list[Firing]:
        if state != self._state:
            self.reset()  # a monitor's hold time starts anew with every state
            self._state = state
        fired: list[Firing] = []
        for m, ton in self._by_state.get(state, ()):
            if ton(m.condition(est), t_s):
                fired.append(Firing(m.event, m.name, t_s, m.signal(est), m.fault))
        return fired

    def reset(self) -> None:
        for ton in self._timers:
            ton(False, 0.0)
