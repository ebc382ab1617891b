"""ADS driver for the TwinCAT side of the cell: top axis (AX5203 + AM8032) and the brake I/O.

The TwinCAT PLC exposes the axis as plain PLC variables in SI units at the motor shaft, positive
reeling the cable in (the PLC program does the NC/drive scaling and sign), named in
config/cell.yaml `cell.ads.variables`. Per scan there is exactly one ADS sum read (all feedback:
position, velocity, current, voltage, power, drive error, watchdog state, three brake feedback
inputs) and one ADS sum write (enable, mode, velocity and current setpoints, the three brake coil
outputs and a heartbeat counter the PLC's watchdog checks). Symbol information is fetched once
in `open()`, so scans cost one round trip each.

A failed round trip (timeout or a dropped connection) latches `lost`: the driver stops talking
(no 20 ms timeout per scan) and reports ADS_LOST. The PLC's own watchdog then disables the drive
and drops the coils, so the normally-on brakes hold without us.
"""

from __future__ import annotations

from dataclasses import dataclass

import pyads

from plc.config import AdsLink
from plc.image import DriveMode, MotorCommand

ADS_ERRORS = (pyads.ADSError, OSError, KeyError)  # KeyError: pyads' error-code table on odd codes


@dataclass(frozen=True, slots=True)
class AdsFeedback:
    angle_rad: float
    speed_rad_s: float
    current_A: float
    voltage_V: float
    power_W: float
    drive_error: bool
    watchdog_tripped: bool
    brake_engaged: tuple[bool, bool, bool]  # top, left, right


class AdsLost(RuntimeError):
    """The ADS link to the TwinCAT runtime failed (latched)."""


class TwinCatAds:
    def __init__(self, link: AdsLink):
        self.link = link
        v = link.variables
        self.read_names = [v.position, v.velocity, v.current, v.voltage, v.power, v.drive_error,
                           v.watchdog_tripped, v.brake_engaged_top, v.brake_engaged_left,
                           v.brake_engaged_right]
        self._v = v
        self._conn: pyads.Connection | None = None
        self._heartbeat = 0
        self.round_trips = 0
        self.lost = False
        self.error = ""

    def open(self) -> None:
        """Connect, fetch symbol info for every variable once, and write the safe outputs."""
        conn = pyads.Connection(self.link.ams_net_id, self.link.port, self.link.ip_address)
        conn.open()
        conn.set_timeout(self.link.timeout_ms)
        self._conn = conn
        self.lost = False
        try:
            self.read()
            self.write(MotorCommand(), (False, False, False))
        except AdsLost:
            self.close()
            raise
        # symbol look-ups are one round trip per variable, done once here
        self.round_trips += len(self.read_names) + len(self._write_values(MotorCommand(), (False,) * 3))

    def read(self) -> AdsFeedback:
        """One sum read (read_list_by_name) of all feedback variables."""
        r = self._round_trip(lambda c: c.read_list_by_name(self.read_names))
        vals = [r[n] for n in self.read_names]
        for name, val in zip(self.read_names, vals, strict=True):
            if isinstance(val, str):  # pyads puts the per-variable ADS error text in place of a value
                self._fail(f"reading {name}: {val}")
        return AdsFeedback(float(vals[0]), float(vals[1]), float(vals[2]), float(vals[3]), float(vals[4]),
                           bool(vals[5]), bool(vals[6]), (bool(vals[7]), bool(vals[8]), bool(vals[9])))

    def _write_values(self, top: MotorCommand, coils: tuple[bool, bool, bool]) -> dict:
        v = self._v
        enabled = top.mode != DriveMode.DISABLED
        return {
            v.enable: enabled,
            v.mode: int(top.mode),
            v.velocity_set: float(top.speed_set_rad_s) if top.mode == DriveMode.VELOCITY else 0.0,
            v.current_set: float(top.current_set_A) if top.mode == DriveMode.CURRENT else 0.0,
            v.coil_top: bool(coils[0]),
            v.coil_left: bool(coils[1]),
            v.coil_right: bool(coils[2]),
            v.heartbeat: self._heartbeat,
        }

    def write(self, top: MotorCommand, coils: tuple[bool, bool, bool]) -> None:
        """One sum write (write_list_by_name): setpoints, coils and the watchdog heartbeat."""
        self._heartbeat = (self._heartbeat + 1) & 0xFFFFFFFF  # UDINT; the PLC only checks for change
        values = self._write_values(top, coils)
        res = self._round_trip(lambda c: c.write_list_by_name(values))
        for name, status in res.items():
            if status != "no error":
                self._fail(f"writing {name}: {status}")

    def safe(self) -> None:
        """Best effort: drive disabled, coils off. The PLC watchdog covers us if this fails."""
        if self._conn is None or self.lost:
            return
        try:
            self.write(MotorCommand(), (False, False, False))
        except AdsLost:
            pass

    def close(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except ADS_ERRORS:
                pass  # the route is gone with the connection; nothing left to release
            self._conn = None

    def _round_trip(self, fn):
        if self.lost or self._conn is None:
            raise AdsLost(self.error or "ADS not connected")
        try:
            out = fn(self._conn)
        except ADS_ERRORS as exc:
            self._fail(str(exc))
        self.round_trips += 1
        return out

    def _fail(self, message: str):
        self.lost = True
        self.error = message
        raise AdsLost(message)
