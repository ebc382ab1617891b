"""Drivers for the real cell's devices and the emulators that stand in for them in the virtual cell."""
