"""Packaging detail pyproject.toml cannot say: the top-level config/ (the documented source of truth for
the defaults) ships inside the package as plc/config/defaults/, where plc.config finds it in an
installed copy; fmu/src (the plant's C sources, compiled on first use) is package data too. Everything
else is in pyproject.toml."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["plc*", "fmu*", "hw*"]), "fmu.src", "plc.config.defaults"],
    package_dir={"plc.config.defaults": "config"},
)
