"""The lift both methods share (paper §3, (1) → (2); §5: "the lift and drop state are executed at the
same speed, since these are similar and interchangeable parts in both trajectories").

Feed-forward Cartesian velocity straight up to h_d: the top and the side motor in the box's half
plane driven (the square inverse kinematics), the far side reeling in with its tension current only
while its cable shortens; camera feedback with controller.lift_feedback_gain_1_s (0 in the paper);
when the profile has run out short of h_d (cable stretch) it creeps on until the camera sees h_d.
"""

from __future__ import annotations

from plc.control.cartesian import Segment, cartesian
from plc.control.kinematics import TOP
from plc.core.images import InputImage, OutputImage
from plc.program.frame import Program
from plc.program.fsm import TaskEvent
from plc.program.monitors import Monitor
from plc.program.spec import StateSpec


class Lift:
    """The lift state of a program: its spec, and the segment it runs."""

    def __init__(self, program: Program) -> None:
        self.p = program
        self.segment: Segment | None = None

    def spec(self) -> StateSpec:
        p, m = self.p, self.p.cfg.monitors
        h = p.cfg.task.lift_height
        return StateSpec(
            monitors=(Monitor(TaskEvent.LIFTED, "lift height reached", lambda e: e.y,
                              above=h - m.lift_height_tolerance_m,
                              when=lambda e: self.segment is not None and self.segment.done(e.t)),),
            enter=self.enter, control=self.control,
            taut=lambda: (TOP, p.geo.side_in_half_plane(p.est.x)) if p.airborne() else ())

    def enter(self, img: InputImage) -> float:
        e, c = self.p.est, self.p.cfg.controller
        self.segment = Segment.between((e.x, e.y), (e.x, self.p.cfg.task.lift_height), img.t_s, c.lift_speed_m_s,
                                       c.accel_m_s2)
        return self.segment.duration_s

    def control(self, img: InputImage) -> OutputImage:
        p = self.p
        e, c, t = p.est, p.cfg.controller, img.t_s
        assert self.segment is not None
        vx, vy = self.segment.velocity(t, e.x, e.y, c.lift_feedback_gain_1_s)
        if self.segment.done(t) and e.y < p.cfg.task.lift_height:
            vy = c.creep_speed_m_s  # cable stretch left it short: creep on until monitor (2) sees h_d
        return cartesian(p.geo, *p.kinematic_xy(), vx, vy, c.tension_current_A)
