"""The task FSM: a transition table (state, event) → state. It coordinates; it computes nothing."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum


class TaskState(IntEnum):
    STARTUP = 0
    LIFT = 1
    SWING = 2       # swing method
    DROP = 3
    CLEAR = 4       # fine-position: clear the ground
    SLIDE = 5       # fine-position: slide to the neighbour
    PLACE = 6       # fine-position: down along the neighbour
    DONE = 7
    TRANSPORT = 12  # PTP: horizontal transport
    SHIFT = 15      # PTP: horizontal move to the final x
    FAULT = 99


@dataclass
class Fsm:
    table: dict[tuple[TaskState, int], TaskState]
    state: TaskState = TaskState.STARTUP
    entered_t_s: float = 0.0
    history: list[tuple[float, TaskState]] = field(default_factory=list)

    def step(self, events: list[int], t_s: float) -> int | None:
        """Take the first transition the events allow; the event taken, or None."""
        for ev in events:
            nxt = self.table.get((self.state, ev))
            if nxt is not None:
                self.go(nxt, t_s)
                return ev
        return None

    def go(self, state: TaskState, t_s: float) -> None:
        self.state = state
        self.entered_t_s = t_s
        self.history.append((t_s, state))

    def time_in_state(self, t_s: float) -> float:
        return t_s - self.entered_t_s
