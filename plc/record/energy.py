"""Energy meter: per motor ∫P dt (consumed = positive part, and net), split by monitor phases;
brake coil energy from the coil commands and the coil power. Measured signals only."""

from __future__ import annotations

from collections.abc import Sequence

from plc.config.schema import CellConfig
from plc.core.images import MOTORS, InputImage, OutputImage


class EnergyMeter:
    def __init__(self, cfg: CellConfig):
        self.period_s = cfg.scan.period_s
        self.coil_W = tuple(getattr(cfg.motors, m).brake_coil_power_W for m in MOTORS)
        self.consumed = [0.0, 0.0, 0.0]
        self.net = [0.0, 0.0, 0.0]
        self.brakes = [0.0, 0.0, 0.0]
        self.coil_on_s = [0.0, 0.0, 0.0]
        self.phase_start = 0  # last monitor that fired
        self.phases: list[dict[int, float]] = [{}, {}, {}]  # by starting monitor id

    def record(self, img: InputImage, out: OutputImage, last_monitor: int) -> None:
        dt = self.period_s
        ph = last_monitor
        for k, (fb, cmd) in enumerate(((img.top, out.top), (img.left, out.left), (img.right, out.right))):
            p = fb.power_W * dt
            self.net[k] += p
            if p > 0.0:
                self.consumed[k] += p
                d = self.phases[k]
                d[ph] = d.get(ph, 0.0) + p
            if cmd.brake_coil:
                self.coil_on_s[k] += dt
                self.brakes[k] += self.coil_W[k] * dt

    def phase_table(self, monitor_order: Sequence[int]) -> list[dict[str, float]]:
        """Per motor {"a-b": J}: the segment that starts at monitor a and ends at the next one."""
        out = []
        for k in range(3):
            d = self.phases[k]
            row: dict[str, float] = {}
            for i, a in enumerate(monitor_order):
                b = monitor_order[i + 1] if i + 1 < len(monitor_order) else None
                key = f"{a}-{b}" if b is not None else f"{a}-end"
                row[key] = d.get(a, 0.0)
            if d.get(0):
                row["0-1"] = d[0]
            out.append(row)
        return out

    @property
    def motors_total(self) -> float:
        return sum(self.consumed)

    @property
    def brakes_total(self) -> float:
        return sum(self.brakes)
