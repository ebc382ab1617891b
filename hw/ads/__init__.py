"""The top axis and the brake coils through TwinCAT ADS (pyads): driver and TwinCAT-side emulator."""
