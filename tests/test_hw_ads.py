"""ADS driver ↔ pyads test server, and CellTarget against the virtual cell (which needs that server).

pyads' AdsTestServer binds TCP 48898 and pyads on Linux always connects there, so there is one
server for all tests here; it is module-scoped so that tests elsewhere that start their own virtual
cell (which brings its own server) find the port free again.
"""

import time

import pytest

from hw.ads.driver import AdsLost, TwinCatAds
from hw.ads.emulator import AdsServer, TwinCatEmulator
from hw.cell_target import CellTarget
from plc.config import load_config
from plc.faults import FaultCode
from plc.image import DriveMode, MotorCommand, OutputImage


def wait_until(cond, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.0005)
    return False


@pytest.fixture(scope="module")
def ads_server():
    srv = AdsServer()
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture
def twincat(ads_server, cfg):
    link = cfg.cell.ads.model_copy(update={"ams_net_id": "127.0.0.1.1.1", "ip_address": "127.0.0.1"})
    plc = TwinCatEmulator(ads_server, link.variables, watchdog_s=0.05)
    plc.install()
    drv = TwinCatAds(link)
    drv.open()
    yield drv, plc, ads_server
    drv.close()


def test_sum_write_then_sum_read_one_round_trip_each(twincat):
    drv, plc, srv = twincat
    n0 = srv.handler.requests
    drv.write(MotorCommand(DriveMode.VELOCITY, speed_set_rad_s=12.5), (True, False, True))
    assert srv.handler.requests == n0 + 1
    top, coils = plc.commands(1.0)
    assert top == MotorCommand(DriveMode.VELOCITY, speed_set_rad_s=12.5) and coils == (True, False, True)
    plc.publish(1.25, -3.5, 0.75, 48.0, (False, True, False))
    fb = drv.read()
    assert srv.handler.requests == n0 + 2
    assert (fb.angle_rad, fb.speed_rad_s, fb.current_A, fb.voltage_V) == (1.25, -3.5, 0.75, 48.0)
    assert fb.power_W == pytest.approx(36.0)
    assert fb.brake_engaged == (False, True, False) and not fb.drive_error and not fb.watchdog_tripped


def test_current_mode_sends_only_the_current_setpoint(twincat):
    drv, plc, _ = twincat
    drv.write(MotorCommand(DriveMode.CURRENT, current_set_A=-1.5, speed_set_rad_s=99.0), (True, True, True))
    top, _ = plc.commands(0.0)
    assert top == MotorCommand(DriveMode.CURRENT, current_set_A=-1.5)


def test_plc_watchdog_disables_drive_and_coils(twincat):
    drv, plc, _ = twincat
    drv.write(MotorCommand(DriveMode.CURRENT, current_set_A=1.0), (True, True, True))
    assert plc.commands(10.0)[0].mode == DriveMode.CURRENT
    assert plc.commands(10.049)[0].mode == DriveMode.CURRENT  # within the watchdog time: still alive
    top, coils = plc.commands(10.051)  # no new heartbeat for > 50 ms
    assert top.mode == DriveMode.DISABLED and coils == (False, False, False) and plc.tripped
    plc.publish(0.0, 0.0, 0.0, 0.0, (True, True, True))
    assert drv.read().watchdog_tripped
    drv.write(MotorCommand(DriveMode.CURRENT, current_set_A=1.0), (True, True, True))
    assert plc.commands(10.06)[0].mode == DriveMode.DISABLED  # latched: heartbeat alone does not re-arm
    drv.write(MotorCommand(), (False, False, False))
    plc.commands(10.07)
    assert not plc.tripped
    drv.write(MotorCommand(DriveMode.CURRENT, current_set_A=1.0), (True, True, True))
    assert plc.commands(10.08)[0].mode == DriveMode.CURRENT


def test_no_heartbeat_yet_means_outputs_off(ads_server, cfg):
    plc = TwinCatEmulator(ads_server, cfg.cell.ads.variables, 0.05)
    plc.install()
    assert plc.commands(0.0) == (MotorCommand(), (False, False, False)) and not plc.tripped


def test_connection_loss_is_detected_and_latched(twincat):
    drv, _, srv = twincat
    drv.read()
    srv.drop_clients()
    t0 = time.monotonic()
    with pytest.raises(AdsLost):
        drv.read()
    assert time.monotonic() - t0 < 1.0  # bounded by the configured ADS timeout, not pyads' 5 s default
    assert drv.lost
    with pytest.raises(AdsLost):
        drv.write(MotorCommand(), (False, False, False))


# -- CellTarget against the virtual cell -------------------------------------------------------

TOP_UP = MotorCommand(DriveMode.VELOCITY, speed_set_rad_s=150.0, brake_coil=True)  # ≈ 0.09 m/s cable
SIDE_TAUT = MotorCommand(DriveMode.CURRENT, current_set_A=0.5, brake_coil=True)


