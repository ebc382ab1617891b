"""The status snapshot the line servers (OPC UA, metrics) publish: a superset of `CellStatus`.

`CellStatus` (registers.py) is what fits the Modbus input registers. The OPC UA address space and
the Prometheus metrics also carry the supply-side energies, the persisted totals, the PackML unit
mode and machine speed, and cumulative counters (overruns, faults by code) that a periodic reader
must not lose between two samples. `LineStatus` adds those; `LineStatus.from_cell_status()` lifts a
`CellStatus` with the extra fields given by keyword.

Frozen and slotted: the owner builds a new one and publishes the reference; a reader never sees a
half-updated snapshot.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from plc.core.faults import FaultCode
from plc.line.packml import State
from plc.line.registers import CellStatus

# PackML unit modes (PackTags v3 UnitModeCurrent): 1 Production, 2 Maintenance, 3 Manual.
UNIT_MODE_PRODUCTION = 1
UNIT_MODE_MAINTENANCE = 2
UNIT_MODE_MANUAL = 3

# States in which a cycle is in progress.
CYCLE_STATES: frozenset[State] = frozenset(
    {State.STARTING, State.EXECUTE, State.HOLDING, State.HELD, State.UNHOLDING}
)
# States a cycle reaches only once it is over (Idle is not one: it is also the state before Start).
CYCLE_END_STATES: frozenset[State] = frozenset(
    {State.COMPLETING, State.COMPLETE, State.STOPPING, State.STOPPED, State.ABORTING, State.ABORTED, State.CLEARING}
)


@dataclass(frozen=True, slots=True)
class LineStatus:
    """One snapshot of the cell for the line servers. Energies in J, positions in m."""

    state: State = State.STOPPED
    fault: int = 0  # plc.faults.FaultCode (0 none); OPC UA Admin/StopReason
    stop_reason_text: str = ""  # "" → the fault code's name (see `stop_reason`)
    cycles_done: int = 0  # completed cycles, persisted
    cycles_this_run: int = 0  # completed since serve started (PackML "current job" count)
    last_cycle_energy_J: float = 0.0  # headline measure (motors + brakes)
    last_cycle_supply_energy_J: float = 0.0  # supply measure
    energy_total_J: float = 0.0  # persisted sum of the completed cycles' headline energies
    supply_energy_total_J: float = 0.0  # persisted sum of their supply energies
    box_x_m: float = 0.0
    box_y_m: float = 0.0
    unit_mode: int = UNIT_MODE_PRODUCTION
    mach_speed: float = 0.0  # set machine speed, cycles per minute
    cur_mach_speed: float = 0.0  # current machine speed, cycles per minute
    equipment_blocked: bool = False
    equipment_starved: bool = False
    scan_overruns: int = 0  # cumulative since serve started
    fault_counts: tuple[tuple[int, int], ...] = ()  # cumulative (fault code, count), since serve started

    def __post_init__(self) -> None:
        State(self.state)  # a status that is not a PackML state is a program bug
        if self.fault < 0:
            raise ValueError(f"fault {self.fault} is negative")

    @property
    def stop_reason(self) -> str:
        """The text for Admin/StopReasonText: the explicit one, else the fault code's name."""
        if self.stop_reason_text or not self.fault:
            return self.stop_reason_text
        try:
            return FaultCode(self.fault).name.lower()
        except ValueError:
            return f"fault {self.fault}"

    @classmethod
    def from_cell_status(cls, status: CellStatus, **extra: Any) -> LineStatus:
        """The fields the Modbus snapshot has, plus `extra` (any other LineStatus field)."""
        return cls(
            state=status.state,
            fault=status.fault,
            cycles_done=status.cycles_done,
            last_cycle_energy_J=status.last_cycle_energy_J,
            box_x_m=status.box_x_m,
            box_y_m=status.box_y_m,
            **extra,
        )


LINE_STATUS_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(LineStatus))


def as_line_status(status: LineStatus | CellStatus) -> LineStatus:
    """Accept either snapshot: a CellStatus is lifted with defaults for the fields it lacks."""
    if isinstance(status, LineStatus):
        return status
    if isinstance(status, CellStatus):
        return LineStatus.from_cell_status(status)
    raise TypeError(f"expected LineStatus or CellStatus, got {type(status).__name__}")
