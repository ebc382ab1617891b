"""The virtual cell's config for tests on a shared machine.

A virtual-cell test is about the protocols and the task, not the watchdogs: both watchdogs get a
0.5 s sensitivity here so that a busy CI machine's scheduling tail (scans late by hundreds of ms when
every core is taken) does not end the cycle. The watchdogs themselves are tested on their own
(tests/integration/test_runtime.py, test_faults.py's blocked-scan cases, test_hw_virtual's ADS trip).
"""

from __future__ import annotations

from plc.config.schema import CellConfig, load_config_from_tree

TOLERANT_S = 0.5


def tolerant(cfg: CellConfig) -> CellConfig:
    """`cfg` at the virtual cell's scan period with watchdogs that ride out a loaded machine."""
    period = cfg.cell.virtual.scan_period_s
    return load_config_from_tree(cfg, {"scan": {"period_s": period, "watchdog_overruns": int(TOLERANT_S / period)},
                                       "cell": {"ads": {"watchdog_s": TOLERANT_S}}})
