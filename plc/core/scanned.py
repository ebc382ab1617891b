"""What the runtime scans: a task program, or the line cell that wraps one. Explicit, not duck-typed."""

from __future__ import annotations

from abc import ABC, abstractmethod
from enum import IntEnum

from plc.core.faults import FaultCode, FaultRecord
from plc.core.images import InputImage, OutputImage


class Scanned(ABC):
    """One scan maps an input image to an output image; faults end in the safe output image."""

    fault: FaultRecord | None = None
    last_monitor: int = 0  # the last task monitor that fired (0: none yet)

    @property
    @abstractmethod
    def state(self) -> IntEnum:
        """The present state (task state of a program, PackML state of the line cell)."""

    @property
    @abstractmethod
    def finished(self) -> bool:
        """Nothing more to do: the runtime may stop scanning."""

    @abstractmethod
    def scan(self, img: InputImage) -> OutputImage:
        """One scan: decide on this image, return the outputs to write."""

    @abstractmethod
    def request_fault(self, code: FaultCode) -> None:
        """An outside party (runtime watchdog, line abort, I/O) demands the safe state."""

    def target_failed(self, code: FaultCode, t_s: float) -> None:
        """The target is gone (no further scan will see it): record the fault now."""
        self.request_fault(code)
        if self.fault is None:
            self.fault = FaultRecord(code, t_s, self.state, 0.0)
