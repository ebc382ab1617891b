"""The line cell: PackML around the task program, commanded by the line PLC (what `serve` scans).

Coordination only. The pieces are the ones `cablecell run` uses: `ScanRuntime` paces the scan
(absolute deadlines, --pace factor, overrun and lateness statistics, watchdog), `make_program`
builds a fresh swing or PTP program per cycle, `EnergyMeter` measures each cycle, the target is
the FMU / virtual / real cell, and the line servers (Modbus, OPC UA, metrics) run in the line-server
process on the other side of a shared-memory link (plc/line/link.py).

`LineCell` is what the runtime scans in place of a bare program. Per scan it:
  1. acts on the line's request taken at the previous scan's exchange (one per scan: a command from
     Modbus or OPC UA, or a lost OPC UA session), and on a stale liveness guard: a cycle started
     over Modbus is held by a stale Modbus heartbeat, one started over OPC UA by the loss of its
     session, any cycle by a silent line-server process (Held, fault 12);
  2. runs the current PackML state: the task program in Execute, a safe or bring-to-rest output
     image in the other states, the scenario reset in Resetting; Completing ends once the cycle's
     line is durable in the production record (plc/line/record.py, written on the worker thread);
  3. publishes the status and takes the next request (shared memory: no system call, no lock the
     other process could hold).

Every finished cycle (completed, stopped, aborted) gets a line in `STATE_DIR/cycles.jsonl` and a run
directory (summary.json, trace.csv) under `STATE_DIR/cycles/`. `cycles_done` on the line changes only
once the line is fsync'd; a record that cannot be written is fault 15 (record_failed, Aborted).

Hold/Unhold: the program is *paused*, not scanned with overridden outputs. Scanning it while the
plant is braked would let its monitors see a box that does not follow its profiles (position
errors, monitor timeouts, the task timeout) and corrupt the cycle it is supposed to resume. So the
serve loop keeps the program's clock frozen: on resume the program sees its time continue from
the scan before the hold, with the box where the brakes stopped it, and its controllers carry on
from there. Holding brings the robot to rest (coils off at once, each driven axis holds velocity 0
until its brake reports engaged, then its drive is disabled); in the swing method's pendulum phases
(Swing, Slide: gravity drives the box, side drives unpowered) the brakes are applied only once the
program leaves the phase, because stopping a swinging 14 kg box with the cable brakes would jerk
the cables and throw away the swing the next state relies on. Unholding releases exactly the brakes
the program had released, holding velocity 0 until each reports released, then the program resumes.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import os
import shutil
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from plc.config.schema import CellConfig, ConfigError
from plc.control.commands import brake_then_off, release_then, velocity
from plc.core.faults import FaultCode, FaultRecord
from plc.core.images import SAFE_COMMAND, SAFE_OUTPUT, DriveMode, InputImage, OutputImage
from plc.core.scanned import Scanned
from plc.core.target import Target, TargetError
from plc.line.link import FAULT_SLOTS, LINE_STALE_S, ST, STATUS_LEN, Kind, LineInputs, LineRequest, ScanLink, Source
from plc.line.packml import Command, PackML, State
from plc.line.persistence import LineState
from plc.line.planning import CyclePlan, CyclePlanner
from plc.line.record import ProductionRecord, RecordError, Totals
from plc.line.status import CYCLE_STATES
from plc.program.frame import Program
from plc.program.fsm import TaskState
from plc.record.energy import EnergyMeter
from plc.record.files import write_json_atomic
from plc.record.summary import build_summary
from plc.record.trace import TraceWriter
from plc.runtime.inject import InjectError, Injection, Injector
from plc.runtime.scan import ScanRuntime, ScanStats

log = logging.getLogger(__name__)

STATS_WINDOW = 200_000  # scans of timing statistics kept: serve runs for days, memory must not grow
SETTLE_S = 1.0  # cell time an acting state may wait for the brakes before it is a fault
TRACE_MAX_ROWS = 300_000  # a cycle's trace in memory (5 min of 1 ms scans; a longer hold is cut off)
# Pendulum phases of the swing method: gravity drives the box; a hold waits for their end.
BALLISTIC = frozenset({TaskState.SWING, TaskState.SLIDE})
# States in which drives may be enabled: a watchdog trip here can let the load move unsupervised.
MOTION_STATES = frozenset({State.EXECUTE, State.HOLDING, State.UNHOLDING, State.STOPPING})


class NullTrace:
    """No per-scan trace (between cycles). Duck-types the runtime's use of TraceWriter."""

    def record(self, *args: object) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class CycleTrace(TraceWriter):
    """One cycle's trace in memory (a tuple append per scan), written out after the cycle; capped."""

    def __init__(self, truth_names: tuple[str, ...]) -> None:
        super().__init__(None, truth_names, 1e9)
        self.truth_names = truth_names
        self.truncated = False

    def record(self, img: InputImage, out: OutputImage, state: int, monitor: int, truth: tuple) -> None:
        if len(self._raw) < TRACE_MAX_ROWS:
            self._raw.append((img, out, state, monitor, truth))
        else:
            self.truncated = True


