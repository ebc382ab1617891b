"""The camera tracker's side of the UDP link, for the virtual cell: one datagram per plant frame."""

from __future__ import annotations

import socket

from hw.camera.udp import encode_frame


class CameraEmulator:
    """Sends frames to a receiver on loopback (the virtual cell calls `send` per new plant frame)."""

    def __init__(self, destination: tuple[str, int]):
        self.destination = destination
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent = 0
        self.enabled = True

    def send(self, frame: int, timestamp_s: float, x_m: float, y_m: float) -> None:
        if not self.enabled:
            return
        self.sock.sendto(encode_frame(frame, timestamp_s, x_m, y_m), self.destination)
        self.sent += 1

    def close(self) -> None:
        self.sock.close()
