"""The virtual cell: device emulators that speak the real protocols, backed by the plant FMU.

A plant thread steps an `FmuTarget` paced to the wall clock (absolute deadlines k·period/time_factor,
never accumulated sleeps; a late step is caught up, not skipped, so plant time stays locked to the
wall clock on average) and on every step

1. collects the drive commands the devices hold: two VESC emulators (each on its own python-can
   bus object on the cell's virtual channel) and the emulated TwinCAT PLC behind the ADS test
   server (which also owns the three brake coil outputs and applies its heartbeat watchdog),
2. writes them into the plant and advances it one plant period,
3. feeds the plant's measurable outputs back: VESC status frames at their rate, ADS feedback
   variables, and one UDP camera datagram per new camera frame of the plant (150 Hz by default).

Ground truth is kept for reports and tests only (`truth()`); it never reaches the drivers.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import can

from fmu.target import FmuTarget
from plc.config import CellConfig, CellIo
from plc.image import MOTORS, OutputImage

from .ads.emulator import AdsServer, TwinCatEmulator
from .camera.udp import CameraEmulator
from .vesc.emulator import VescEmulator


class VirtualCell:
    def __init__(self, cfg: CellConfig, io: CellIo, camera_destination: tuple[str, int],
                 ads_server: AdsServer | None = None, fmu_path: Path | None = None):
        self.cfg = cfg
        self.io = io
        vc = io.virtual
        ratio = vc.plant_period_s / cfg.plant.step_s
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError("cell.virtual.plant_period_s must be a whole multiple of plant.step_s")
        self.period_s = vc.plant_period_s
        self.time_factor = vc.time_factor
        self._camera_destination = camera_destination
        self._own_ads = ads_server is None
        self.ads_server = ads_server or AdsServer(io.ads.ip_address)
        self._fmu_path = fmu_path
        self.plant: FmuTarget | None = None
        self.vescs: dict[str, VescEmulator] = {}
        self.plc: TwinCatEmulator | None = None
        self.camera: CameraEmulator | None = None
        self._buses: list[can.BusABC] = []
        self._lock = threading.Lock()  # plant step vs truth()/inject()/reset from the caller's thread
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.steps = 0
        self.late_steps = 0  # steps that started after their deadline (hypervisor, GIL, overload)
        self._truth_row: tuple = ()
        self._cam_frame = -1
        self._first_step = threading.Event()

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self.plant = FmuTarget(self.cfg, self._fmu_path)
        self.plant.start()
        v = self.io.vesc
        for name in ("left", "right"):
            bus = can.Bus(interface="virtual", channel=v.channel, receive_own_messages=False)
            self._buses.append(bus)
            self.vescs[name] = VescEmulator(bus, getattr(v, name), v.status_rate_hz,
                                            self.io.virtual.command_timeout_s, v.supply_voltage_V)
        if self._own_ads:
            self.ads_server.start()
        self.plc = TwinCatEmulator(self.ads_server, self.io.ads.variables, self.io.ads.watchdog_s)
        self.plc.install()
        self.camera = CameraEmulator(self._camera_destination)
        self._step(0)  # feedback variables and first status exist before any driver reads
        self._thread = threading.Thread(target=self._run, name="virtual-cell-plant", daemon=True)
        self._thread.start()
        if not self._first_step.wait(5.0):
            raise RuntimeError("virtual cell plant thread did not start")

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for bus in self._buses:
            bus.shutdown()
        self._buses = []
        if self.camera is not None:
            self.camera.close()
        if self._own_ads:
            self.ads_server.stop()
        if self.plant is not None:
            self.plant.close()
            self.plant = None

    @property
    def error(self) -> BaseException | None:
        """An exception that stopped the plant thread (the plant refused a step)."""
        return self._error

    # -- the plant thread ----------------------------------------------------------------------
    def _run(self) -> None:
        wall_period = self.period_s / self.time_factor
        t0 = time.monotonic()
        k = 1
        self._first_step.set()
        try:
            while not self._stop.is_set():
                deadline = t0 + k * wall_period
                remaining = deadline - time.monotonic()
                if remaining > 0:
                    time.sleep(remaining)  # 3.11 sleeps to an absolute monotonic deadline internally
                elif remaining < -wall_period:
                    self.late_steps += 1
                with self._lock:
                    self._step(k)
                k += 1
        except BaseException as exc:  # noqa: BLE001 - surfaced through .error, the cell goes quiet
            self._error = exc

    def _step(self, k: int) -> None:
        t = k * self.period_s  # plant time of this step's start, never accumulated
        plant, plc = self.plant, self.plc
        top, coils = plc.commands(t)
        left = self.vescs["left"].poll_commands(t)
        right = self.vescs["right"].poll_commands(t)
        plant.write(OutputImage(
            top=_with_coil(top, coils[0]), left=_with_coil(left, coils[1]),
            right=_with_coil(right, coils[2])))
        plant.advance(self.period_s)
        img = plant.read()
        t_after = t + self.period_s
        brakes = (img.top.brake_engaged, img.left.brake_engaged, img.right.brake_engaged)
        plc.publish(img.top.angle_rad, img.top.speed_rad_s, img.top.current_A, img.top.voltage_V, brakes)
        for name in ("left", "right"):
            fb = img.motor(name)
            self.vescs[name].publish(t_after, fb.angle_rad, fb.speed_rad_s, fb.current_A, fb.voltage_V)
        if img.camera_frame != self._cam_frame:
            self._cam_frame = img.camera_frame
            if not math.isnan(img.camera_x_m):
                self.camera.send(img.camera_frame, t_after, img.camera_x_m, img.camera_y_m)
        self._truth_row = plant.truth_row()
        self.steps += 1

    # -- for tests and reports -----------------------------------------------------------------
    def truth_names(self) -> tuple[str, ...]:
        return self.plant.truth_names()

    def truth(self) -> dict[str, float]:
        with self._lock:
            row = self._truth_row
        return dict(zip(self.truth_names(), row, strict=True))

    def reset_scenario(self) -> None:
        with self._lock:
            self.plant.reset_scenario()
            self._cam_frame = -1

    def inject(self, kind: str, where: str | None, active: bool) -> bool:
        """Plant faults (drive_fault:M, cable_slack:M, camera_dropout) and I/O faults:
        vesc_status_loss:left|right (the emulator stops its status), ads_loss (connections cut)."""
        with self._lock:
            if kind == "vesc_status_loss" and where in self.vescs:
                self.vescs[where].status_enabled = not active
                return True
            if kind == "ads_loss":
                if active:
                    self.ads_server.drop_clients()
                return True
            if kind == "drive_fault" and where == "top":
                self.plc.drive_error = active  # the AX5203 reports its error through the PLC
            if kind in ("drive_fault", "cable_slack", "camera_dropout") and (where in MOTORS or not where):
                return self.plant.inject(kind, where, active)
        return False


def _with_coil(cmd, coil: bool):
    return type(cmd)(cmd.mode, cmd.current_set_A, cmd.speed_set_rad_s, coil)