def scan_for(target, out, duration_s, until=None, period_s=0.001):
    """A paced scan loop (absolute deadlines) for `duration_s` or until `until(img)`."""
    t_end = time.monotonic() + duration_s
    nxt = time.monotonic()
    img = None
    while time.monotonic() < t_end:
        img = target.read()
        if until is not None and until(img):
            return img
        target.write(out)
        target.advance(period_s)
        nxt += period_s
        remaining = nxt - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
    return img


@pytest.fixture
def cell(ads_server, cfg, tmp_path):
    target = CellTarget.virtual(cfg, ads_server=ads_server, can_log=tmp_path / "cell.log", profile=True)
    target.start()
    yield target
    target.close()


def test_closed_loop_top_velocity_lifts_the_box(cell, tmp_path):
    y0 = cell.truth()["truth.y"]
    img0 = cell.read()
    assert img0.io_fault == 0 and img0.top.brake_engaged
    img = scan_for(cell, OutputImage(top=TOP_UP, left=SIDE_TAUT, right=SIDE_TAUT), 0.5)
    assert img.io_fault == 0
    assert cell.truth()["truth.y"] - y0 > 0.01  # the box rose (ground truth of the plant)
    assert img.top.speed_rad_s > 50.0 and not img.top.brake_engaged
    assert img.camera_y_m > img0.camera_y_m
    io = cell.io_counters()
    assert io["can_tx"] >= 2 * 400 and io["can_rx"] > 100 and io["ads_round_trips"] > 800
    assert 40 <= io["camera_frames"] <= 120  # 150 Hz for 0.5 s
    cell.close()
    log = (tmp_path / "cell.log").read_text().splitlines()
    assert sum(line.endswith(" T") for line in log) == io["can_tx"] + 2  # + SET_CURRENT 0 ×2 on close
    assert any(line.endswith(" R") for line in log)


def test_vesc_status_loss_is_drive_stale_and_safe(cell, cfg):
    scan_for(cell, OutputImage(top=TOP_UP, left=SIDE_TAUT, right=SIDE_TAUT), 0.1)
    virtual = cell.virtual
    assert cell.inject("vesc_status_loss", "left", True)
    t0 = time.monotonic()
    img = scan_for(cell, OutputImage(top=TOP_UP, left=SIDE_TAUT, right=SIDE_TAUT), 1.0,
                   until=lambda i: i.io_fault != 0)
    detected_after = time.monotonic() - t0
    assert img.io_fault == FaultCode.DRIVE_STALE and img.left.fault
    assert detected_after < cfg.cell.vesc.status_timeout_s + 0.1  # never assert on the VM's tail
    # the target now writes the safe outputs whatever it is asked: drives off, coils off, brakes hold
    img = scan_for(cell, OutputImage(top=TOP_UP, left=SIDE_TAUT, right=SIDE_TAUT), 1.0,
                   until=lambda i: i.top.brake_engaged and i.left.brake_engaged and i.right.brake_engaged)
    assert img.top.brake_engaged and img.left.brake_engaged and img.right.brake_engaged
    assert virtual.vescs["right"].poll_commands(virtual.steps * virtual.period_s).mode == DriveMode.DISABLED


def test_ads_loss_is_ads_lost_and_the_plc_watchdog_trips(cell):
    scan_for(cell, OutputImage(top=TOP_UP, left=SIDE_TAUT, right=SIDE_TAUT), 0.1)
    virtual = cell.virtual
    assert cell.inject("ads_loss", None, True)
    img = scan_for(cell, OutputImage(top=TOP_UP, left=SIDE_TAUT, right=SIDE_TAUT), 1.0,
                   until=lambda i: i.io_fault != 0)
    assert img.io_fault == FaultCode.ADS_LOST
    assert wait_until(lambda: virtual.plc.tripped, 1.0)  # no heartbeat → drive off, coils off
    scan_for(cell, OutputImage(top=TOP_UP, left=SIDE_TAUT, right=SIDE_TAUT), 0.05)
    t = virtual.steps * virtual.period_s
    assert virtual.vescs["left"].poll_commands(t).mode == DriveMode.DISABLED  # SET_CURRENT 0 from the scan


def test_close_leaves_the_cell_safe(cell):
    scan_for(cell, OutputImage(top=TOP_UP, left=SIDE_TAUT, right=SIDE_TAUT), 0.1)
    virtual = cell.virtual
    cell.close()
    for emu in virtual.vescs.values():
        assert emu._last_cmd is not None and emu._last_cmd.value == 0.0  # SET_CURRENT 0 was the last word
    names = virtual.plc.names
    for var in (names.enable, names.coil_top, names.coil_left, names.coil_right):
        assert not virtual.plc._get(var)  # drive disabled, coils off: the normally-on brakes hold
