"""What the line cell keeps across restarts of serve: its counters and totals."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from plc.record.files import write_json_atomic


class ServeError(RuntimeError):
    """serve cannot start (bad state file, address in use); the message is one line for the user."""


# -- persisted line totals ----------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class LineTotals:
    """What survives a restart of serve (written atomically after each completed cycle)."""

    cycles_done: int = 0
    last_cycle_energy_J: float = 0.0
    total_energy_J: float = 0.0  # sum of the completed cycles' energies
    last_box_x_m: float = 0.0
    last_box_y_m: float = 0.0

    @classmethod
    def load(cls, path: Path) -> LineTotals:
        """Missing file → zeros (a new cell). An unreadable file is refused rather than silently
        reset: the counter is the line's production record."""
        if not path.exists():
            return cls()
        try:
            data = json.loads(path.read_text())
            return cls(
                cycles_done=int(data["cycles_done"]),
                last_cycle_energy_J=float(data["last_cycle_energy_J"]),
                total_energy_J=float(data["total_energy_J"]),
                last_box_x_m=float(data.get("last_box_x_m", 0.0)),
                last_box_y_m=float(data.get("last_box_y_m", 0.0)),
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ServeError(f"cannot read the line state {path}: {exc} (move it away to start from zero)") from exc

    def save(self, path: Path, extra: dict[str, Any]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, {**asdict(self), **extra})