class _TargetSnapshot:
    """What build_summary reads of the target, taken in the scan thread at the cycle's end (the worker
    thread must never touch the live target)."""

    def __init__(self, target: Target) -> None:
        self.name = target.name
        self.simulated_time = target.simulated_time
        self._truth = target.truth() if target.simulated_time else None
        self._io = target.io_counters()

    def truth(self) -> dict[str, float] | None:
        return self._truth

    def io_counters(self) -> dict[str, int]:
        return self._io


@dataclass
class _FinishedCycle:
    """Everything the worker needs to record one finished cycle (the scan no longer touches it)."""

    cfg: CellConfig
    controller: str
    program: Program
    meter: EnergyMeter
    trace: CycleTrace
    injector: Injector
    target: _TargetSnapshot
    stats: ScanStats
    started: datetime.datetime
    ended: datetime.datetime
    completed: bool
    fault: FaultCode
    box: tuple[float, float]
    summary: dict[str, Any] | None = None
    cycle: int = 0


def _iso(t: datetime.datetime) -> str:
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")

# -- the PackML cell: what the runtime scans ----------------------------------------------------
class LineCell(Scanned):
    """PackML around the task program; program-shaped for ScanRuntime (scan, state, last_monitor,
    fault, request_fault, finished). Owned by the scan thread; `snapshot()` is safe from others."""

    def __init__(self, cfg: CellConfig, target: Target, link: ScanLink, planner: CyclePlanner,
                 worker: ThreadPoolExecutor, record: ProductionRecord, line_state: LineState, state_path: Path,
                 injections: list[Injection],
                 make_program: Callable[[CellConfig, str, float | None], Program]) -> None:
        self.cfg = cfg
        self.make_program = make_program  # the composition root's program registry
        self.target = target
        self.link = link
        self.planner = planner
        self.worker = worker
        self.record = record
        self.state_path = state_path
        self.totals: Totals = record.totals  # what the line sees: only ever what the record holds
        self.injections = injections
        self.period_s = cfg.scan.period_s
        self.meter: EnergyMeter | None = None  # the present cycle's, installed in the runtime
        self.runtime: ScanRuntime | None = None  # set by ServeApp (the meter is swapped per cycle)
        self.packml = PackML()
        # program-shaped attributes the runtime reads or sets
        self.fault: FaultRecord | None = None
        self.last_monitor = 0
        self.out: OutputImage = SAFE_OUTPUT
        # the cycle
        self.program: Program | None = None
        self.plan: CyclePlan | None = None
        self.injector: Injector | None = None
        self._t_offset = 0.0  # program time = plant time − offset (the cycle starts at 0, holds pause it)
        self._t_prog_last: float | None = None
        self._paused = False
        self._hold_from: OutputImage = SAFE_OUTPUT  # what the program commanded when the hold began
        self._dirty = False  # the plant has been moved since the last scenario reset
        self._save: Future[Totals] | None = None  # the completed cycle's record line, being made durable
        self._cycle_t0: datetime.datetime | None = None
        self._cycle_scans0 = 0
        self._cycle_overruns0 = 0
        self._cycle_wall0 = 0.0
        self._last_cycle_wall_s = 0.0
        self._firings_seen = 0
        self.trace: CycleTrace | None = None
        # line interface
        self._inputs: LineInputs | None = None
        self._ack = 0
        self._nak = 0
        self._guard: Source | None = None  # which server's liveness guards the cycle (the one that started it)
        self._line_gone_logged = False
        self._hold_fault = FaultCode.NONE  # why the cell is held (12: line heartbeat), not a PackML fault
        self._pending_fault: FaultCode | None = None
        self._hb_t0 = time.monotonic()
        self._hb_period_s = cfg.line.cell_heartbeat_s
        self._hb_timeout_s = cfg.line.heartbeat_timeout_s
        self._box = (self.totals.last_box_x_m, self.totals.last_box_y_m)
        self.line_state = line_state
        self._fault_counts = [0] * FAULT_SLOTS
        for code, n in line_state.fault_counts.items():
            if 0 <= code < FAULT_SLOTS:
                self._fault_counts[code] = n
        self._values = [0.0] * STATUS_LEN
        self._state_scans = 0
        self._released_at: int | None = None  # Unholding: scan count when the brakes reported released
        self._unhold_settle_s = 3 * cfg.controller.impact_filter_s
        self._last_img: InputImage | None = None
        self.cycles_this_run = 0
        self.watchdog_ignored = 0
        self.exchange_ns: deque[int] = deque(maxlen=STATS_WINDOW)
        self.transitions: deque[tuple[float, State, State, str]] = deque(maxlen=1000)
        self._publish()
        self._inputs = self.link.take()

    # -- program-shaped interface ------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self.packml.state

    @property
    def finished(self) -> bool:
        return False  # serve never finishes by itself; ServeApp's until() decides

    def request_fault(self, code: FaultCode) -> None:
        """The runtime's watchdog (or a target failure) asks for the safe state."""
        self._pending_fault = FaultCode(code)

    def scan(self, img: InputImage) -> OutputImage:
        self._last_img = img
        self._box = (img.camera_x_m, img.camera_y_m)
        if self._save is not None and self._save.done():
            self._saved(self._save, img)
        if self._pending_fault is not None:
            self._on_requested_fault(self._pending_fault, img)
            self._pending_fault = None
        if self._inputs is not None:
            self._take(self._inputs, img)
        self._state_scans += 1  # scans in the current state: the acting states' settle timeouts
        out = self._act(img)
        self.out = out
        t0 = time.perf_counter_ns()
        self._publish()
        self._inputs = self.link.take()
        self.exchange_ns.append(time.perf_counter_ns() - t0)
        return out

    # -- line commands -----------------------------------------------------------------------------
    def _take(self, inputs: LineInputs, img: InputImage) -> None:
        pm = self.packml
        req = inputs.request
        modbus_stale = inputs.heartbeat_age_s > self._hb_timeout_s
        line_gone = inputs.line_age_s > LINE_STALE_S
        if line_gone != self._line_gone_logged:
            self._line_gone_logged = line_gone
            if line_gone:
                log.error("%s the line-server process is silent (%.1f s): no line client can reach the cell",
                          self._stamp(), inputs.line_age_s)
            else:
                log.info("%s the line-server process is back", self._stamp())
        if req is not None:
            if req.kind is Kind.SESSION_LOST:
                if self._guard is Source.OPCUA and pm.state in (State.EXECUTE, State.UNHOLDING) \
                        and pm.command(Command.HOLD):
                    self._hold(FaultCode.LINE_HEARTBEAT, img,
                               f"OPC UA session {req.client} that started the cycle is gone")
                else:
                    log.info("%s OPC UA session %s closed (it guards no cycle in motion)", self._stamp(), req.client)
            else:
                self._command(req, inputs, img, modbus_stale, line_gone)
        # A stale liveness guard holds a moving cell (not a fault: the cell itself is fine).
        if pm.state in (State.EXECUTE, State.UNHOLDING):
            why = None
            if line_gone:
                why = f"line-server process silent {inputs.line_age_s:.2f} s"
            elif self._guard is Source.MODBUS and modbus_stale:
                why = f"line heartbeat stale {inputs.heartbeat_age_s:.2f} s"
            if why is not None and pm.command(Command.HOLD):
                self._hold(FaultCode.LINE_HEARTBEAT, img, why)

    def _hold(self, code: FaultCode, img: InputImage, why: str) -> None:
        self._hold_fault = code
        self._count_fault(code)
        log.warning("%s hold: %s (fault %d %s)", self._stamp(), why, int(code), code.name.lower(),
                    extra={"event": "fault", "code": int(code)})
        self._entered(img, why)

    def _command(self, req: LineRequest, inputs: LineInputs, img: InputImage, modbus_stale: bool,
                 line_gone: bool) -> None:
        pm = self.packml
        cmd = req.command
        reason: str | None = None
        if cmd is None:
            reason = "not a PackML command"
        elif not pm.allowed(cmd):
            pm.command(cmd)  # refused: PackML says why and changes nothing
            reason = pm.refusal
        elif cmd in (Command.START, Command.UNHOLD) and req.source is Source.MODBUS and modbus_stale:
            # motion would be held again at once: a line that is not beating does not start the robot
            reason = f"{cmd.name.title()} refused: the line heartbeat is stale ({inputs.heartbeat_age_s:.1f} s)"
        elif cmd is Command.START:
            reason = self._plan(req)
        name = cmd.name.title() if cmd is not None else "?"
        if reason is not None or cmd is None:
            if req.source is Source.MODBUS:
                self._nak = req.seq
            self.link.answer(req.ticket, False)
            log.info("%s refused command %s from %s%s: %s", self._stamp(), name, req.client,
                     f" (seq {req.seq})" if req.source is Source.MODBUS else "", reason,
                     extra={"event": "command", "command": name, "result": "refused", "client": req.client})
            return
        if cmd is Command.ABORT and pm.state in CYCLE_STATES:
            pm.fault(FaultCode.ESTOP)  # same transition as Abort; the line sees why (fault 1)
            self._count_fault(FaultCode.ESTOP)
        else:
            pm.command(cmd)
        if req.source is Source.MODBUS:
            self._ack = req.seq
        if cmd in (Command.START, Command.UNHOLD):
            self._guard = req.source
        self.link.answer(req.ticket, True)
        log.info("%s accepted command %s from %s%s", self._stamp(), name, req.client,
                 f" (seq {req.seq})" if req.source is Source.MODBUS else "",
                 extra={"event": "command", "command": name, "result": "accepted", "client": req.client})
        if cmd in (Command.UNHOLD, Command.STOP, Command.ABORT, Command.HOLD):
            self._hold_fault = FaultCode.NONE  # cleared by these; a commanded hold has no fault behind it
        if cmd is Command.ABORT and self.program is not None:
            self._drop_cycle()
        self._entered(img, None)

    def _plan(self, req: LineRequest) -> str | None:
        """Validate the cycle the Start asks for before accepting it: a refused Start changes nothing."""
        counts = req.target_x_01mm
        try:
            cfg = self.planner.config(counts)
        except ConfigError as exc:
            return f"Start refused: {exc}"
        self.plan = CyclePlan(cfg, req.controller_name, counts)
        return None

    # -- faults ------------------------------------------------------------------------------------
    def _on_requested_fault(self, code: FaultCode, img: InputImage) -> None:
        if code is FaultCode.WATCHDOG and (self.target.simulated_time or self.packml.state not in MOTION_STATES):
            # On a simulated target the plant only advances inside the scan, so a late scan cannot let
            # the load move (at --pace 20 a GIL switch alone is 100 periods late); at rest the
            # normally-on brakes hold whatever the scan does. Counted, reported, not a fault.
            self.watchdog_ignored += 1
            return
        self._fault(code, img, "runtime")

    def _fault(self, code: FaultCode, img: InputImage | None, why: str) -> None:
        if self.program is not None:
            self.program.request_fault(code)
        if self.packml.fault(code):
            self._count_fault(code)
            log.error("%s fault %d %s: %s", self._stamp(), int(code), code.name.lower(), why,
                      extra={"event": "fault", "code": int(code)})
            self._drop_cycle()
            self._entered(img, f"{why}: {code.name.lower()}")

    def _count_fault(self, code: FaultCode) -> None:
        if 0 < int(code) < FAULT_SLOTS:
            self._fault_counts[int(code)] += 1
            state = LineState({c: n for c, n in enumerate(self._fault_counts) if n})
            self.line_state = state
            path = self.state_path
            self.worker.submit(_save_line_state, state, path)

    def abort_on_target_error(self, exc: TargetError) -> None:
        """The runtime stopped on a TargetError: the cell aborts and keeps serving the line."""
        self.fault = None
        self._pending_fault = None
        self._dirty = True
        self._fault(FaultCode(exc.code), self._last_img, f"target: {exc}")

    def _drop_cycle(self) -> None:
        """The cycle cannot be resumed (Stop, Abort, fault): record it as not completed, forget it."""
        if self.program is not None:
            self._finish_cycle(self.program, completed=False)
        self.program = None
        self.injector = None

    # -- PackML states -----------------------------------------------------------------------------
    def _act(self, img: InputImage) -> OutputImage:
        s = self.packml.state
        if s is State.EXECUTE:
            return self._execute(img)
        if s is State.HOLDING or s is State.STOPPING:
            return self._bring_to_rest(img)
        if s is State.UNHOLDING:
            return self._unholding(img)
        if s is State.STARTING:
            return self._starting(img)
        if s is State.COMPLETING:
            return self._completing(img)
        if s is State.RESETTING:
            return self._resetting()
        if s is State.ABORTING:
            return self._aborting(img)
        if s is State.CLEARING:
            self._complete(img)
        if s is State.HELD:
            self._track(img)
        # Stopped, Idle, Complete, Held, Aborted, Clearing: drives off, coils off, brakes hold.
        if self.program is not None:
            self._paused = True
        return SAFE_OUTPUT

    def _starting(self, img: InputImage) -> OutputImage:
        plan = self.plan
        assert plan is not None
        ptp_total: float | None = None
        if plan.controller == "ptp":
            fut = self.planner.reference(plan.target_x_01mm, plan.cfg)
            if not fut.done():
                return SAFE_OUTPUT  # Starting is acting: it ends when the reference time is known
            try:
                ptp_total = fut.result()
            except Exception as exc:  # the PTP baseline can still run: cruise at the lift speed
                log.warning("%s no swing reference for PTP (%s); PTP runs untimed", self._stamp(), exc)
        try:
            program = self.make_program(plan.cfg, plan.controller, ptp_total)
        except ValueError as exc:  # PtpError: the timing cannot be met on this config
            log.error("%s cannot build the %s program: %s", self._stamp(), plan.controller, exc)
            self._fault(FaultCode.INFEASIBLE_TASK, img, "planning")
            return SAFE_OUTPUT
        self.program = program
        self.last_monitor = 0
        self._t_prog_last = None
        self._t_offset = 0.0
        self._paused = False
        self._hold_from = SAFE_OUTPUT
        self._hold_fault = FaultCode.NONE
        self._dirty = True
        self.injector = Injector(self.target, list(self.injections)) if self.injections else None
        self.meter = EnergyMeter(plan.cfg, paced=not self.target.simulated_time)  # this cycle's only
        self.trace = CycleTrace(self.target.truth_names() if self.target.simulated_time else ())
        if self.runtime is not None:
            self.runtime.meter = self.meter
            self.runtime.trace = self.trace
            self._cycle_scans0 = self.runtime.stats.scans
            self._cycle_overruns0 = self.runtime.stats.overruns
        self._cycle_t0 = datetime.datetime.now(datetime.UTC)
        self._cycle_wall0 = time.monotonic()
        self._firings_seen = 0
        self._complete(img)
        return SAFE_OUTPUT

    def _scan_program(self, img: InputImage) -> OutputImage:
        program = self.program
        assert program is not None
        resumed = False
        if self._t_prog_last is None:
            self._t_offset = img.t_s  # the program's first scan is at t = 0, as in `cablecell run`
        elif self._paused:
            # Freeze the program's clock over the hold: its profiles and timers resume where they were.
            self._t_offset += img.t_s - self._t_prog_last - self.period_s
            resumed = True
        self._paused = False
        self._t_prog_last = img.t_s
        pimg = img._replace(t_s=img.t_s - self._t_offset) if self._t_offset else img
        if resumed:
            program.resume(pimg)  # a state with a moving reference re-plans from where the box stopped
        if self.injector is not None:
            try:
                self.injector(pimg.t_s)  # --inject times are cycle times, re-armed every cycle
            except InjectError as exc:
                log.warning("%s injection dropped: %s", self._stamp(), exc)
                self.injector = None
        out = program.scan(pimg)
        self.last_monitor = program.last_monitor
        if len(program.firings) != self._firings_seen:
            for f in program.firings[self._firings_seen:]:
                log.info("%s monitor %d fired (%s) at cycle time %.3f s", self._stamp(), int(f.event), f.name,
                         f.t_s, extra={"event": "monitor", "monitor": int(f.event)})
            self._firings_seen = len(program.firings)
        return out

    def _track(self, img: InputImage) -> None:
        """While the program is paused its estimator (the measurement side) keeps following the
        plant at the frozen program time, so on resume its speed memory, tension and current
        filters describe the braked box, not the moving one before the hold (a stale speed reads
        as a huge deceleration torque, i.e. a tension-limit fault). Monitors, FSM and controllers
        stay frozen."""
        program = self.program
        if program is not None and self._t_prog_last is not None:
            program.est.update(img._replace(t_s=self._t_prog_last - self._t_offset))

    def _execute(self, img: InputImage) -> OutputImage:
        program = self.program
        assert program is not None
        out = self._scan_program(img)
        if program.fault is not None:
            self._fault(program.fault.code, img, f"program in {program.fault.state.name.lower()}")
            return SAFE_OUTPUT
        if program.finished:
            self._count_cycle(program)  # counted here: a Stop during Completing must not lose it
            if self.packml.execute_done():
                self._entered(img, None)
        return out

    def _bring_to_rest(self, img: InputImage) -> OutputImage:
        """Holding and Stopping: coils off at once; driven axes hold velocity 0 until their brake
        reports engaged, then the drive is disabled. A pendulum phase is let run to its end first."""
        program = self.program
        if program is not None and program.state in BALLISTIC and not self._paused:
            out = self._scan_program(img)
            if program.fault is not None:
                self._fault(program.fault.code, img, f"program in {program.fault.state.name.lower()}")
                return SAFE_OUTPUT
            self._state_scans = 1  # the settle time starts when the brakes are applied
            return out
        if program is not None and not self._paused:
            self._hold_from = program.out
        if program is not None:
            self._paused = True
            self._track(img)
        prev = self._hold_from if program is not None else SAFE_OUTPUT
        fbs = (img.top, img.left, img.right)
        out = OutputImage(*(brake_then_off(fb, velocity(0.0) if cmd.mode != DriveMode.DISABLED else SAFE_COMMAND)
                            for fb, cmd in zip(fbs, prev, strict=True)))
        if all(fb.brake_engaged for fb in fbs):
            if self.packml.state is State.STOPPING:
                self._drop_cycle()
            self._complete(img)
            return SAFE_OUTPUT
        if self._state_scans * self.period_s > SETTLE_S:
            self._fault(FaultCode.DRIVE_FAULT, img, "brakes did not engage")
            return SAFE_OUTPUT
        return out

    def _unholding(self, img: InputImage) -> OutputImage:
        """Release the brakes the program had released, holding still (velocity 0) until each
        reports released, then for 3 impact-filter time constants more (the program's own rule for
        a start transient): the drives carry the load again and the estimator's current filter has
        settled on that current, so resuming cannot read as an impact."""
        self._paused = True
        self._track(img)
        fbs = (img.top, img.left, img.right)
        want = tuple(cmd.brake_coil for cmd in self._hold_from)
        out = OutputImage(*(release_then(fb, velocity(0.0)) if w else SAFE_COMMAND
                            for fb, w in zip(fbs, want, strict=True)))
        if all(not fb.brake_engaged for fb, w in zip(fbs, want, strict=True) if w):
            if self._released_at is None:
                self._released_at = self._state_scans
            if (self._state_scans - self._released_at) * self.period_s >= self._unhold_settle_s:
                self._released_at = None
                self._complete(img)
            return out  # the scan after completion resumes the program from this rest
        if self._state_scans * self.period_s > SETTLE_S:
            self._fault(FaultCode.DRIVE_FAULT, img, "brakes did not release")
            return SAFE_OUTPUT
        return out

    def _count_cycle(self, program: Program) -> None:
        """The cycle completed: its record line is made durable on the worker thread; Completing
        waits for it, and only then does the line see the new count."""
        self._finish_cycle(program, completed=True)
        self.program = None  # finished: nothing to resume, nothing more to record

    def _finish_cycle(self, program: Program, completed: bool) -> None:
        """Hand the finished cycle to the worker (record line, then its run directory)."""
        meter, trace, plan = self.meter, self.trace, self.plan
        if meter is None or trace is None or plan is None:
            return
        rt = self.runtime
        scans = rt.stats.scans - self._cycle_scans0 if rt is not None else 0
        overruns = rt.stats.overruns - self._cycle_overruns0 if rt is not None else 0
        wall = time.monotonic() - self._cycle_wall0
        stats = ScanStats(scans=scans, overruns=overruns, wall_time_s=wall)
        fault = FaultCode.NONE
        if program.fault is not None:
            fault = program.fault.code
        elif not completed and self.packml.fault_code is not FaultCode.NONE:
            fault = self.packml.fault_code
        done = _FinishedCycle(
            cfg=plan.cfg, controller=plan.controller, program=program, meter=meter, trace=trace,
            injector=self.injector if self.injector is not None else Injector(self.target, []),
            target=_TargetSnapshot(self.target), stats=stats,
            started=self._cycle_t0 or datetime.datetime.now(datetime.UTC), ended=datetime.datetime.now(datetime.UTC),
            completed=completed, fault=fault, box=self._box)
        if completed:
            self._last_cycle_wall_s = wall
        self.meter = None
        self.trace = None
        if rt is not None:
            rt.trace = NullTrace()
        fut = self.worker.submit(_record_cycle, self.record, done)
        if completed:
            self._save = fut
        else:
            fut.add_done_callback(_log_record_failure)
        self.worker.submit(_write_run_dir, self.record, done)

    def _saved(self, save: Future[Totals], img: InputImage) -> None:
        """The completed cycle's line is durable (publish the count) or could not be written (fault 15)."""
        self._save = None
        exc = save.exception()
        if exc is not None:
            self._fault(FaultCode.RECORD_FAILED, img, f"production record: {exc}")
            return
        self.totals = save.result()
        self.cycles_this_run += 1
        t = self.totals
        log.info("%s cycle %d recorded: %.2f J (supply %.2f J), cycles_done %d", self._stamp(), t.cycles,
                 t.last_cycle_energy_J, t.last_cycle_supply_energy_J, t.cycles_done,
                 extra={"event": "cycle", "cycle": t.cycles, "cycles_done": t.cycles_done})

    def _completing(self, img: InputImage) -> OutputImage:
        """Complete only once the cycle's line is on disk (`_saved` ran)."""
        if self._save is None:
            self.program = None
            self._complete(img, f"cycles_done {self.totals.cycles_done}, {self.totals.last_cycle_energy_J:.2f} J")
        return SAFE_OUTPUT

    def _resetting(self) -> OutputImage:
        if self._dirty:
            # Same instance, no new process: FmuTarget re-initialises the plant (fmi2Reset).
            with contextlib.suppress(NotImplementedError):  # the real cell: the next box is put in by hand
                self.target.reset_scenario()
            self._dirty = False
        self._drop_cycle()
        self.last_monitor = 0
        self._complete(self._last_img)
        return SAFE_OUTPUT

    def _aborting(self, img: InputImage) -> OutputImage:
        """Safe in the same scan (drives off, coils off); Aborted once the brakes report holding, or
        after SETTLE_S regardless (the line must see Aborted even with a dead brake or plant)."""
        self._drop_cycle()
        if all((img.top.brake_engaged, img.left.brake_engaged, img.right.brake_engaged)) \
                or self._state_scans * self.period_s > SETTLE_S:
            self._complete(img)
        return SAFE_OUTPUT

    def _complete(self, img: InputImage | None, note: str | None = None) -> None:
        if self.packml.state_complete():
            self._entered(img, note)

    # -- status, progress --------------------------------------------------------------------------
    def _entered(self, img: InputImage | None, note: str | None) -> None:
        tr = self.packml.last_transition
        assert tr is not None
        self._state_scans = 0
        self._released_at = None
        self.transitions.append((self._cell_time(), tr.source, tr.target, tr.cause))
        extra = f"  [{note}]" if note else ""
        code = self._fault_code()
        fault = f"  fault {int(code)} {code.name.lower()}" if code else ""
        log.info("%s %s -> %s (%s)%s%s", self._stamp(), tr.source.name.title(), tr.target.name.title(), tr.cause,
                 fault, extra, extra={"event": "transition", "from": tr.source.name, "to": tr.target.name,
                                      "fault": int(code)})

    def _cell_time(self) -> float:
        return self.runtime.k * self.period_s if self.runtime is not None else 0.0

    def _stamp(self) -> str:
        return f"[serve] t={self._cell_time():9.3f} s"

    def _fault_code(self) -> FaultCode:
        code = self.packml.fault_code
        return code if code is not FaultCode.NONE else self._hold_fault

    def _publish(self) -> None:
        """The status snapshot into the link (one seqlock write)."""
        t = self.totals
        v = self._values
        state = self.packml.state
        v[ST.state] = int(state)
        v[ST.command_ack] = self._ack
        # wall clock: the line watches it in real time whatever --pace is; it stops when the scan does
        v[ST.cell_heartbeat] = int((time.monotonic() - self._hb_t0) / self._hb_period_s) & 0xFFFF
        v[ST.monitor] = self.last_monitor
        v[ST.fault] = int(self._fault_code())
        v[ST.cycles_done] = t.cycles_done
        v[ST.last_cycle_energy_J] = t.last_cycle_energy_J
        v[ST.last_cycle_supply_energy_J] = t.last_cycle_supply_energy_J
        v[ST.energy_total_J] = t.energy_total_J
        v[ST.supply_energy_total_J] = t.supply_energy_total_J
        v[ST.box_x_m], v[ST.box_y_m] = self._box
        v[ST.command_nak] = self._nak
        v[ST.cycles_this_run] = self.cycles_this_run
        running = state is State.EXECUTE and self._last_cycle_wall_s > 0
        v[ST.cur_mach_speed] = 60.0 / self._last_cycle_wall_s if running else 0.0
        rt = self.runtime
        if rt is not None:
            v[ST.scan_overruns] = rt.stats.overruns
            v[ST.scans] = rt.stats.scans
        v[ST.published_at] = time.monotonic()
        v[ST.faults:] = self._fault_counts
        self.link.publish(v)

    def idle_scan(self) -> None:
        """Serve the line with the last good image while the target is failing (no I/O)."""
        if self._last_img is not None:
            self.scan(self._last_img)




