"""A python-can bus over a UDP socket pair on 127.0.0.1: CAN between two processes of one host.

python-can's `virtual` interface is process-local, and the virtual cell runs its device emulators in
a plant process of their own (hw/virtual_cell.py), so the cell's CAN segment is bridged: the
driver's side is a `LoopbackCanBus` in the scan's process (a real `can.BusABC`, so `VescDriver`,
filters and `CanutilsLogWriter` work unchanged), its peer is a `LoopbackCanBus` in the plant process
that `CanGateway` joins to a process-local `virtual` channel on which the two VESC emulators sit,
each on its own bus object as on a real segment.

One frame per datagram (`FRAME`, 17 bytes): arbitration id, flags (extended, remote, error), DLC,
8 data bytes. Both sockets are bound to 127.0.0.1 and `connect()`ed to each other, so the kernel
drops datagrams from anyone else. Loopback UDP does not lose or reorder datagrams in practice; the
VESC protocol tolerates a lost frame anyway (the next scan resends the setpoint, the next status
period resends the status). The scan side costs one sendto() per frame and one non-blocking recv()
per frame plus one per poll; no thread, no GIL hand-over.
"""

from __future__ import annotations

import select
import socket
import struct
import time

import can

FRAME = struct.Struct("!IBB8s")
_EXT, _RTR, _ERR = 0x1, 0x2, 0x4
LOOPBACK = "127.0.0.1"


def encode_frame(msg: can.Message) -> bytes:
    flags = (_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0) | \
        (_ERR if msg.is_error_frame else 0)
    return FRAME.pack(msg.arbitration_id, flags, msg.dlc, bytes(msg.data))


def decode_frame(data: bytes, channel: str | None, timestamp: float) -> can.Message:
    arb, flags, dlc, payload = FRAME.unpack(data)
    dlc = min(dlc, 8)
    return can.Message(timestamp=timestamp, arbitration_id=arb, is_extended_id=bool(flags & _EXT),
                       is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR), dlc=dlc,
                       data=payload[:dlc], channel=channel, is_rx=True, check=False)


class LoopbackCanBus(can.BusABC):
    """One end of the link. Bind first (`address` is then known), `connect_to(peer)` before sending."""

    def __init__(self, channel: str = "loopback", **kwargs):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()
        self.channel_info = f"UDP loopback {self.address[1]} ({channel})"
        self._channel = channel
        self._peer: tuple[str, int] | None = None
        super().__init__(channel=channel, **kwargs)

    def connect_to(self, peer: tuple[str, int]) -> None:
        if peer[0] != LOOPBACK:
            raise ValueError(f"the CAN loopback link stays on {LOOPBACK}, not {peer[0]}")
        self.sock.connect(peer)
        self._peer = peer

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._peer is None:
            raise can.CanOperationError("loopback CAN link not connected")
        try:
            self.sock.send(encode_frame(msg))
        except BlockingIOError as exc:
            raise can.CanOperationError("loopback CAN tx buffer full") from exc
        except OSError as exc:  # ECONNREFUSED: the peer process is gone, as a bus-off would show
            raise can.CanOperationError(f"loopback CAN send failed: {exc}") from exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            data = self.sock.recv(64)
        except BlockingIOError:
            if not timeout:
                return None, False
            if not select.select([self.sock], [], [], timeout)[0]:
                return None, False
            try:
                data = self.sock.recv(64)
            except BlockingIOError:
                return None, False
        except ConnectionRefusedError:
            return None, False  # ICMP from a peer that is not bound (yet / any more): no frame
        except OSError as exc:
            raise can.CanOperationError(f"loopback CAN receive failed: {exc}") from exc
        if len(data) != FRAME.size:
            return None, False
        return decode_frame(data, self._channel, time.time()), False

    def shutdown(self) -> None:
        super().shutdown()
        self.sock.close()


class CanGateway:
    """Joins a `LoopbackCanBus` to a process-local python-can bus: frames from the link are sent on
    the local bus (every emulator's bus object sees them), frames from the local bus go to the link.
    The plant process calls `from_link()` when the link socket is readable and `to_link()` after
    each plant step."""

    def __init__(self, link: LoopbackCanBus, local: can.BusABC):
        self.link, self.local = link, local
        self.forwarded_in = 0
        self.forwarded_out = 0
        self.dropped = 0  # the scan's process went away: nobody to deliver to

    def from_link(self) -> None:
        while (msg := self.link.recv(0.0)) is not None:
            self.local.send(msg)
            self.forwarded_in += 1

    def to_link(self) -> None:
        while (msg := self.local.recv(0.0)) is not None:
            try:
                self.link.send(msg)
                self.forwarded_out += 1
            except can.CanOperationError:
                self.dropped += 1
