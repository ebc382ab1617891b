"""The cell's Modbus TCP server for the line PLC (DESIGN §4.4), beside the scan.

pymodbus 3.16 `ModbusTcpServer` with a `SimDevice` runs on its own daemon thread with its own
asyncio loop. The scan never touches the network: once per cycle it calls `exchange(status)`,
which swaps two immutable snapshots under one lock (input words in, holding words + at most one
submitted command out) and returns in microseconds whatever the clients are doing.

pymodbus itself answers exception 2 to a request reaching outside the device's register blocks,
before any hook runs. Every request inside them goes through the SimDevice `action` hook before
pymodbus touches its register lists: it validates writes against the map (returning an `ExcCodes`
makes pymodbus answer with that exception and skip the write, so a refused request changes
nothing) and copies the latest snapshot into the register list before a read is answered. The
hook's own address checks are a guard that pymodbus's block check makes redundant today.
"""

from __future__ import annotations

import asyncio
import threading
import time
import weakref
from collections import deque
from dataclasses import dataclass
from typing import Any

from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice
from pymodbus.transport import ModbusProtocol

from plc.config.schema import CellConfig
from plc.line.packml import Command, State
from plc.line.registers import (
    HR_COMMAND,
    HR_COMMAND_SEQ,
    HR_CONTROLLER,
    HR_COUNT,
    HR_LINE_HEARTBEAT,
    HR_TARGET_X,
    IR_COUNT,
    M_PER_01MM,
    CellStatus,
    LineCommands,
    RegisterError,
    TargetLimits,
    apply_holding_write,
    check_holding_read,
    check_input_read,
    encode_status,
    int16_to_word,
    m_to_01mm,
    word_to_int16,
)

# Function codes by register table (Modbus application protocol v1.1b3).
_FC_BITS = frozenset({1, 2, 5, 15})  # coils / discrete inputs: not in the map
_FC_INPUT = 4
# Commands submitted but not yet taken by the scan. One is taken per exchange(); a full queue
# means the scan is not running, so the line gets "device busy" instead of a silently lost command.
PENDING_MAX = 16
_START_TIMEOUT_S = 5.0
_STOP_TIMEOUT_S = 5.0
_SETTLE_ITERATIONS = 5  # loop iterations for asyncio's accept and close callbacks to run


@dataclass(frozen=True, slots=True)
class ServerStats:
    reads: int
    writes: int
    exceptions: int  # refused by the hook; pymodbus's own out-of-block refusals are not counted
    commands_submitted: int
    clients: int


class LineServerError(RuntimeError):
    pass