# -- the worker thread's side -----------------------------------------------------------------------
def _record_cycle(record: ProductionRecord, done: _FinishedCycle) -> Totals:
    """Summary, then the record line appended and fsync'd. Runs on the worker thread."""
    program = done.program
    summary = build_summary(done.cfg, done.controller, done.target, program, done.meter,  # type: ignore[arg-type]  # a snapshot of the target
                            done.stats, done.trace, done.injector)
    if done.trace.truncated:
        summary["trace_truncated_at_rows"] = len(done.trace.rows)
    done.summary = summary
    e = summary["energy_J"]
    fault = None
    if done.fault is not FaultCode.NONE:
        fault = {"kind": done.fault.name.lower(), "code": int(done.fault)}
    line = {
        "started": _iso(done.started), "ended": _iso(done.ended), "controller": done.controller,
        "completed": bool(done.completed and program.completed), "fault": fault,
        "energy_J": e["total"], "energy_motors_J": e["motors_total"], "energy_brakes_J": e["brakes_total"],
        "energy_supply_J": e["supply_total"], "task_time_s": summary["task_time_s"],
        "box_x_m": round(done.box[0], 6), "box_y_m": round(done.box[1], 6),
        "peak_tension_N": summary["peak_tension_N"],
    }
    totals = record.append(line)
    done.cycle = totals.cycles
    return totals


