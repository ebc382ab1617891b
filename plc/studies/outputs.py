"""What a sweep writes: sweep.csv, sweep.json, a plot per swept key and report.md.

Energies are rounded once, here, at write, to ENERGY_DECIMALS (0.1 mJ); the claim that rows are
identical whichever executor ran them is about these written values.
"""

from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path
from typing import Any

from plc.config.schema import CellConfig
from plc.record.figures import figure, save
from plc.record.files import write_json_atomic
from plc.studies.sweep import ENERGY_COLUMNS, ENERGY_DECIMALS, SweepResult, value_text


def written_row(row: dict) -> dict:
    """The row as the files hold it: energies rounded to ENERGY_DECIMALS."""
    out = dict(row)
    for c in ENERGY_COLUMNS:
        if out.get(c) is not None:
            out[c] = round(float(out[c]), ENERGY_DECIMALS)
    return out


def _json_value(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_json_value(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN
    return value


def _csv_value(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # the shortest text that reads back bit for bit
    if isinstance(value, list | tuple):
        return value_text(value)
    return str(value)


def write_csv(path: Path, result: SweepResult) -> None:
    cols = result.columns
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in result.rows:
            r = written_row(row)
            w.writerow([_csv_value(r[c]) for c in cols])
    tmp.replace(path)


def read_csv(path: Path) -> list[dict[str, str]]:
    """sweep.csv back as text cells (tests compare written values)."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def write_json(path: Path, result: SweepResult, base: CellConfig, args: dict) -> dict:
    doc = {
        "args": args,
        "axes": {a.key: [_json_value(v) for v in a.values] for a in result.axes},
        "controller": result.controller,
        "columns": result.columns,
        "rows": [{c: _json_value(v) for c, v in written_row(r).items()} for r in result.rows],
        "counts": counts(result),
        "executor": result.executor,
        "wall_time_s": round(result.wall_s, 3),
        "base_config": base.model_dump(mode="json"),
    }
    write_json_atomic(path, doc)
    return doc


def counts(result: SweepResult) -> dict:
    rows = result.rows
    return {"points": result.points,
            "runs": len(rows), "executed": result.executed,
            "completed": sum(1 for r in rows if r["completed"]),
            "faulted": sum(1 for r in rows if r["fault"] and not str(r["fault"]).startswith(("infeasible:", "error:"))),
            "infeasible": sum(1 for r in rows if str(r["fault"]).startswith("infeasible:")),
            "errors": sum(1 for r in rows if str(r["fault"]).startswith("error:"))}


# -- plots -------------------------------------------------------------------------------------------
def _numeric(values: tuple) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def plot_name(key: str) -> str:
    return f"sweep_{key.replace('.', '_')}.png"


def write_plots(out: Path, result: SweepResult) -> list[str]:
    """Per swept key: energy (and, for `both`, the saving) against it, one line per combination of the
    other keys' values (and per method). Object-oriented matplotlib (Agg), no pyplot state."""
    names = []
    has_saving = result.controller == "both"
    for axis in result.axes:
        others = [a for a in result.axes if a.key != axis.key]
        xs = list(range(len(axis.values))) if not _numeric(axis.values) else list(axis.values)
        fig, axes = figure((7.5, 8 if has_saving else 4.5), 2 if has_saving else 1, 1, sharex=True, squeeze=False)
        ax_e = axes[0][0]
        ax_s = axes[1][0] if has_saving else None
        controllers = ("swing", "ptp") if has_saving else (result.controller,)
        faulted = False
        for combo in itertools.product(*(a.values for a in others)):
            fixed = dict(zip((a.key for a in others), combo, strict=True))
            label = ", ".join(f"{k}={value_text(v)}" for k, v in fixed.items())
            for ctl in controllers:
                rows = [_row_at(result.rows, axis.key, v, fixed, ctl) for v in axis.values]
                ys = [_num(r, "energy_total_J") if r and r["completed"] else math.nan for r in rows]
                line, = ax_e.plot(xs, ys, marker="o", linestyle="-" if ctl == "swing" else "--",
                                  label=f"{ctl}{' ' + label if label else ''}")
                bad = [(x, _num(r, "energy_total_J")) for x, r in zip(xs, rows, strict=True)
                       if r and not r["completed"] and r["energy_total_J"] is not None]
                if bad:  # a run that ended without completing: its energy is no point on the curve
                    ax_e.plot(*zip(*bad, strict=True), marker="x", linestyle="none", color=line.get_color())
                    faulted = True
            if ax_s is not None:
                ss = [_num(_row_at(result.rows, axis.key, v, fixed, "swing"), "savings_percent") for v in axis.values]
                ax_s.plot(xs, ss, marker="o", label=label or "saving")
        ax_e.set_ylabel("energy (headline) [J]")
        if faulted:
            ax_e.plot([], [], marker="x", linestyle="none", color="grey", label="did not complete")
        ax_e.grid(True, alpha=0.3)
        ax_e.legend(fontsize=7)
        last = ax_e
        if ax_s is not None:
            ax_s.set_ylabel("swing saving vs PTP [%]")
            ax_s.grid(True, alpha=0.3)
            if others:
                ax_s.legend(fontsize=7)
            last = ax_s
        last.set_xlabel(axis.key)
        if not _numeric(axis.values):
            last.set_xticks(xs, [value_text(v) for v in axis.values])
        ax_e.set_title(f"sweep over {axis.key}")
        name = plot_name(axis.key)
        save(fig, out / name, dpi=100)
        names.append(name)
    return names


def _row_at(rows: list[dict], key: str, value: Any, fixed: dict, controller: str) -> dict | None:
    for r in rows:
        if r["controller"] == controller and r[key] == value and all(r[k] == v for k, v in fixed.items()):
            return r
    return None


def _num(row: dict | None, column: str) -> float:
    v = None if row is None else row[column]
    return math.nan if v is None else float(v)


# -- report ----------------------------------------------------------------------------------------
MAX_REPORT_ROWS = 500


def _md(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e-3 or abs(value) >= 1e6 else f"{value:.2f}".rstrip("0").rstrip(".")
    return _csv_value(value).replace("|", "\\|")


def write_report(path: Path, result: SweepResult, args: dict, plots: list[str]) -> None:
    c = counts(result)
    lines = ["# Sweep", "",
             f"`cablecell sweep {' '.join(args.get('axes', []))} --controller {result.controller}`", "",
             f"{c['points']} point{'' if c['points'] == 1 else 's'}, {c['runs']} run{'' if c['runs'] == 1 else 's'}: "
             f"{c['completed']} completed, {c['faulted']} faulted, "
             f"{c['infeasible']} infeasible, {c['errors']} not run (executor errors). "
             f"Executor: {result.executor.get('kind')} ({_executor_text(result.executor)}), "
             f"{result.wall_s:.1f} s wall.", "",
             "Energies are the headline measure (motor terminal energy ∫V·I plus the brake coils) and the "
             "supply measure (drives' DC input plus coils), in J, rounded to 0.1 mJ in sweep.csv/sweep.json; "
             "`savings_percent` is the swing's saving against the PTP run at the swing's task time.", ""]
    done = [r for r in result.rows if r["energy_total_J"] is not None]
    for ctl in ("swing", "ptp"):
        vals = [r for r in done if r["controller"] == ctl and r["completed"]]
        if vals:
            lo = min(vals, key=lambda r: r["energy_total_J"])
            hi = max(vals, key=lambda r: r["energy_total_J"])
            where = ", ".join(f"{a.key}={value_text(lo[a.key])}" for a in result.axes)
            lines.append(f"- {ctl}: headline energy {lo['energy_total_J']:.2f} J ({where}) to "
                         f"{hi['energy_total_J']:.2f} J over the completed runs")
    lines.append("")
    cols = result.columns
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in result.rows[:MAX_REPORT_ROWS]:
        lines.append("| " + " | ".join(_md(written_row(r)[col]) for col in cols) + " |")
    if len(result.rows) > MAX_REPORT_ROWS:
        lines += ["", f"({len(result.rows) - MAX_REPORT_ROWS} more rows in sweep.csv)"]
    lines.append("")
    if plots:
        lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    path.write_text("\n".join(lines))


def _executor_text(ex: dict) -> str:
    if ex.get("kind") == "dask":
        return f"{ex.get('address')}, {ex.get('workers')} workers, {ex.get('threads')} threads"
    return f"{ex.get('jobs')} job{'s' if ex.get('jobs', 1) != 1 else ''}"


def write_outputs(out: Path, result: SweepResult, base: CellConfig, args: dict) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "sweep.csv", result)
    doc = write_json(out / "sweep.json", result, base, args)
    plots = write_plots(out, result)
    write_report(out / "report.md", result, args, plots)
    return doc
