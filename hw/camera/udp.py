"""Camera tracker datagrams over UDP.

Format (one datagram per frame, 28 bytes, network byte order, struct "!Iddd"):

| offset | type | field |
|---|---|---|
| 0 | uint32 | frame number, +1 per frame, wraps at 2³² |
| 4 | float64 | capture timestamp [s] on the camera's clock (its own epoch; not compared with ours) |
| 12 | float64 | box centre x [m], cell frame (x right, origin on the ground under the top pulley) |
| 20 | float64 | box centre y [m], y up |

The receiver never blocks: each scan it drains the socket and keeps the newest frame. Frame age is
measured on the receiver's monotonic clock from the arrival of the newest frame, because the
camera's clock is not synchronised with the cell PC's.
"""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Callable
from typing import NamedTuple

FORMAT = struct.Struct("!Iddd")
DATAGRAM_BYTES = FORMAT.size  # 28


def encode_frame(frame: int, timestamp_s: float, x_m: float, y_m: float) -> bytes:
    return FORMAT.pack(frame & 0xFFFFFFFF, timestamp_s, x_m, y_m)


def decode_frame(data: bytes) -> tuple[int, float, float, float]:
    if len(data) != DATAGRAM_BYTES:
        raise ValueError(f"camera datagram must be {DATAGRAM_BYTES} bytes, got {len(data)}")
    return FORMAT.unpack(data)


def _newer(a: int, b: int) -> bool:
    """Frame a is newer than b in uint32 serial-number arithmetic (survives the wrap)."""
    return 0 < ((a - b) & 0xFFFFFFFF) < 0x80000000


# records built per scan or per frame are NamedTuples, as plc/image.py's: ≈ 3× cheaper than frozen dataclasses
class CameraSample(NamedTuple):
    frame: int
    timestamp_s: float
    x_m: float
    y_m: float
    age_s: float  # since the newest frame arrived (inf before the first)


class CameraReceiver:
    def __init__(self, host: str, port: int, clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()  # port 0 → the one the OS chose
        self.frames = 0  # new frames accepted
        self.rejected = 0  # malformed, duplicate or out-of-order datagrams
        self._frame: int | None = None
        self._ts, self._x, self._y = 0.0, float("nan"), float("nan")
        self._t_rx = float("-inf")

    def poll(self) -> CameraSample:
        while True:
            try:
                data = self.sock.recv(64)
            except BlockingIOError:
                break
            try:
                frame, ts, x, y = decode_frame(data)
            except ValueError:
                self.rejected += 1
                continue
            if self._frame is not None and not _newer(frame, self._frame):
                self.rejected += 1  # UDP may reorder or duplicate; never step back in time
                continue
            self._frame, self._ts, self._x, self._y = frame, ts, x, y
            self._t_rx = self._clock()
            self.frames += 1
        return self.latest()

    def latest(self) -> CameraSample:
        return CameraSample(-1 if self._frame is None else self._frame, self._ts, self._x, self._y,
                            self._clock() - self._t_rx)

    def close(self) -> None:
        self.sock.close()
