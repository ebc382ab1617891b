"""The swing method (paper §3): lift, pendulum swing on the braked top cable, brake-band drop,
and fine positioning by contact. Monitors (1)–(7) end the states; controllers are simple."""

from __future__ import annotations

from plc.control.cartesian import Segment, cartesian
from plc.program.fsm import TaskState as S
from plc.core.images import InputImage, OutputImage
from plc.control.kinematics import LEFT, RIGHT, TOP
from plc.program.monitors import Monitor
from plc.control.profiles import Trapezoid
from plc.program.frame import FREE, HELD, Program, brake_then_off, current, release_then, velocity


def _states(*s: S) -> frozenset[int]:
    return frozenset(s)


class SwingProgram(Program):
    method = "swing"
    table = {
        (S.STARTUP, 1): S.LIFT,
        (S.LIFT, 2): S.SWING,
        (S.SWING, 3): S.DROP,
        (S.DROP, 4): S.CLEAR,
        (S.CLEAR, 5): S.SLIDE,
        (S.SLIDE, 6): S.PLACE,
        (S.PLACE, 7): S.DONE,
    }

    def __init__(self, cfg):
        c = cfg.controller
        self.c = c
        self.half_h = cfg.box.height_m / 2
        self.target_x = cfg.task.target_x
        self.lift_height = cfg.task.lift_height
        self.x_drop = cfg.task.target_x + c.drop_offset_m
        self.profile: Trapezoid | None = None
        self.segment: Segment | None = None
        self.profile_t0 = 0.0
        self.start_xy = (0.0, 0.0)
        self.swing_x_max = -1e9
        self.swing_right_peak = 0.0
        self.drop_right_braked = True
        self.drop_switch_t = 0.0
        self.left_braked = False
        self.left_switch_t = 0.0
        self.clear_y = 0.0
        self.contact_x_ref = 0.0
        self.motion_t0: float | None = None
        super().__init__(cfg)

    # -- monitors (1)–(7) ----------------------------------------------------------------------------
    def task_monitors(self) -> list[Monitor]:
        c = self.c
        half_h = self.half_h
        near_ground = half_h + 0.010  # task knowledge: the ground is at y = 0; impacts only count near it
        on_ground = half_h + c.ground_margin_m + 0.002  # camera: box bottom within the margin (+2 px)
        return [
            self.operational_monitor(),
            Monitor(2, "lift height reached", lambda e: e.y, _states(S.LIFT),
                    above=self.lift_height - 0.003, when=lambda e: self._profile_done(e.t)),
            Monitor(3, "swing apex", lambda e: e.x, _states(S.SWING),
                    when=lambda e: self._apex(e)),
            Monitor(4, "ground impact (top current step)", lambda e: abs(e.top_current_dev), _states(S.DROP),
                    above=c.impact_current_A, when=lambda e: e.y < near_ground and self._moving_for(e.t)),
            Monitor(4, "ground reached (camera)", lambda e: e.y, _states(S.DROP),
                    below=half_h + c.ground_margin_m, when=lambda e: abs(e.vy) < 0.02, hold_s=0.05),
            Monitor(5, "clearance reached", lambda e: e.y, _states(S.CLEAR),
                    bound_fn=lambda e: self.clear_y, above=0.0),
            Monitor(6, "contact with the neighbour", lambda e: abs(e.vx), _states(S.SLIDE),
                    below=c.contact_speed_m_s, hold_s=c.contact_still_s,
                    when=lambda e: e.x < self.contact_x_ref + 0.01 and self.fsm.time_in_state(e.t) > 0.1
                    and e.y > on_ground),  # stopped on the ground is not contact with the neighbour
            Monitor(7, "ground contact (top current step)", lambda e: abs(e.top_current_dev), _states(S.PLACE),
                    above=c.impact_current_A, when=lambda e: e.y < on_ground and self._moving_for(e.t)),
            # (a current step from a slipped cable higher up is not ground contact)
            Monitor(7, "ground reached (camera)", lambda e: e.y, _states(S.PLACE), below=half_h + c.ground_margin_m,
                    when=lambda e: abs(e.vy) < 0.02 and self._moving_for(e.t), hold_s=0.1),
        ]

    def taut_cables(self) -> tuple[int, ...]:
        """Cables that carry the box in this state (box clear of the ground)."""
        e, st = self.est, self.fsm.state
        airborne = e.y > self.half_h + 0.02
        if st == S.LIFT and airborne:
            return (TOP, self.geo.side_in_half_plane(e.x))
        if st in (S.SWING, S.SLIDE) or (st in (S.DROP, S.PLACE) and airborne):
            return (TOP,)
        return ()

    def _moving_for(self, t: float) -> bool:
        """The top has paid out long enough for its current filter to settle (no start transient)."""
        return self.motion_t0 is not None and t - self.motion_t0 > 3 * self.c.impact_filter_s

    def _note_motion(self, fb, t: float) -> None:
        if self.motion_t0 is None and not fb.brake_engaged:
            self.motion_t0 = t
            self.est.reset_current_filter()

    def _profile_done(self, t: float) -> bool:
        return self.segment is not None and self.segment.done(t)

    def _apex(self, e) -> bool:
        """Direction of motion reverses: the far cable stops reeling in, or x turns back."""
        if self.fsm.time_in_state(e.t) < 0.3 or e.x < self.start_xy[0] + 0.2:
            return False
        return (self.swing_right_peak > 50.0 and e.speed[RIGHT] <= 0.0) or e.x < self.swing_x_max - 0.002

    # -- state entry ---------------------------------------------------------------------------------
    def on_enter(self, state: S, img: InputImage) -> None:
        e = self.est
        self.start_xy = (e.x, e.y)
        self.motion_t0 = None
        t = img.t_s
        c = self.c
        if state == S.LIFT:
            self.segment = Segment.between((e.x, e.y), (e.x, self.lift_height), t, c.lift_speed_m_s, c.accel_m_s2)
            self.expected_s = self.segment.duration_s
        elif state == S.SWING:
            self.swing_x_max, self.swing_right_peak = e.x, 0.0
            self.expected_s = 1.5  # half a pendulum period (1.03 s) slowed by the near drum
        elif state == S.DROP:
            self.drop_right_braked, self.drop_switch_t = True, t
            self.profile = Trapezoid(-(e.y - self.half_h), c.lift_speed_m_s, c.accel_m_s2)
            self.profile_t0 = t
            self.expected_s = self.profile.duration_s
        elif state == S.CLEAR:
            top_y = self.geo.pulleys[TOP][1]
            swing_drop = (e.x**2 - self.target_x**2) / (2 * (top_y - e.y))  # the slide arcs downwards
            # camera, not the top encoder: after the landing the top cable is slack by an unknown amount
            self.clear_y = self.half_h + c.clearance_m + max(swing_drop, 0.0)
            self.profile = Trapezoid(max(self.clear_y - e.y, 0.001) * 2.0, c.clear_speed_m_s, c.accel_m_s2)
            self.profile_t0 = t
            self.expected_s = self.profile.duration_s
        elif state == S.SLIDE:
            self.contact_x_ref = self.target_x
            self.expected_s = 1.5
        elif state == S.PLACE:
            self.profile = Trapezoid(-(e.y - self.half_h) - 0.02, c.place_speed_m_s, c.accel_m_s2)
            self.profile_t0 = t
            self.expected_s = self.profile.duration_s

    def _left_after_swing(self, t: float):
        """Beyond the paper: once the left cable hangs slack by more than slack_brake_m (encoder
        length minus camera distance) it carries nothing, so its brake may hold and its coil save
        power; released again before the slack is used up by the box moving away."""
        c, slack = self.c, self.est.slack_m(LEFT)
        want = slack > c.slack_brake_m if not self.left_braked else slack > c.slack_brake_m / 2
        if want != self.left_braked and t - self.left_switch_t >= c.brake_min_dwell_s:
            self.left_braked, self.left_switch_t = want, t
        return HELD if self.left_braked else FREE

    # -- controllers ---------------------------------------------------------------------------------
    def _vertical(self, t: float) -> float:
        """Feed-forward vertical speed of the present profile."""
        return self.profile.at(t - self.profile_t0)[1]

    def control(self, state: S, img: InputImage) -> OutputImage:
        e, c = self.est, self.c
        t = img.t_s
        if state == S.STARTUP:
            return self.startup_output()
        if state == S.LIFT:
            # the paper lifts with a feed-forward Cartesian velocity (gain 0: no position tracking)
            vx, vy = self.segment.velocity(t, e.x, e.y, c.lift_feedback_gain_1_s)
            if self.segment.done(t) and e.y < self.lift_height:
                vy = c.creep_speed_m_s  # cable stretch left it short: creep on until monitor (2) sees h_d
            return cartesian(self.geo, *self.kinematic_xy(), vx, vy, c.tension_current_A)
        if state == S.SWING:
            self.swing_x_max = max(self.swing_x_max, e.x)
            self.swing_right_peak = max(self.swing_right_peak, e.speed[RIGHT])
            return OutputImage(brake_then_off(img.top, velocity(0.0)), FREE, current(c.swing_tension_current_A))
        if state == S.DROP:
            self._note_motion(img.top, t)
            v = self._vertical(t)
            w_top = self.geo.reel_speed(TOP, e.x, e.y, 0.0, v)
            # one-sided band: released above it the box swings back towards x = 0 from near rest, and is
            # caught again after a short travel, before it has gathered speed
            # The right cable must pay out about as fast as a straight descent needs; once it runs
            # faster (encoder) the swing is gathering speed and the brake catches it early and softly.
            payout_m_s = -e.speed[RIGHT] * self.geo.cable_m_per_rad[RIGHT]
            needed_m_s = max(-self.geo.reel_speed(RIGHT, e.x, e.y, 0.0, v) * self.geo.cable_m_per_rad[RIGHT], 0.0)
            want = self.drop_right_braked
            if e.x < self.x_drop or payout_m_s > c.drop_payout_factor * needed_m_s + 0.02:
                want = True  # on the right circle: paying out the top moves it outwards
            elif e.x > self.x_drop + c.drop_band_m:
                want = False
            if want != self.drop_right_braked and t - self.drop_switch_t >= c.brake_min_dwell_s:
                self.drop_right_braked, self.drop_switch_t = want, t  # a brake needs time to act
            right = (brake_then_off(img.right, current(c.swing_tension_current_A))
                     if self.drop_right_braked else FREE)
            return OutputImage(release_then(img.top, velocity(w_top)), self._left_after_swing(t), right)
        if state == S.CLEAR:  # straight up, top + right driven (feed-forward), the left stays free
            out = cartesian(self.geo, *self.kinematic_xy(), 0.0, self._vertical(t), 0.0, side=RIGHT)
            return OutputImage(out.top, self._left_after_swing(t), release_then(img.right, out.right))
        if state == S.SLIDE:
            return OutputImage(brake_then_off(img.top, velocity(0.0)), self._left_after_swing(t), FREE)
        if state == S.PLACE:  # straight down along the neighbour, top + right driven (feed-forward)
            self._note_motion(img.top, t)
            out = cartesian(self.geo, *self.kinematic_xy(), 0.0, self._vertical(t), 0.0, side=RIGHT)
            return OutputImage(release_then(img.top, out.top), self._left_after_swing(t), out.right)
        if state == S.DONE:
            return OutputImage(brake_then_off(img.top, velocity(0.0)), HELD, brake_then_off(img.right, FREE))
        raise AssertionError(f"no controller for {state!r}")
