"""A small seqlock'd block of doubles in shared memory: one writer process, any number of readers.

The virtual cell's plant process publishes its state (steps taken, late steps, plant time, an error
flag, the ground-truth row) here once per plant step; the scan's process reads it without a system
call, without pickling and without ever blocking the writer. The writer makes the sequence number
odd, writes, and makes it even again; a reader retries when it saw an odd number or the number
changed under it. Values are float64 (an integer below 2**53 survives exactly).

A fixed-size text slot carries the plant's error message (written before the flag is raised).
"""

from __future__ import annotations

import struct
from multiprocessing import shared_memory

_F64 = 8
TEXT_BYTES = 512


class SeqlockBlock:
    def __init__(self, n_values: int, name: str | None = None):
        """`name=None` creates the block (the owner unlinks it in `close`); a name attaches to it."""
        size = _F64 * (1 + n_values) + TEXT_BYTES
        self.n = n_values
        self.owner = name is None
        self.shm = shared_memory.SharedMemory(name=name, create=self.owner, size=size if self.owner else 0)
        buf = self.shm.buf
        assert buf is not None  # None only once the block is closed
        self._buf = buf  # the mapping's own view (shm.buf), released by shm.close()
        self._seq = buf[0:_F64].cast("Q")
        self._vals = buf[_F64:_F64 * (1 + n_values)].cast("d")
        self._text = buf[_F64 * (1 + n_values):_F64 * (1 + n_values) + TEXT_BYTES]
        self._pack = struct.Struct(f"{n_values}d")  # compiled once: write() runs every plant step
        # a new block is zero-filled by the kernel (ftruncate): sequence 0, all values 0.0

    @property
    def name(self) -> str:
        return self.shm.name

    def write(self, values) -> None:
        """Writer only. `values`: a sequence of exactly n floats."""
        if len(values) != self.n:
            raise ValueError(f"seqlock block holds {self.n} values, got {len(values)}")
        seq = self._seq
        s = seq[0] + 1
        seq[0] = s  # odd: a write is in progress
        self._pack.pack_into(self._buf, _F64, *values)
        seq[0] = s + 1

    def write_at(self, index: int, value: float) -> None:
        seq = self._seq
        s = seq[0] + 1
        seq[0] = s
        self._vals[index] = value
        seq[0] = s + 1

    def read(self, retries: int = 1000) -> tuple[float, ...]:
        seq, vals = self._seq, self._vals
        for _ in range(retries):
            s0 = seq[0]
            if s0 & 1:
                continue
            out = tuple(vals)
            if seq[0] == s0:
                return out
        raise TimeoutError("seqlock: the writer never finished a write")

    def read_at(self, index: int) -> float:
        return self._vals[index]  # one aligned float64: never torn on the platforms we run on

    def write_text(self, text: str) -> None:
        data = text.encode(errors="replace")[:TEXT_BYTES - 1]
        self._text[:len(data) + 1] = data + b"\0"

    def read_text(self) -> str:
        raw = bytes(self._text)
        return raw[:raw.index(0)].decode(errors="replace") if 0 in raw else raw.decode(errors="replace")

    def close(self) -> None:
        # memoryviews into the mapping must go before the mapping can be closed
        for view in (self._seq, self._vals, self._text):
            view.release()
        self.shm.close()
        if self.owner:
            self.shm.unlink()
