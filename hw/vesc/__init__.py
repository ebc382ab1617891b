"""VESC motor controllers on CAN: codec (plain functions), driver, emulator."""
