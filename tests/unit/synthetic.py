"""Synthetic input images: what a cell would measure for a box at (x, y), without any plant.

The encoder angles are those of cables that run straight from the pulleys to the box (as after
the program's homing against the camera), so a program sees consistent, taut cables unless a test
says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from plc.config.schema import CellConfig
from plc.control.kinematics import Geometry
from plc.core.images import InputImage, MotorFeedback


@dataclass
class SyntheticCell:
    """Builds one input image per scan from a box position and per-motor overrides."""

    cfg: CellConfig
    t_s: float = 0.0
    frame: int = 0
    brakes: list[bool] = field(default_factory=lambda: [True, True, True])
    currents: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    speeds: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    slack_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # encoder length beyond the camera's
    camera_age_s: float = 0.0
    io_fault: int = 0

    def __post_init__(self) -> None:
        self.geo = Geometry.from_config(self.cfg)
        self.x, self.y = self.cfg.payload.x0, self.cfg.payload.y0
        self._l0 = [self.geo.length(k, self.x, self.y) for k in range(3)]

    def image(self) -> InputImage:
        c = self.geo.cable_m_per_rad
        angles = [-(self.geo.length(k, self.x, self.y) + self.slack_m[k] - self._l0[k]) / c[k] for k in range(3)]
        m = [MotorFeedback(angles[k], self.speeds[k], self.currents[k], 24.0, 0.0, self.brakes[k]) for k in range(3)]
        return InputImage(self.t_s, m[0], m[1], m[2], self.x, self.y, self.frame, self.camera_age_s, self.io_fault)

    def step(self, period_s: float, new_frame: bool = True) -> None:
        """Advance the cell's clock by one scan; the camera delivers a new frame unless told not to."""
        self.t_s += period_s
        if new_frame:
            self.frame += 1