def _write_run_dir(record: ProductionRecord, done: _FinishedCycle) -> None:
    """The cycle's run directory (summary.json, trace.csv), then the oldest pruned. Worker thread;
    best effort: the record line is what counts."""
    if done.summary is None or not done.cycle:
        return
    out = record.run_dir(done.cycle)
    tmp = out.with_name(out.name + ".tmp")  # complete or absent: renamed into place when written
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        write_json_atomic(tmp / "summary.json", {"cycle": done.cycle, **done.summary})
        writer = TraceWriter(tmp / "trace.csv", done.trace.truth_names, 1e9)
        writer.add_rows(done.trace.rows)
        writer.close()
        shutil.rmtree(out, ignore_errors=True)
        os.replace(tmp, out)
        record.prune()
    except OSError as exc:
        log.error("cycle %d: run directory %s not written: %s", done.cycle, out, exc)


def _log_record_failure(fut: Future[Totals]) -> None:
    exc = fut.exception()
    if exc is not None:
        log.error("production record: a cycle that did not complete was not recorded: %s", exc)


def _save_line_state(state: LineState, path: Path) -> None:
    try:
        state.save(path)
    except OSError as exc:
        log.error("line state %s not saved: %s", path, exc)


__all__ = ["LineCell", "NullTrace", "RecordError"]
