"""Reproduce the top winch's calibration against Table 1 (both methods' top rows).

Runs the swing method and the PTP baseline (scaled to the swing's time) on the FMU for every point
of a small grid of the top gear's sliding friction ratio, viscous friction and the AX5203 axis's
enabled power, and prints the top's per-phase energies beside the paper's with a fit score: the sum
of squared relative errors over the phases the top is driven in, plus both per-motor totals at
double weight. config/robot.yaml holds the chosen point.

    python scripts/calibrate_top.py                      # the grid around the chosen values
    python scripts/calibrate_top.py --ratio 0.25 --viscous 1e-4 --idle 25
"""

from __future__ import annotations

import argparse
import itertools
import sys
from multiprocessing import Pool
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from plc.app.run import run_cycle  # noqa: E402
from plc.config.schema import load_config  # noqa: E402
from plc.record.report import PAPER_TABLE1, PHASES_PTP, PHASES_SWING  # noqa: E402

# the phases in which the top is driven (in 2-3 and 5-6 of the swing it is braked and switched off)
FITTED = {"swing": ("1-2", "3-4", "4-5", "6-7"), "ptp": PHASES_PTP}


def run_pair(point: tuple[float, float, float]) -> tuple[tuple[float, float, float], dict]:
    ratio, viscous, idle = point
    cfg = load_config(overrides=[f"motors.top.friction_load_ratio={ratio}",
                                 f"motors.top.friction_viscous_Nms={viscous}", f"motors.top.drive_idle_W={idle}"])
    swing = run_cycle(cfg, "swing", "fmu").summary
    ptp = run_cycle(cfg, "ptp", "fmu", ptp_total_s=swing["task_time_s"]).summary
    return point, {"swing": swing, "ptp": ptp}


def score(runs: dict) -> float:
    err = 0.0
    for name, phases in (("swing", PHASES_SWING), ("ptp", PHASES_PTP)):
        ours = runs[name]["energy_J"]["motors"]["top"]["phases"]
        paper = dict(zip(phases, PAPER_TABLE1[name]["top"], strict=True))
        err += sum(((ours[k] - paper[k]) / paper[k]) ** 2 for k in FITTED[name])
        total_ours, total_paper = sum(ours[k] for k in phases), sum(paper.values())
        err += (2 * (total_ours - total_paper) / total_paper) ** 2
    return err


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ratio", default="0.2,0.25,0.35", help="sliding friction ratios (comma separated)")
    ap.add_argument("--viscous", default="5e-5,1e-4", help="viscous friction [N·m·s/rad]")
    ap.add_argument("--idle", default="24,25,26", help="enabled-axis power [W]")
    a = ap.parse_args()
    grid = list(itertools.product(*(tuple(float(v) for v in s.split(",")) for s in (a.ratio, a.viscous, a.idle))))
    print("paper top  swing", dict(zip(PHASES_SWING, PAPER_TABLE1["swing"]["top"], strict=True)))
    print("paper top  ptp  ", dict(zip(PHASES_PTP, PAPER_TABLE1["ptp"]["top"], strict=True)))
    results = []
    with Pool(2) as pool:
        for i, (point, runs) in enumerate(pool.imap(run_pair, grid), 1):
            s = score(runs)
            es, ep = runs["swing"]["energy_J"]["total"], runs["ptp"]["energy_J"]["total"]
            top = {n: runs[n]["energy_J"]["motors"]["top"]["phases"] for n in ("swing", "ptp")}
            print(f"[{i}/{len(grid)}] ratio {point[0]:g} viscous {point[1]:g} idle {point[2]:g} W: score {s:.3f}, "
                  f"saving {100 * (ep - es) / ep:.1f} %\n   swing {top['swing']}\n   ptp   {top['ptp']}", flush=True)
            results.append((s, point))
    best = min(results)
    print(f"best: ratio {best[1][0]:g}, viscous {best[1][1]:g}, idle {best[1][2]:g} W (score {best[0]:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
