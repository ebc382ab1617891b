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


Evaluator = Callable[[Estimator, float], list[Firing]]


def _state_evaluator(state: int, entries: list[tuple[Monitor, TON | None]]) -> Evaluator:
    """The monitors of one state as one generated function, built once at start-up: each monitor's
    signal, bound, predicate and hold timer written out in line (a closure per monitor cost a call
    per monitor and scan, and the scan evaluates ~10 of them every millisecond). The order is the
    bank's: the signal first, then the bound, then the predicate, then the timer; a firing carries
    the value its bound was tested with."""
    ns: dict[str, object] = {"Firing": Firing}
    body = ["def evaluate(e, t):", "    fired = []"]
    for i, (m, ton) in enumerate(entries):
        ns.update({f"s{i}": m.signal, f"w{i}": m.when, f"f{i}": m.bound_fn, f"lo{i}": m.above, f"hi{i}": m.below,
                   f"T{i}": ton, f"E{i}": m.event, f"N{i}": m.name})
        if m.bound_fn is not None:
            test = f"v > f{i}(e)" if m.above is not None else f"v < f{i}(e)"
        elif m.above is not None and m.below is not None:
            test = f"lo{i} < v < hi{i}"
        elif m.above is not None:
            test = f"v > lo{i}"
        elif m.below is not None:
            test = f"v < hi{i}"
        else:
            test = ""  # no bound: the predicate alone decides, the signal is read for the firing only
        if test:
            body.append(f"    v = s{i}(e)")
            cond = f"{test} and w{i}(e)" if m.when is not None else test
        else:
            cond = f"w{i}(e)" if m.when is not None else "True"
        body.append(f"    h = {cond}")
        if ton is not None:  # a timer at rest that sees False stays at rest: not called
            body += [f"    if h or T{i}.IN:", f"        h = T{i}(h, t)"]
        body += ["    if h:", f"        fired.append(Firing(E{i}, N{i}, t, {'v' if test else f's{i}(e)'}))"]
    body.append("    return fired")
    exec(compile("\n".join(body), f"<monitors of state {state}>", "exec"), ns)  # noqa: S102 (our own text)
    return ns["evaluate"]  # type: ignore[return-value]


class MonitorBank:
    """Evaluates, each scan, only the monitors of the current state (indexed once at start-up)."""

    def __init__(self, monitors: list[Monitor]):
        self.monitors = monitors
        self._timers = [TON(m.hold_s) for m in monitors]
        entries = [(m, t if m.hold_s > 0 else None) for m, t in zip(monitors, self._timers, strict=True)]
        states = {s for m in monitors for s in m.states}
        self._by_state = {s: _state_evaluator(s, [entry for entry in entries if s in entry[0].states]) for s in states}
        self._resets = {s: [m.reset for m in monitors if s in m.states and m.reset is not None] for s in states}
        self._state: int | None = None

    def evaluate(self, est: Estimator, state: int, t_s: float) -> list[Firing]:
        if state != self._state:
            self.reset()  # a monitor's hold time starts anew with every state
            for clear in self._resets.get(state, ()):
                clear()
            self._state = state
        evaluate = self._by_state.get(state)
        return evaluate(est, t_s) if evaluate is not None else []

    def reset(self) -> None:
        for ton in self._timers:
            ton(False, 0.0)