class LineServer:
    """Modbus TCP server of the line interface. `start()`, then `exchange()` once per scan,
    `stop()` at the end. `host`/`port` override cfg.line (port 0 picks a free port; `address`
    then tells which)."""

    def __init__(self, cfg: CellConfig, *, host: str | None = None, port: int | None = None) -> None:
        self._host = cfg.line.host if host is None else host
        self._port_req = cfg.line.port if port is None else port
        self._device_id = cfg.line.device_id
        self._hb_timeout_s = cfg.line.heartbeat_timeout_s
        self._limits = TargetLimits.from_workspace(cfg.geometry.workspace_x_m)
        target = m_to_01mm(cfg.task.target_x)
        if not self._limits.contains(target):
            raise LineServerError(f"task.target_x {cfg.task.target_x} m is outside the workspace")

        self._lock = threading.Lock()
        # Shared state, guarded by _lock. Snapshots are tuples so a swap is one reference store.
        self._hr: tuple[int, ...] = (0, 0, 0, 0, int16_to_word(target))
        self._ir: tuple[int, ...] = encode_status(CellStatus(State.STOPPED))
        self._pending: deque[tuple[Command, int]] = deque()
        self._hb_changed_at = time.monotonic()
        self._reads = self._writes = self._exceptions = self._submitted = 0

        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop_event: asyncio.Event | None = None
        self._server: ModbusTcpServer | None = None
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._address: tuple[str, int] | None = None

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise LineServerError("already started")
        self._ready.clear()
        self._start_error = None
        self._address = None
        # The line PLC gets a full heartbeat_timeout_s from now before the cell calls it stale.
        with self._lock:
            self._hb_changed_at = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="line-modbus", daemon=True)
        self._thread.start()
        if not self._ready.wait(_START_TIMEOUT_S):
            raise LineServerError("Modbus server did not start in time")
        if self._start_error is not None:
            self._thread.join(_STOP_TIMEOUT_S)
            self._thread = None
            raise LineServerError(
                f"cannot serve Modbus on {self._host}:{self._port_req}: {self._start_error}"
            ) from self._start_error

    def stop(self) -> None:
        """Close the listener and every client connection, end the thread; the port is free after."""
        thread, loop, ev = self._thread, self._loop, self._stop_event
        if thread is None:
            return
        if loop is not None and ev is not None and thread.is_alive():
            loop.call_soon_threadsafe(ev.set)
        thread.join(_STOP_TIMEOUT_S)
        if thread.is_alive():
            raise LineServerError("Modbus server thread did not stop")
        self._thread = None

    def __enter__(self) -> LineServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port) once started."""
        if self._address is None:
            raise LineServerError("not started")
        return self._address

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stats(self) -> ServerStats:
        server = self._server
        clients = len(server.active_connections) if server is not None else 0
        with self._lock:
            return ServerStats(self._reads, self._writes, self._exceptions, self._submitted, clients)

    # -- the scan's side ------------------------------------------------------------------------
    def exchange(self, status: CellStatus) -> LineCommands:
        """Publish `status`, take the line's commands. Never waits on network I/O."""
        words = encode_status(status)  # outside the lock: the lock only covers reference swaps
        now = time.monotonic()
        with self._lock:
            self._ir = words
            hr = self._hr
            submitted = self._pending.popleft() if self._pending else None
            hb_changed_at = self._hb_changed_at
        age_s = now - hb_changed_at
        if submitted is None:
            command, seq = None, hr[HR_COMMAND_SEQ]
        else:
            command, seq = submitted
        return LineCommands(
            command=command,
            command_seq=seq,
            controller=hr[HR_CONTROLLER],
            target_x_m=word_to_int16(hr[HR_TARGET_X]) * M_PER_01MM,
            heartbeat_age_s=age_s,
            heartbeat_stale=age_s > self._hb_timeout_s,
        )

    def holding_words(self) -> tuple[int, ...]:
        """The current holding registers (diagnostics and tests)."""
        with self._lock:
            return self._hr

    # -- the server thread ----------------------------------------------------------------------
    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported to start(); the thread must not die silently
            self._start_error = exc
        finally:
            self._ready.set()
            try:
                _cancel_all(loop)
                loop.run_until_complete(loop.shutdown_asyncgens())
            finally:
                loop.close()
                self._loop = None

    async def _serve(self) -> None:
        self._stop_event = asyncio.Event()
        with self._lock:
            hr = self._hr
        device = SimDevice(
            id=self._device_id,
            simdata=_tables(hr),
            action=self._action,
        )
        devices = [device]
        if self._device_id != 0:
            # pymodbus's SimCore falls back to id 0 for an unknown unit id and, without one,
            # answers "device failure" with an error traceback. A catch-all device answering
            # 0x0B ("gateway target failed to respond", as Modbus TCP gateways do) is clearer.
            devices.append(SimDevice(id=0, simdata=_tables(hr), action=_wrong_unit))
        server = _TrackingTcpServer(devices, address=(self._host, self._port_req))
        await server.serve_forever(background=True)  # raises RuntimeError if it cannot listen
        self._server = server
        sockname = server.transport.sockets[0].getsockname()  # type: ignore[attr-defined]  # an asyncio Server
        self._address = (sockname[0], sockname[1])
        self._ready.set()
        try:
            await self._stop_event.wait()
        finally:
            # Let connections accepted a moment ago reach connection_made first: pymodbus closes
            # only connections that already have a transport (and asyncio drops a connection
            # accepted after the listener closed without closing its socket).
            await _settle()
            await server.shutdown()  # closes the listener and every client connection
            await _settle()
            for handler in list(server.handlers):  # a connection_made that still came late
                if handler.transport is not None and not handler.transport.is_closing():
                    handler.transport.close()
            await _settle()  # the transports' close callbacks release the sockets

    async def _action(
        self,
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        """Called by pymodbus (server thread) for every register access, before it reads or
        writes `registers`. Returning an ExcCodes answers with that exception, changing nothing."""
        if function_code in _FC_BITS:
            return self._refuse(ExcCodes.ILLEGAL_ADDRESS)
        try:
            if function_code == _FC_INPUT:
                check_input_read(address, count)
                with self._lock:
                    words = self._ir
                    self._reads += 1
                registers[start_address : start_address + IR_COUNT] = words
                return None
            if set_values is None:
                check_holding_read(address, count)
                with self._lock:
                    words = self._hr
                    self._reads += 1
                registers[start_address : start_address + HR_COUNT] = words
                return None
            with self._lock:
                current = self._hr
                new = apply_holding_write(current, address, [int(v) for v in set_values], self._limits)
                if new[HR_COMMAND_SEQ] != current[HR_COMMAND_SEQ]:
                    if len(self._pending) >= PENDING_MAX:
                        self._exceptions += 1
                        return ExcCodes.DEVICE_BUSY
                    self._pending.append((Command(new[HR_COMMAND]), new[HR_COMMAND_SEQ]))
                    self._submitted += 1
                if new[HR_LINE_HEARTBEAT] != current[HR_LINE_HEARTBEAT]:
                    self._hb_changed_at = time.monotonic()
                self._hr = new
                self._writes += 1
            # pymodbus writes set_values itself after we return; refreshing the whole block keeps
            # it identical to the snapshot even if it had drifted.
            registers[start_address : start_address + HR_COUNT] = new
            return None
        except RegisterError as exc:
            return self._refuse(ExcCodes(int(exc.code)))

    def _refuse(self, code: ExcCodes) -> ExcCodes:
        with self._lock:
            self._exceptions += 1
        return code


class _TrackingTcpServer(ModbusTcpServer):
    """ModbusTcpServer that remembers its connection handlers, so stop() can close every one."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.handlers: weakref.WeakSet[ModbusProtocol] = weakref.WeakSet()

    def handle_new_connection(self) -> ModbusProtocol:
        handler = super().handle_new_connection()
        self.handlers.add(handler)
        return handler


async def _settle() -> None:
    for _ in range(_SETTLE_ITERATIONS):
        await asyncio.sleep(0)


def _tables(hr: tuple[int, ...]) -> tuple[list[SimData], list[SimData], list[SimData], list[SimData]]:
    """(coils, discrete inputs, holding, input) blocks of the map, input registers read-only."""
    return (
        # pymodbus needs a non-empty block per table; the action refuses every bit access.
        [SimData(address=0, values=[False] * 16, datatype=DataType.BITS)],
        [SimData(address=0, values=[False] * 16, datatype=DataType.BITS)],
        [SimData(address=0, values=list(hr), datatype=DataType.REGISTERS)],
        [SimData(address=0, values=[0] * IR_COUNT, datatype=DataType.REGISTERS, readonly=True)],
    )


async def _wrong_unit(
    function_code: int,
    start_address: int,
    address: int,
    count: int,
    registers: list[int],
    set_values: list[int] | list[bool] | None,
) -> ExcCodes:
    return ExcCodes.GATEWAY_NO_RESPONSE


def _cancel_all(loop: asyncio.AbstractEventLoop) -> None:
    tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
    for task in tasks:
        task.cancel()
    if tasks:
        loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))


