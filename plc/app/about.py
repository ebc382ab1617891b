"""What this installation is: the package version (for --version and every run's summary.json)."""

from __future__ import annotations


def package_version() -> str:
    """The installed distribution's version; "unknown" when run from a source tree never installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("cablecell")
    except PackageNotFoundError:
        return "unknown"
