"""The virtual-cell rig: device emulators (VESC, TwinCAT ADS, camera) backed by the plant FMU in a
process of its own. The real-cell target never imports it."""
