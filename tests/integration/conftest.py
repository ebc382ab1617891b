"""Shared fixtures: the plant FMU is built once per session (on demand when sources changed)."""

from __future__ import annotations

import pytest

from plc.app.plant import default_fmu


@pytest.fixture(scope="session", autouse=True)
def built_fmu():
    return default_fmu()
