"""The virtual cell's config for tests on a shared machine.

A virtual-cell test is about the protocols and the task, not the watchdogs: both watchdogs get a
1 s sensitivity here and the drive/camera staleness monitors 0.25 s, so that a busy CI machine's
scheduling tail (scans late by hundreds of ms, 0.5 s runs of overruns, when every core is taken by
other work) does not end the cycle. The watchdogs and staleness monitors themselves are tested on
their own (tests/integration/test_runtime.py, test_faults.py's blocked-scan and stale cases,
test_hw_virtual's ADS trip).
"""

from __future__ import annotations

from plc.config.schema import CellConfig, load_config_from_tree

TOLERANT_S = 1.0  # the scan's and the ADS link's watchdogs
STALE_TOLERANT_S = 0.25  # drive telemetry and camera frames


def tolerant(cfg: CellConfig) -> CellConfig:
    """`cfg` at the virtual cell's scan period with watchdogs and staleness monitors that ride out a
    loaded machine."""
    period = cfg.cell.virtual.scan_period_s
    return load_config_from_tree(cfg, {"scan": {"period_s": period, "watchdog_overruns": int(TOLERANT_S / period)},
                                       "cell": {"ads": {"watchdog_s": TOLERANT_S}},
                                       "limits": {"drive_stale_s": STALE_TOLERANT_S,
                                                  "camera_stale_s": STALE_TOLERANT_S}})
