"""The camera tracker's UDP stream: receiver (cell side) and emulator (sender)."""
