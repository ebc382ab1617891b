"""The line interface's Modbus register map (DESIGN §4.4) as plain codec functions, no I/O.

Holding registers (line PLC writes, protocol addresses 0-based):
    0 command         PackML command number (1 Reset, 2 Start, 3 Stop, 4 Hold, 5 Unhold, 8 Abort, 9 Clear)
    1 command_seq     any new value submits `command`
    2 line_heartbeat  changed by the line PLC at least every heartbeat_timeout_s
    3 controller      0 swing, 1 PTP
    4 target_x_mm     int16, 0.1 mm units, strictly inside geometry.workspace_x_m

Input registers (cell writes, read-only):
    0 state                 PackML state number
    1 command_ack           last accepted command_seq
    2 cell_heartbeat        increments at least every line.cell_heartbeat_s
    3 monitor               id of the last monitor that fired (0-7)
    4 fault                 plc.faults.FaultCode, 0 none
    5-6 cycles_done         UINT32, high word first
    7-8 last_cycle_energy   UINT32, high word first, 0.01 J
    9 box_x_01mm            int16, 0.1 mm
    10 box_y_01mm           int16, 0.1 mm
    11 command_nak          last *refused* command_seq, so the line can tell "refused" from "not
                            yet seen" without waiting for a timeout
    12-13 last_cycle_supply_energy  UINT32, high word first, 0.01 J: the supply measure (the drives'
                            DC input + coils, summary energy_J.supply_total) beside 7-8's headline

Write rules: a write touching any address outside 0-4 gets exception 2 and changes nothing; a
written value out of range gets exception 3 and changes nothing (the whole request is refused,
never half-applied).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from plc.line.packml import Command, State

# -- addresses ------------------------------------------------------------------------------------
HR_COMMAND = 0
HR_COMMAND_SEQ = 1
HR_LINE_HEARTBEAT = 2
HR_CONTROLLER = 3
HR_TARGET_X = 4
HR_COUNT = 5

IR_STATE = 0
IR_COMMAND_ACK = 1
IR_CELL_HEARTBEAT = 2
IR_MONITOR = 3
IR_FAULT = 4
IR_CYCLES_DONE = 5  # 5-6
IR_ENERGY = 7  # 7-8
IR_BOX_X = 9
IR_BOX_Y = 10
IR_COMMAND_NAK = 11
IR_SUPPLY_ENERGY = 12  # 12-13
IR_COUNT = 14
IR_DESIGN_COUNT = 11  # the §4.4 block 0-10 that every line integrator reads

# -- scaling --------------------------------------------------------------------------------------
M_PER_01MM = 1e-4  # one count of a position register in metres (0.1 mm)
J_PER_CJ = 0.01  # one count of the energy register in joules

CONTROLLER_SWING = 0
CONTROLLER_PTP = 1
CONTROLLERS: tuple[str, ...] = ("swing", "ptp")  # index = register value

MONITOR_MAX = 7
INT16_MIN, INT16_MAX = -0x8000, 0x7FFF
U16_MASK = 0xFFFF
U32_MAX = 0xFFFF_FFFF


class ModbusError(IntEnum):
    """The Modbus exception codes this map answers with."""

    ILLEGAL_ADDRESS = 2  # ILLEGAL DATA ADDRESS
    ILLEGAL_VALUE = 3  # ILLEGAL DATA VALUE


class RegisterError(Exception):
    """A request the map refuses; `code` is the Modbus exception code to answer with."""

    def __init__(self, code: ModbusError, message: str) -> None:
        super().__init__(message)
        self.code = code


# -- word helpers ---------------------------------------------------------------------------------
def int16_to_word(value: int) -> int:
    """Signed int16 → register word (two's complement)."""
    if not INT16_MIN <= value <= INT16_MAX:
        raise ValueError(f"{value} does not fit int16")
    return value & U16_MASK


def word_to_int16(word: int) -> int:
    """Register word → signed int16 (two's complement)."""
    word &= U16_MASK
    return word - 0x10000 if word & 0x8000 else word


def u32_to_words(value: int) -> tuple[int, int]:
    """UINT32 → (high word, low word): high word first, as DESIGN §4.4 fixes."""
    if not 0 <= value <= U32_MAX:
        raise ValueError(f"{value} does not fit UINT32")
    return (value >> 16) & U16_MASK, value & U16_MASK


def words_to_u32(high: int, low: int) -> int:
    return ((high & U16_MASK) << 16) | (low & U16_MASK)


def m_to_01mm(x_m: float) -> int:
    """Metres → 0.1 mm counts, saturated to int16 (±3.2767 m) so a wild camera value can never
    make the status encoding raise inside the scan."""
    counts = round(x_m / M_PER_01MM)
    return INT16_MIN if counts < INT16_MIN else INT16_MAX if counts > INT16_MAX else counts


def j_to_cj(energy_J: float) -> int:
    """Joules → 0.01 J counts, saturated to UINT32 (≈ 42.9 MJ) and clipped at 0 (consumed energy)."""
    counts = round(energy_J / J_PER_CJ)
    return 0 if counts < 0 else U32_MAX if counts > U32_MAX else counts


# -- cell → line ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class CellStatus:
    """What the scan publishes every cycle (input registers)."""

    state: State
    command_ack: int = 0  # last accepted command_seq
    cell_heartbeat: int = 0  # wraps at 2^16
    monitor: int = 0  # last monitor that fired, 0-7
    fault: int = 0  # plc.faults.FaultCode
    cycles_done: int = 0  # wraps at 2^32
    last_cycle_energy_J: float = 0.0
    box_x_m: float = 0.0
    box_y_m: float = 0.0
    command_nak: int = 0  # last refused command_seq (register 11)
    last_cycle_supply_energy_J: float = 0.0  # registers 12-13

    def __post_init__(self) -> None:
        # Cheap checks (≈ 0.3 µs): a status that cannot be encoded is a program bug, caught here
        # rather than published as garbage to the line.
        if self.state not in _STATE_NUMBERS:
            raise ValueError(f"state {self.state} is not a PackML state")
        if not 0 <= self.monitor <= MONITOR_MAX:
            raise ValueError(f"monitor {self.monitor} outside 0-{MONITOR_MAX}")
        if not 0 <= self.fault <= U16_MASK:
            raise ValueError(f"fault {self.fault} does not fit a register")


_STATE_NUMBERS: frozenset[int] = frozenset(int(s) for s in State)


def encode_status(status: CellStatus) -> tuple[int, ...]:
    """CellStatus → the IR_COUNT input-register words."""
    cycles_hi, cycles_lo = u32_to_words(status.cycles_done & U32_MAX)
    energy_hi, energy_lo = u32_to_words(j_to_cj(status.last_cycle_energy_J))
    supply_hi, supply_lo = u32_to_words(j_to_cj(status.last_cycle_supply_energy_J))
    return (
        int(status.state),
        status.command_ack & U16_MASK,
        status.cell_heartbeat & U16_MASK,
        status.monitor,
        status.fault,
        cycles_hi,
        cycles_lo,
        energy_hi,
        energy_lo,
        m_to_01mm(status.box_x_m) & U16_MASK,
        m_to_01mm(status.box_y_m) & U16_MASK,
        status.command_nak & U16_MASK,
        supply_hi,
        supply_lo,
    )


def decode_status(words: Sequence[int]) -> CellStatus:
    """Input-register words (11 of the §4.4 block, or all IR_COUNT) → CellStatus, for masters."""
    if len(words) < IR_DESIGN_COUNT:
        raise ValueError(f"need at least {IR_DESIGN_COUNT} input registers, got {len(words)}")
    return CellStatus(
        state=State(words[IR_STATE]),
        command_ack=words[IR_COMMAND_ACK],
        cell_heartbeat=words[IR_CELL_HEARTBEAT],
        monitor=words[IR_MONITOR],
        fault=words[IR_FAULT],
        cycles_done=words_to_u32(words[IR_CYCLES_DONE], words[IR_CYCLES_DONE + 1]),
        last_cycle_energy_J=words_to_u32(words[IR_ENERGY], words[IR_ENERGY + 1]) * J_PER_CJ,
        box_x_m=word_to_int16(words[IR_BOX_X]) * M_PER_01MM,
        box_y_m=word_to_int16(words[IR_BOX_Y]) * M_PER_01MM,
        command_nak=words[IR_COMMAND_NAK] if len(words) > IR_COMMAND_NAK else 0,
        last_cycle_supply_energy_J=(words_to_u32(words[IR_SUPPLY_ENERGY], words[IR_SUPPLY_ENERGY + 1]) * J_PER_CJ
                                    if len(words) > IR_SUPPLY_ENERGY + 1 else 0.0),
    )


# -- line → cell ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class LineCommands:
    """What the scan receives every cycle from exchange()."""

    command: Command | None  # the submitted command, None when command_seq did not change
    command_seq: int  # the command_seq that submitted `command` (the latest one when None)
    controller: int  # CONTROLLER_SWING or CONTROLLER_PTP
    target_x_m: float
    heartbeat_age_s: float  # since line_heartbeat last changed (or since the server started)
    heartbeat_stale: bool  # heartbeat_age_s > line.heartbeat_timeout_s

    @property
    def controller_name(self) -> str:
        return CONTROLLERS[self.controller]


@dataclass(frozen=True, slots=True)
class HoldingImage:
    """The holding registers decoded (raw units)."""

    command: int
    command_seq: int
    line_heartbeat: int
    controller: int
    target_x_01mm: int  # signed

    @property
    def target_x_m(self) -> float:
        return self.target_x_01mm * M_PER_01MM


def decode_holding(words: Sequence[int]) -> HoldingImage:
    return HoldingImage(
        command=words[HR_COMMAND],
        command_seq=words[HR_COMMAND_SEQ],
        line_heartbeat=words[HR_LINE_HEARTBEAT],
        controller=words[HR_CONTROLLER],
        target_x_01mm=word_to_int16(words[HR_TARGET_X]),
    )


def encode_holding(image: HoldingImage) -> tuple[int, ...]:
    return (
        image.command & U16_MASK,
        image.command_seq & U16_MASK,
        image.line_heartbeat & U16_MASK,
        image.controller & U16_MASK,
        int16_to_word(image.target_x_01mm),
    )


@dataclass(frozen=True, slots=True)
class TargetLimits:
    """Open interval of legal target_x_mm counts, from geometry.workspace_x_m. Strict, like the
    config validator's check of task.target_x, so Modbus cannot set a target the config refuses."""

    lo_01mm: int
    hi_01mm: int

    @classmethod
    def from_workspace(cls, workspace_x_m: tuple[float, float]) -> TargetLimits:
        lo, hi = (round(x / M_PER_01MM) for x in workspace_x_m)
        return cls(max(lo, INT16_MIN - 1), min(hi, INT16_MAX + 1))

    def contains(self, counts: int) -> bool:
        return self.lo_01mm < counts < self.hi_01mm


_COMMAND_NUMBERS: frozenset[int] = frozenset(int(c) for c in Command)


def apply_holding_write(
    current: Sequence[int], address: int, values: Sequence[int], limits: TargetLimits
) -> tuple[int, ...]:
    """Validate a write of `values` at `address` against the map and return the new holding
    words. Raises RegisterError (code 2 or 3) and leaves `current` untouched on any violation."""
    if not values:
        raise RegisterError(ModbusError.ILLEGAL_VALUE, "empty write")
    if address < 0 or address + len(values) > HR_COUNT:
        raise RegisterError(
            ModbusError.ILLEGAL_ADDRESS,
            f"holding registers {address}-{address + len(values) - 1} outside the map 0-{HR_COUNT - 1}",
        )
    new = list(current)
    for i, word in enumerate(values):
        if not 0 <= word <= U16_MASK:
            raise RegisterError(ModbusError.ILLEGAL_VALUE, f"register {address + i}: {word} is not a word")
        new[address + i] = word
    written = range(address, address + len(values))
    if HR_COMMAND in written and new[HR_COMMAND] not in _COMMAND_NUMBERS:
        raise RegisterError(ModbusError.ILLEGAL_VALUE, f"command {new[HR_COMMAND]} is not a PackML command")
    if new[HR_COMMAND_SEQ] != current[HR_COMMAND_SEQ] and new[HR_COMMAND] not in _COMMAND_NUMBERS:
        # Submitting the power-on value 0 (no command yet) would be a silent no-op: refuse it.
        raise RegisterError(
            ModbusError.ILLEGAL_VALUE, "command_seq changed but command is not a PackML command"
        )
    if HR_CONTROLLER in written and new[HR_CONTROLLER] not in (CONTROLLER_SWING, CONTROLLER_PTP):
        raise RegisterError(ModbusError.ILLEGAL_VALUE, f"controller {new[HR_CONTROLLER]} is not 0 or 1")
    if HR_TARGET_X in written and not limits.contains(word_to_int16(new[HR_TARGET_X])):
        raise RegisterError(
            ModbusError.ILLEGAL_VALUE,
            f"target_x_mm {word_to_int16(new[HR_TARGET_X])} outside the workspace "
            f"({limits.lo_01mm}, {limits.hi_01mm}) x 0.1 mm",
        )
    return tuple(new)


def check_input_read(address: int, count: int) -> None:
    """Input registers: 0..IR_COUNT-1 readable; anything else is exception 2."""
    if count < 1 or address < 0 or address + count > IR_COUNT:
        raise RegisterError(ModbusError.ILLEGAL_ADDRESS, f"input registers {address}+{count} outside the map")


def check_holding_read(address: int, count: int) -> None:
    if count < 1 or address < 0 or address + count > HR_COUNT:
        raise RegisterError(
            ModbusError.ILLEGAL_ADDRESS, f"holding registers {address}+{count} outside the map"
        )
