"""Can the cell do this task? The config check behind `cablecell check`, the gate of `run` and `compare`
before anything moves, a sweep's or an optimiser's infeasible point and the line's refused Start (fault
14, infeasible_task). Pure maths on a validated config, no I/O.

It judges the payload the controller is told (`controller.assumed_mass_kg`) against the cell's rating
(plc/control/rating.py), and, for the swing method, the predicted apex against the drop point
(task.target_x + controller.drop_offset_m: a fixed offset beyond the contact position, not derived from
the apex) and the swing's clearance over the neighbour; for the PTP the transport's clearance at h_d.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from plc.config.schema import CellConfig
from plc.control.rating import Apex, Rating, predict_apex, rate


@dataclass(frozen=True)
class Feasibility:
    feasible: bool
    reason: str  # one line: why not (empty when feasible)
    rating: Rating
    apex: Apex
    drop_x_m: float
    clearance_m: float  # box bottom above the neighbour where the swing (or the PTP's transport) passes it
    checks: tuple[tuple[str, bool, str], ...] = field(default=())  # (what, ok, detail) in the order checked

    def report(self) -> str:
        """A few lines for a person: the rating and what limits it, then each check."""
        lines = [self.rating.summary()]
        lines += [f"  {'ok ' if ok else 'NO '} {what}: {detail}" for what, ok, detail in self.checks]
        lines.append("feasible" if self.feasible else f"infeasible: {self.reason}")
        return "\n".join(lines)


def check_task(cfg: CellConfig, method: str = "swing") -> Feasibility:
    """Every check of the task on this cell, without moving anything; `feasible` is their conjunction and
    `reason` the first that failed."""
    apex = predict_apex(cfg)
    rating = rate(cfg, apex.x)
    mass = cfg.controller.assumed_mass_kg
    drop_x = cfg.task.target_x + cfg.controller.drop_offset_m
    margin = cfg.rating.apex_margin_m
    checks: list[tuple[str, bool, str]] = []
    told = "controller.assumed_mass_kg" if "controller.assumed_mass_kg" not in cfg.auto_keys else "payload.mass"
    checks.append(("payload within the rating", mass <= rating.rated_kg + 1e-9,
                   f"{mass:g} kg ({told}) against {rating.rated_kg:.1f} kg ({rating.limiting.part} at "
                   f"{rating.limiting.pose})"))
    if method == "swing":
        clearance = cfg.swing_clearance_m()
        checks.append(("swing clears the neighbour", clearance >= cfg.task.neighbour_clearance_m - 1e-9,
                       f"{clearance * 1000:.0f} mm below the box at h_d = {cfg.task.lift_height:.3f} m "
                       f"(task.neighbour_clearance_m {cfg.task.neighbour_clearance_m * 1000:g} mm)"))
        checks.append(("apex beyond the drop point", apex.x >= drop_x + margin,
                       f"predicted apex x = {apex.x:+.3f} m from x0 = {cfg.payload.x0:+.3f} m, drop point "
                       f"{drop_x:+.3f} m" + (f" + margin {margin:g} m" if margin else "")))
    else:
        nb = cfg.neighbour
        clearance = cfg.task.lift_height - cfg.box.height_m / 2 - (nb.centre_m[1] + nb.height_m / 2)
        checks.append(("transport clears the neighbour", clearance >= cfg.task.neighbour_clearance_m - 1e-9,
                       f"{clearance * 1000:.0f} mm below the box at h_d = {cfg.task.lift_height:.3f} m"))
    failed = [(what, detail) for what, ok, detail in checks if not ok]
    reason = ""
    if failed:
        what, detail = failed[0]
        reason = {"payload within the rating": f"payload {mass:g} kg is beyond the cell's rated "
                                               f"{rating.rated_kg:.1f} kg ({rating.limiting.line()})",
                  "apex beyond the drop point": f"the swing from x0 = {cfg.payload.x0:+.3f} m turns at "
                                                f"x = {apex.x:+.3f} m, short of the drop point {drop_x:+.3f} m"
                                                " (start further from the neighbour)",
                  }.get(what, f"{what}: no ({detail})")
    return Feasibility(not failed, reason, rating, apex, drop_x, clearance, tuple(checks))
