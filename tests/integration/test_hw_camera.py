"""Camera UDP datagrams: format, loopback round trip, frame age, reordering."""


import pytest
from waiting import wait_until

from hw.camera.udp import DATAGRAM_BYTES, CameraReceiver, decode_frame, encode_frame
from hw.virtual.camera_emulator import CameraEmulator


@pytest.fixture
def pair():
    rx = CameraReceiver("127.0.0.1", 0)
    tx = CameraEmulator(rx.address)
    yield rx, tx
    rx.close()
    tx.close()


def test_format_by_hand():
    # "!Iddd": uint32 1, float64 0.5 = 3FE0..., 0.25 = 3FD0..., -1.0 = BFF0...
    data = encode_frame(1, 0.5, 0.25, -1.0)
    assert DATAGRAM_BYTES == 28
    assert data == bytes.fromhex("00000001" "3FE0000000000000" "3FD0000000000000" "BFF0000000000000")
    assert decode_frame(data) == (1, 0.5, 0.25, -1.0)


def test_round_trip_and_frame_age(pair):
    rx, tx = pair
    assert rx.poll().frame == -1 and rx.poll().age_s == float("inf")
    for k in range(1, 4):
        tx.send(k, k / 150, 0.1 * k, 0.5)
    assert wait_until(lambda: rx.poll().frame == 3)
    s = rx.latest()
    assert (s.x_m, s.y_m, s.timestamp_s) == pytest.approx((0.3, 0.5, 3 / 150))
    assert 0.0 <= s.age_s < float("inf")  # measured from the newest frame's arrival
    assert rx.frames == 3
    assert wait_until(lambda: rx.poll().age_s > 0.05)  # no new frame: the age grows


def test_reordered_duplicate_and_malformed_are_rejected(pair):
    rx, tx = pair
    tx.send(10, 0.0, 1.0, 1.0)
    assert wait_until(lambda: rx.poll().frame == 10)
    tx.send(9, 0.0, 2.0, 2.0)  # late
    tx.send(10, 0.0, 3.0, 3.0)  # duplicate
    tx.sock.sendto(b"short", rx.address)
    assert wait_until(lambda: (rx.poll(), rx.rejected)[1] == 3)
    assert rx.latest().x_m == 1.0


def test_frame_number_wraps(pair):
    rx, tx = pair
    tx.send(0xFFFFFFFF, 0.0, 1.0, 1.0)
    tx.send(0, 0.0, 2.0, 2.0)  # newer in serial-number arithmetic
    assert wait_until(lambda: rx.poll().frame == 0)
    assert rx.frames == 2
