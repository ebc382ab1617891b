"""The line cell: PackML around the task program, commanded by the line PLC (what `serve` scans).

Coordination only. The pieces are the ones `cablecell run` uses: `ScanRuntime` paces the scan
(absolute deadlines, --pace factor, overrun and lateness statistics, watchdog), `make_program`
builds a fresh swing or PTP program per cycle, `EnergyMeter` measures each cycle, the target is
the FMU / virtual / real cell, and `LineServer` is the Modbus TCP server beside the scan.

`LineCell` is what the runtime scans in place of a bare program. Per scan it:
  1. acts on the line's commands taken at the previous scan's exchange (one command per scan),
     and on a stale line heartbeat;
  2. runs the current PackML state: the task program in Execute, a safe or bring-to-rest output
     image in the other states, the scenario reset in Resetting, the durable counter write in
     Completing;
  3. publishes the status and takes the next commands in one `exchange()` (one lock, no network
     I/O on the scan thread).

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
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from plc.config.schema import CellConfig, ConfigError
from plc.control.commands import brake_then_off, release_then, velocity
from plc.core.faults import FaultCode, FaultRecord
from plc.core.images import SAFE_COMMAND, SAFE_OUTPUT, DriveMode, InputImage, OutputImage
from plc.core.scanned import Scanned
from plc.core.target import Target, TargetError
from plc.line.modbus_server import LineServer
from plc.line.packml import Command, PackML, State
from plc.line.persistence import LineTotals
from plc.line.planning import CyclePlan, CyclePlanner
from plc.line.registers import M_PER_01MM, CellStatus, LineCommands
from plc.program.frame import Program
from plc.program.fsm import TaskState
from plc.record.energy import EnergyMeter
from plc.runtime.inject import InjectError, Injection, Injector
from plc.runtime.scan import ScanRuntime

STATS_WINDOW = 200_000  # scans of timing statistics kept: serve runs for days, memory must not grow
SETTLE_S = 1.0  # cell time an acting state may wait for the brakes before it is a fault
STATS_WINDOW = 200_000  # scans of timing statistics kept: serve runs for days, memory must not grow
# Pendulum phases of the swing method: gravity drives the box; a hold waits for their end.
BALLISTIC = frozenset({TaskState.SWING, TaskState.SLIDE})
# States in which a cycle is in progress (an Abort here is an operator/line e-stop, fault 1).
CYCLE_STATES = frozenset({State.STARTING, State.EXECUTE, State.HOLDING, State.HELD, State.UNHOLDING})
# States in which drives may be enabled: a watchdog trip here can let the load move unsupervised.
MOTION_STATES = frozenset({State.EXECUTE, State.HOLDING, State.UNHOLDING, State.STOPPING})

# -- the PackML cell: what the runtime scans ----------------------------------------------------
class LineCell(Scanned):
    """PackML around the task program; program-shaped for ScanRuntime (scan, state, last_monitor,
    fault, request_fault, finished). Owned by the scan thread; `snapshot()` is safe from others."""

    def __init__(self, cfg: CellConfig, target: Target, server: LineServer, planner: CyclePlanner,
                 worker: ThreadPoolExecutor, state_path: Path, totals: LineTotals,
                 injections: list[Injection], log: Callable[[str], None],
                 make_program: Callable[[CellConfig, str, float | None], Program]) -> None:
        self.cfg = cfg
        self.make_program = make_program  # the composition root's program registry
        self.target = target
        self.server = server
        self.planner = planner
        self.worker = worker
        self.state_path = state_path
        self.totals = totals
        self.injections = injections
        self.log = log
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
        self._save: Future[None] | None = None
        # line interface
        self._cmds: LineCommands | None = None
        self._ack = 0
        self._nak = 0
        self._hold_fault = FaultCode.NONE  # why the cell is held (12: line heartbeat), not a PackML fault
        self._pending_fault: FaultCode | None = None
        self._hb_t0 = time.monotonic()
        self._hb_period_s = cfg.line.cell_heartbeat_s
        self._box = (totals.last_box_x_m, totals.last_box_y_m)
        self._state_scans = 0
        self._released_at: int | None = None  # Unholding: scan count when the brakes reported released
        self._unhold_settle_s = 3 * cfg.controller.impact_filter_s
        self._last_img: InputImage | None = None
        self.cycles_this_run = 0
        self.watchdog_ignored = 0
        self.exchange_ns: deque[int] = deque(maxlen=STATS_WINDOW)
        self.transitions: deque[tuple[float, State, State, str]] = deque(maxlen=1000)
        self._cmds = self.server.exchange(self._status())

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
        if self._pending_fault is not None:
            self._on_requested_fault(self._pending_fault, img)
            self._pending_fault = None
        if self._cmds is not None:
            self._take(self._cmds, img)
        self._state_scans += 1  # scans in the current state: the acting states' settle timeouts
        out = self._act(img)
        self.out = out
        t0 = time.perf_counter_ns()
        self._cmds = self.server.exchange(self._status())
        self.exchange_ns.append(time.perf_counter_ns() - t0)
        return out

    # -- line commands -----------------------------------------------------------------------------
    def _take(self, cmds: LineCommands, img: InputImage) -> None:
        pm = self.packml
        if cmds.command is not None:
            self._command(cmds, img)
        # A stale line heartbeat holds a moving cell (not a fault: the cell itself is fine).
        if cmds.heartbeat_stale and pm.state in (State.EXECUTE, State.UNHOLDING) and pm.command(Command.HOLD):
            self._hold_fault = FaultCode.LINE_HEARTBEAT
            self._entered(img, f"line heartbeat stale {cmds.heartbeat_age_s:.2f} s")

    def _command(self, cmds: LineCommands, img: InputImage) -> None:
        pm = self.packml
        cmd, seq = cmds.command, cmds.command_seq
        assert cmd is not None
        reason: str | None = None
        if not pm.allowed(cmd):
            pm.command(cmd)  # refused: PackML says why and changes nothing
            reason = pm.refusal
        elif cmd in (Command.START, Command.UNHOLD) and cmds.heartbeat_stale:
            # motion would be held again at once: a line that is not beating does not start the robot
            reason = f"{cmd.name.title()} refused: the line heartbeat is stale ({cmds.heartbeat_age_s:.1f} s)"
        elif cmd is Command.START:
            reason = self._plan(cmds)
        if reason is not None:
            self._nak = seq
            self.log(f"{self._stamp()} refused command {cmd.name.title()} (seq {seq}): {reason}")
            return
        if cmd is Command.ABORT and pm.state in CYCLE_STATES:
            pm.fault(FaultCode.ESTOP)  # same transition as Abort; the line sees why (fault 1)
        else:
            pm.command(cmd)
        self._ack = seq
        if cmd in (Command.UNHOLD, Command.STOP, Command.ABORT, Command.HOLD):
            self._hold_fault = FaultCode.NONE  # cleared by these; a commanded hold has no fault behind it
        self._entered(img, None)

    def _plan(self, cmds: LineCommands) -> str | None:
        """Validate the cycle the Start asks for before accepting it: a refused Start changes nothing."""
        counts = round(cmds.target_x_m / M_PER_01MM)
        try:
            cfg = self.planner.config(counts)
        except ConfigError as exc:
            return f"Start refused: {exc}"
        self.plan = CyclePlan(cfg, cmds.controller_name, counts)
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
            self._drop_cycle()
            self._entered(img, f"{why}: {code.name.lower()}")

    def abort_on_target_error(self, exc: TargetError) -> None:
        """The runtime stopped on a TargetError: the cell aborts and keeps serving the line."""
        self.fault = None
        self._pending_fault = None
        self._dirty = True
        self._fault(FaultCode(exc.code), self._last_img, f"target: {exc}")

    def _drop_cycle(self) -> None:
        """The cycle cannot be resumed (Stop, Abort, fault): forget the program."""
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
                self.log(f"{self._stamp()} no swing reference for PTP ({exc}); PTP runs untimed")
        try:
            program = self.make_program(plan.cfg, plan.controller, ptp_total)
        except ValueError as exc:  # PtpError: the timing cannot be met on this config
            self.log(f"{self._stamp()} cannot build the {plan.controller} program: {exc}")
            self._fault(FaultCode.TASK_TIMEOUT, img, "planning")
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
        if self.runtime is not None:
            self.meter = EnergyMeter(plan.cfg, paced=not self.target.simulated_time)  # this cycle's only
            self.runtime.meter = self.meter
        self._complete(img)
        return SAFE_OUTPUT

    def _scan_program(self, img: InputImage) -> OutputImage:
        program = self.program
        assert program is not None
        if self._t_prog_last is None:
            self._t_offset = img.t_s  # the program's first scan is at t = 0, as in `cablecell run`
        elif self._paused:
            # Freeze the program's clock over the hold: its profiles and timers resume where they were.
            self._t_offset += img.t_s - self._t_prog_last - self.period_s
        self._paused = False
        self._t_prog_last = img.t_s
        pimg = img._replace(t_s=img.t_s - self._t_offset) if self._t_offset else img
        if self.injector is not None:
            try:
                self.injector(pimg.t_s)  # --inject times are cycle times, re-armed every cycle
            except InjectError as exc:
                self.log(f"{self._stamp()} injection dropped: {exc}")
                self.injector = None
        out = program.scan(pimg)
        self.last_monitor = program.last_monitor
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
        """cycles_done += 1, the cycle's energy (motors + brakes, J) and the box position; written
        atomically on the worker thread (fsync takes milliseconds), Completing waits for it."""
        meter = self.meter
        energy = meter.motors_total + meter.brakes_total if meter is not None else 0.0
        t = self.totals
        self.totals = LineTotals(t.cycles_done + 1, energy, t.total_energy_J + energy, *self._box)
        plan = self.plan
        extra = {"controller": plan.controller if plan else None,
                 "target_x_m": plan.cfg.task.target_x if plan else None,
                 "completed": program.completed,
                 "monitors": [{"id": f.event, "t": round(f.t_s, 4)} for f in program.firings],
                 "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        self._save = self.worker.submit(self.totals.save, self.state_path, extra)
        self.cycles_this_run += 1

    def _completing(self, img: InputImage) -> OutputImage:
        """Complete only once the cycle's count is on disk."""
        save = self._save
        if save is None or save.done():
            if save is not None and save.exception() is not None:  # the cycle did happen: say it loudly
                self.log(f"{self._stamp()} WARNING: line state not saved: {save.exception()}")
            self._save = None
            self._complete(img, f"cycle {self.totals.cycles_done}, {self.totals.last_cycle_energy_J:.2f} J")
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
        self.log(f"{self._stamp()} {tr.source.name.title()} -> {tr.target.name.title()} ({tr.cause}){fault}{extra}")

    def _cell_time(self) -> float:
        return self.runtime.k * self.period_s if self.runtime is not None else 0.0

    def _stamp(self) -> str:
        return f"[serve] t={self._cell_time():9.3f} s"

    def _fault_code(self) -> FaultCode:
        code = self.packml.fault_code
        return code if code is not FaultCode.NONE else self._hold_fault

    def _status(self) -> CellStatus:
        t = self.totals
        return CellStatus(
            state=self.packml.state,
            command_ack=self._ack,
            # wall clock: the line watches it in real time whatever --pace is; it stops when the scan does
            cell_heartbeat=int((time.monotonic() - self._hb_t0) / self._hb_period_s),
            monitor=self.last_monitor,
            fault=int(self._fault_code()),
            cycles_done=t.cycles_done,
            last_cycle_energy_J=t.last_cycle_energy_J,
            box_x_m=self._box[0],
            box_y_m=self._box[1],
            command_nak=self._nak,
        )

    def idle_scan(self) -> None:
        """Serve the line with the last good image while the target is failing (no I/O)."""
        if self._last_img is not None:
            self.scan(self._last_img)


