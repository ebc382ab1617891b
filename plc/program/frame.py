"""The PLC program frame shared by the swing and PTP methods.

Per scan: estimator (measurement) → monitors (coordination) → FSM (coordination) → the active
state's controller (computation). Fault monitors common to both methods live here; a firing fault
puts the outputs in the safe state (drives disabled, coils off: normally-on brakes hold) in the
same scan.
"""

from __future__ import annotations

from dataclasses import dataclass

from plc.config.schema import CellConfig
from plc.core.faults import FaultCode
from plc.program.fsm import Fsm, TaskState
from plc.core.images import SAFE_OUTPUT, DriveMode, InputImage, MotorCommand, MotorFeedback, OutputImage
from plc.control.kinematics import Geometry
from plc.program.monitors import Firing, Monitor, MonitorBank
from plc.program.estimator import Estimator

ALL_STATES = frozenset(s for s in TaskState if s not in (TaskState.FAULT, TaskState.DONE))
FK_AGREE_M = 0.02  # encoder FK is used only while it agrees with the camera this well
WITH_DONE = ALL_STATES | {TaskState.DONE}  # DONE too: the brakes must report engaged in time


@dataclass(frozen=True)
class FaultRecord:
    code: FaultCode
    t_s: float
    state: TaskState
    value: float

    @property
    def kind(self) -> str:
        return self.code.name.lower()


# -- command helpers: what a state asks of one motor ------------------------------------------------
def velocity(speed_rad_s: float) -> MotorCommand:
    return MotorCommand(DriveMode.VELOCITY, 0.0, speed_rad_s, True)


def current(current_A: float) -> MotorCommand:
    return MotorCommand(DriveMode.CURRENT, current_A, 0.0, True)


FREE = MotorCommand(DriveMode.DISABLED, 0.0, 0.0, True)  # drive off, brake released: cable runs free
HELD = MotorCommand(DriveMode.DISABLED, 0.0, 0.0, False)  # drive off, brake holds: no standstill power


def brake_then_off(fb: MotorFeedback, holding: MotorCommand) -> MotorCommand:
    """Engage the brake; keep `holding` until the brake reports engaged, then switch the drive off."""
    if fb.brake_engaged:
        return HELD
    return MotorCommand(holding.mode, holding.current_set_A, holding.speed_set_rad_s, False)


def release_then(fb: MotorFeedback, cmd: MotorCommand) -> MotorCommand:
    """Release the brake; hold still (velocity 0) until it reports released, then apply `cmd`."""
    if fb.brake_engaged:
        return MotorCommand(DriveMode.VELOCITY, 0.0, 0.0, True)
    return cmd


