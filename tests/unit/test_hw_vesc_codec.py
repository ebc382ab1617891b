"""VESC CAN codec against frames worked out by hand from the firmware (comm_can.c, datatypes.h)."""

import math

import pytest

from hw.vesc import codec
from hw.vesc.codec import PacketId


def test_set_current_2_5A_to_id_11():
    # packet 1 << 8 | 11 = 0x10B; 2.5 A × 1000 = 2500 = 0x000009C4, big-endian
    assert codec.encode_set_current(11, 2.5) == (0x0000010B, bytes.fromhex("000009C4"))


def test_set_current_negative_is_twos_complement():
    # -2500 = 0xFFFFF63C
    assert codec.encode_set_current(11, -2.5) == (0x10B, bytes.fromhex("FFFFF63C"))


def test_set_current_brake_10A_to_id_5():
    # packet 2 << 8 | 5 = 0x205; 10000 = 0x2710
    assert codec.encode_set_current_brake(5, 10.0) == (0x205, bytes.fromhex("00002710"))


def test_set_rpm():
    # packet 3 << 8 | 12 = 0x30C; 15000 ERPM = 0x3A98; -1000 = 0xFFFFFC18
    assert codec.encode_set_rpm(12, 15000) == (0x30C, bytes.fromhex("00003A98"))
    assert codec.encode_set_rpm(12, -1000) == (0x30C, bytes.fromhex("FFFFFC18"))


def test_status_frames():
    # STATUS 9: 9 << 8 | 11 = 0x90B; 12345 ERPM = 0x3039, 12.3 A → 123 = 0x7B, duty 0.5 → 500 = 0x1F4
    assert codec.encode_status(11, 12345, 12.3, 0.5) == (0x90B, bytes.fromhex("00003039007B01F4"))
    # STATUS_4 16: 0x100B; 35.2 °C → 352 = 0x160, 40 °C → 0x190, -1.5 A → -15 = 0xFFF1, 180° × 50 = 0x2328
    assert codec.encode_status_4(11, 35.2, 40.0, -1.5, 180.0) == (0x100B, bytes.fromhex("01600190FFF12328"))
    # STATUS_5 27: 27 << 8 | 12 = 0x1B0C; tacho -42 = 0xFFFFFFD6, 24.1 V → 241 = 0xF1, reserved 0
    assert codec.encode_status_5(12, -42, 24.1) == (0x1B0C, bytes.fromhex("FFFFFFD600F10000"))


def test_decode_status_by_hand():
    st = codec.decode_status(0x90B, bytes.fromhex("FFFFCFC7FF85FE0C"))
    assert st == codec.Status(11, -12345.0, -12.3, -0.5)
    s4 = codec.decode_status(0x100B, bytes.fromhex("0160019000F0EC78"))
    assert s4.current_in_A == pytest.approx(24.0) and s4.pid_pos_deg == pytest.approx(-100.0)
    s5 = codec.decode_status(0x1B0C, bytes.fromhex("0000002A00F10000"))
    assert s5 == codec.Status5(12, 42, pytest.approx(24.1))


def test_decode_command_roundtrip_and_only_4_byte_set_current():
    arb, data = codec.encode_set_current(11, -3.25)
    assert codec.decode_command(arb, data) == codec.Command(PacketId.SET_CURRENT, 11, -3.25)
    arb, data = codec.encode_set_rpm(7, 4321)
    assert codec.decode_command(arb, data) == codec.Command(PacketId.SET_RPM, 7, 4321.0)
    with pytest.raises(codec.CodecError):
        codec.decode_command(0x10B, bytes.fromhex("000009C40064"))  # the 6-byte form
    with pytest.raises(codec.CodecError):
        codec.decode_command(0x90B, bytes(4))  # a status id is not a command


def test_id_split_and_range():
    assert codec.split_id(0x1B0C) == (27, 12)
    with pytest.raises(codec.CodecError):
        codec.arbitration_id(PacketId.SET_CURRENT, 256)


def test_erpm_and_tacho_scaling_7_pole_pairs():
    # 15,000 rpm mechanical × 7 pole pairs = 105,000 ERPM = 1570.8 rad/s at the shaft
    assert codec.erpm_from_rad_s(15000 * 2 * math.pi / 60, 7) == pytest.approx(105000)
    assert codec.rad_s_from_erpm(105000, 7) == pytest.approx(1570.796, rel=1e-6)
    # 6 tachometer counts per electrical revolution → 42 per mechanical revolution
    assert codec.rad_from_tacho(42, 7) == pytest.approx(2 * math.pi)
    assert codec.tacho_from_rad(-2 * math.pi, 7) == -42


def test_saturation_and_tacho_wrap():
    assert codec.encode_status(1, 0, 1e6, 0)[1][4:6] == bytes.fromhex("7FFF")  # clamped, not wrapped
    assert codec.encode_set_current(1, 1e9)[1] == bytes.fromhex("7FFFFFFF")
    assert codec.encode_status_5(1, 2**31, 0)[1][:4] == bytes.fromhex("80000000")  # int32 counter wraps
    with pytest.raises(codec.CodecError):
        codec.encode_set_current(1, float("nan"))