class Program:
    """Base: owns estimator, monitors, FSM; subclasses give the table, monitors and controllers."""

    method = "abstract"
    table: dict[tuple[TaskState, int], TaskState] = {}

    def __init__(self, cfg: CellConfig):
        self.cfg = cfg
        self.geo = Geometry.from_config(cfg)
        self.est = Estimator(cfg, self.geo)
        self.fsm = Fsm(dict(self.table))
        self.monitors = MonitorBank(self.task_monitors() + self.fault_monitors())
        self.firings: list[Firing] = []
        self.fault: FaultRecord | None = None
        self.last_monitor = 0
        self.out: OutputImage = SAFE_OUTPUT
        self._pending_fault: FaultCode | None = None
        self.expected_s = 2.0  # how long the present state should take; set on entry by the method

    # -- to be provided by the method --------------------------------------------------------------
    def task_monitors(self) -> list[Monitor]:
        raise NotImplementedError

    def on_enter(self, state: TaskState, img: InputImage) -> None:
        pass

    def control(self, state: TaskState, img: InputImage) -> OutputImage:
        raise NotImplementedError

    # -- common ------------------------------------------------------------------------------------
    def operational_monitor(self) -> Monitor:
        """(1): every brake reports released, the camera delivers, the start-up time has passed."""
        return Monitor(1, "system operational", lambda e: e.t, frozenset({TaskState.STARTUP}),
                       above=self.cfg.controller.startup_s, when=lambda e: not any(e.brake) and e.frame >= 0)

    def startup_output(self) -> OutputImage:
        """Before (1): brakes released, top and left holding still, right keeping its cable taut."""
        return OutputImage(velocity(0.0), velocity(0.0), current(self.cfg.controller.tension_current_A))

    def fault_monitors(self) -> list[Monitor]:
        lim = self.cfg.limits
        ws_x, ws_y = self.cfg.geometry.workspace_x_m, self.cfg.geometry.workspace_y_m
        return [
            # before the first frame the camera may still be starting: STARTUP waits for it (and its
            # state timeout ends the wait)
            Monitor(FaultCode.CAMERA_STALE, "camera frames stale", lambda e: e.frame_age_s, ALL_STATES,
                    above=lim.camera_stale_s, fault=True, when=lambda e: e.frame >= 0 or e.calibrated),
            Monitor(FaultCode.DRIVE_STALE, "drive telemetry stale", lambda e: e.drive_age_s, ALL_STATES,
                    above=lim.drive_stale_s, fault=True),
            Monitor(FaultCode.DRIVE_FAULT, "drive reports a fault", lambda e: float(e.drive_fault), ALL_STATES,
                    above=0.5, fault=True),
            Monitor(FaultCode.WORKSPACE, "box outside the workspace x", lambda e: e.x, ALL_STATES,
                    when=lambda e: not ws_x[0] <= e.x <= ws_x[1], fault=True),
            Monitor(FaultCode.WORKSPACE, "box outside the workspace y", lambda e: e.y, ALL_STATES,
                    when=lambda e: e.y > ws_y[1], fault=True),
            Monitor(FaultCode.TASK_TIMEOUT, "cycle takes too long", lambda e: e.t, ALL_STATES,
                    above=self.cfg.task.timeout_s, fault=True),
            Monitor(FaultCode.STATE_TIMEOUT, "state outlasts its expected duration",
                    lambda e: self.fsm.time_in_state(e.t), WITH_DONE, above=0.0, fault=True,
                    bound_fn=lambda e: lim.state_timeout_factor * self.expected_s + 0.5),
            # |encoder length − camera distance| on the cables the state needs taut: > 0 slack, < 0 the
            # cable is longer than the drum says (slipped); held briefly to pass the drop's bounces
            Monitor(FaultCode.CABLE_SLACK, "cable slack or slipped where tension is needed",
                    lambda e: max((abs(e.slack_m(k)) for k in self.taut_cables()), default=0.0), ALL_STATES,
                    above=lim.slack_m, hold_s=lim.slack_hold_s, fault=True),
            Monitor(FaultCode.TENSION_LIMIT, "cable tension estimate above the limit", lambda e: max(e.tension_N),
                    ALL_STATES, above=lim.tension_max_N, fault=True),
        ]

    def taut_cables(self) -> tuple[int, ...]:
        """The cables the present state relies on being taut (checked for slack); none by default."""
        return ()

    def kinematic_xy(self) -> tuple[float, float]:
        """Where the box is for the Jacobian: forward kinematics from the encoders while the state has
        two taut cables (fresh every scan, no camera latency), the camera where cables may be slack.
        Position feedback stays on the camera (the encoders do not see cable stretch)."""
        e = self.est
        if e.fk_valid and len(self.taut_cables()) >= 2 and abs(e.fk_x - e.x) + abs(e.fk_y - e.y) < FK_AGREE_M:
            return e.fk_x, e.fk_y
        return e.x, e.y

    @property
    def state(self) -> TaskState:
        return self.fsm.state

    @property
    def completed(self) -> bool:
        return self.fsm.state == TaskState.DONE

    @property
    def finished(self) -> bool:
        """DONE with every brake holding, or FAULT: nothing more to do this cycle."""
        if self.fsm.state == TaskState.FAULT:
            return True
        if self.fsm.state == TaskState.DONE:
            return all(self.est.brake)
        return False

    def request_fault(self, code: FaultCode) -> None:
        """An outside party (runtime watchdog, line abort, I/O) demands the safe state."""
        self._pending_fault = code

    def scan(self, img: InputImage) -> OutputImage:
        est = self.est
        est.update(img)
        t = img.t_s
        state = self.fsm.state
        if state == TaskState.FAULT:
            self.out = SAFE_OUTPUT
            return self.out
        if self._pending_fault is not None or img.io_fault:
            code = self._pending_fault or FaultCode(img.io_fault)
            self._enter_fault(code, t, float(img.io_fault))
            return self.out
        fired = self.monitors.evaluate(est, state, t)
        for f in fired:
            if f.fault:
                self._enter_fault(FaultCode(f.event), t, f.value)
                return self.out
        taken = self.fsm.step([f.event for f in fired], t) if fired else None
        if taken is not None:
            self.firings.append(next(f for f in fired if f.event == taken))
            self.last_monitor = taken
            self.expected_s = 2.0 if self.fsm.state != TaskState.DONE else 0.2  # brakes engage in ≈ 20 ms
            self.on_enter(self.fsm.state, img)
        self.out = self.control(self.fsm.state, img)
        return self.out

    def _enter_fault(self, code: FaultCode, t: float, value: float) -> None:
        self.fault = FaultRecord(code, t, self.fsm.state, value)
        self.fsm.go(TaskState.FAULT, t)
        self.out = SAFE_OUTPUT
