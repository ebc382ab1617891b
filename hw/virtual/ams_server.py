"""A minimal AMS/ADS server for the virtual cell: answers exactly what pyads' client sends.

Why it exists: pyads' own `AdsTestServer` (kept for the ADS driver's unit tests, tests/test_hw_ads.py)
spends a thread per client, formats a log line per request whether or not logging is on, and
searches its variables linearly; a sum read/write round trip costs 0.25 ms median and over 0.6 ms
at p99 even in a process of its own, which leaves the 1 ms scan no room. This server is
single-threaded and non-blocking: the virtual cell's plant process registers it in the same
selector that paces the plant, so a request is answered between two plant steps (never during
one: each round trip sees one consistent PLC cycle, as TwinCAT's sum commands do) without any
lock or GIL hand-over.

Served (AMS/TCP on port 48898, little endian, as in Beckhoff's ADS specification):

| command | index group | what |
|---|---|---|
| 9 ReadWrite | 0xF009 SYM_INFOBYNAMEEX | symbol entry (pyads' get_symbol_info, done once per variable) |
| 9 ReadWrite | 0xF003 SYM_HNDBYNAME | handle of a symbol |
| 9 ReadWrite | 0xF080 SUMUP_READ | n × (group, offset, size) → n results + data |
| 9 ReadWrite | 0xF081 SUMUP_WRITE | n × (group, offset, size) + data → n results |
| 9 ReadWrite | 0xF082 SUMUP_READWRITE | n × (group, offset, rlen, wlen) + data → n × (result, length) + data |
| 2 Read / 3 Write | a variable's group/offset, 0xF005 SYM_VALBYHND | single variable |
| 3 Write | 0xF006 SYM_RELEASEHND | no-op |
| 1 ReadDeviceInfo, 4 ReadState | | fixed answers (RUN) |

Anything else is answered with ADS error 0x701 (service not supported), an unknown symbol with
0x710 (symbol not found), as TwinCAT does. Names are case-insensitive, as ADS symbol names are.
"""

from __future__ import annotations

import selectors
import socket
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType

ADS_TCP_PORT = 48898

CMD_READ_DEVICE_INFO, CMD_READ, CMD_WRITE, CMD_READ_STATE, CMD_READ_WRITE = 1, 2, 3, 4, 9
IGRP_SYM_HNDBYNAME, IGRP_SYM_VALBYHND, IGRP_SYM_RELEASEHND = 0xF003, 0xF005, 0xF006
IGRP_SYM_INFOBYNAMEEX, IGRP_SUMUP_READ, IGRP_SUMUP_WRITE, IGRP_SUMUP_READWRITE = 0xF009, 0xF080, 0xF081, 0xF082
IGRP_PLC_DATA = 0x4040  # TwinCAT 3's PLC data area, where GVL variables live
ERR_NONE, ERR_SRV_NOT_SUPP, ERR_INVALID_GRP, ERR_INVALID_OFFSET = 0, 0x701, 0x702, 0x703
ERR_INVALID_SIZE, ERR_SYMBOL_NOT_FOUND = 0x705, 0x710
ADSSTATE_RUN = 5

_AMS_TCP = struct.Struct("<HI")  # reserved, length of AMS header + data
_AMS_HDR = struct.Struct("<6sH6sHHHIII")  # target, port, source, port, command, flags, length, error, invoke
_U32 = struct.Struct("<I")
_U32X2 = struct.Struct("<II")
_RW_REQ = struct.Struct("<IIII")  # group, offset, read length, write length
_RW_REQ3 = struct.Struct("<III")  # group, offset, length
_SUB = struct.Struct("<III")  # one sum sub-request: group, offset, size
_SUB_RW = struct.Struct("<IIII")  # one sum read-write sub-request: group, offset, read length, write length
_SYM_ENTRY = struct.Struct("<IIIIIIHHH")
MAX_FRAME = 1 << 16  # pyads never sends more; a larger length means a broken stream


@dataclass(slots=True)
class AmsVariable:
    """One PLC variable: its location, ADS type and current value as raw little-endian bytes."""

    name: str
    index_group: int
    index_offset: int
    ads_type: int
    symbol_type: str
    value: bytes
    handle: int

    def symbol_entry(self) -> bytes:
        """SAdsSymbolEntry as TwinCAT sends it: header, then NUL-terminated name, type, comment."""
        name, typ = self.name.encode(), self.symbol_type.encode()
        strings = name + b"\0" + typ + b"\0" + b"\0"
        return _SYM_ENTRY.pack(_SYM_ENTRY.size + len(strings), self.index_group, self.index_offset,
                               len(self.value), self.ads_type, 0x8, len(name), len(typ), 0) + strings


class _Client:
    __slots__ = ("sock", "buf")

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.buf = bytearray()


class AmsServer:
    """Variables plus the AMS/TCP endpoint. Driven by a selector the caller owns (`attach`), or by
    `start_thread()` when nothing else needs the loop (unit tests)."""

    def __init__(self, host: str = "127.0.0.1", port: int = ADS_TCP_PORT):
        self.host, self.port = host, port
        self.lock = threading.Lock()  # the emulated PLC vs the server when they run in two threads
        self.requests = 0
        self._by_name: dict[str, AmsVariable] = {}
        self._by_index: dict[tuple[int, int], AmsVariable] = {}
        self._by_handle: dict[int, AmsVariable] = {}
        self._sum_read_cache: dict[bytes, tuple[list[AmsVariable], int]] = {}
        self._sum_write_cache: dict[bytes, list[AmsVariable]] = {}
        self._sum_rw_cache: dict[bytes, list[tuple[AmsVariable | None, int, int, int]]] = {}
        self._next_offset = 0
        self._listener: socket.socket | None = None
        self._sel: selectors.BaseSelector | None = None
        self._clients: dict[int, _Client] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # -- the variable store (same surface as AdsServer, so TwinCatEmulator serves either) --------
    def reset_variables(self) -> None:
        self._by_name.clear()
        self._by_index.clear()
        self._by_handle.clear()
        self._sum_read_cache.clear()
        self._sum_write_cache.clear()
        self._sum_rw_cache.clear()
        self._next_offset = 0

    def add_variable(self, name: str, value: bytes, ads_type: int, symbol_type: str) -> AmsVariable:
        # consecutive offsets in one data area, 8-byte aligned, like a GVL in TwinCAT's memory
        var = AmsVariable(name, IGRP_PLC_DATA, self._next_offset, ads_type, symbol_type, value,
                          handle=0x10000 + len(self._by_handle))
        self._next_offset += (len(value) + 7) // 8 * 8
        self._by_name[name.upper()] = var
        self._by_index[(var.index_group, var.index_offset)] = var
        self._by_handle[var.handle] = var
        return var

    # -- networking ------------------------------------------------------------------------------
    def bind(self) -> None:
        """Bind and listen (raises OSError when the ADS port is taken: one server per host)."""
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a restart must not wait for TIME_WAIT
        try:
            ls.bind((self.host, self.port))
            ls.listen(4)
        except OSError:
            ls.close()
            raise
        ls.setblocking(False)
        self._listener = ls

    def attach(self, sel: selectors.BaseSelector) -> None:
        """Serve from `sel`: each registered key's data is a zero-argument callable."""
        if self._listener is None:
            self.bind()
        assert self._listener is not None  # bind() made it
        self._sel = sel
        sel.register(self._listener, selectors.EVENT_READ, self._accept)

    def start_thread(self) -> None:
        """Serve from a thread of its own (when no plant loop owns a selector)."""
        self.attach(selectors.DefaultSelector())
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve_forever, name="ams-server", daemon=True)
        self._thread.start()

    def _serve_forever(self) -> None:
        sel = self._sel
        assert sel is not None  # attach() set it before this thread started
        while not self._stop.is_set():
            for key, _ in sel.select(0.05):
                with self.lock:
                    key.data()

    def _accept(self) -> None:
        # registered by attach(), which set both; called once per client connection, not per request
        assert self._listener is not None and self._sel is not None
        try:
            sock, _ = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # answers are small and latency-bound
        client = _Client(sock)
        self._clients[sock.fileno()] = client
        self._sel.register(sock, selectors.EVENT_READ, lambda c=client: self._on_readable(c))

    def _drop(self, client: _Client) -> None:
        fd = client.sock.fileno()
        if fd >= 0:
            assert self._sel is not None  # a client exists only once _accept() registered it in attach()'s selector
            try:
                self._sel.unregister(client.sock)
            except (KeyError, ValueError):
                pass
            self._clients.pop(fd, None)
        client.sock.close()

    def drop_clients(self) -> None:
        """Cut every client connection (the server keeps listening): models a pulled cable."""
        for client in list(self._clients.values()):
            self._drop(client)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.drop_clients()
        if self._listener is not None:
            if self._sel is not None:
                try:
                    self._sel.unregister(self._listener)
                except (KeyError, ValueError):
                    pass
            self._listener.close()
            self._listener = None

    def _on_readable(self, client: _Client) -> None:
        try:
            data = client.sock.recv(MAX_FRAME)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        buf = client.buf
        buf += data
        out = []
        while len(buf) >= 6:
            _, length = _AMS_TCP.unpack_from(buf, 0)
            if length > MAX_FRAME or length < _AMS_HDR.size:
                self._drop(client)  # not AMS: a real router drops the connection too
                return
            if len(buf) < 6 + length:
                break
            out.append(self._handle(bytes(buf[6:6 + length])))
            del buf[:6 + length]
        if out:
            try:
                client.sock.sendall(b"".join(out))
            except OSError:
                self._drop(client)

    # -- requests --------------------------------------------------------------------------------
    def _handle(self, frame: bytes) -> bytes:
        target, tport, source, sport, cmd, flags, _, _, invoke = _AMS_HDR.unpack_from(frame, 0)
        self.requests += 1
        payload = memoryview(frame)[_AMS_HDR.size:]
        handler: Callable[[AmsServer, memoryview], bytes] | None = self._handlers.get(cmd)
        body = handler(self, payload) if handler else _U32.pack(ERR_SRV_NOT_SUPP)
        hdr = _AMS_HDR.pack(source, sport, target, tport, cmd, flags | 0x0001, len(body), 0, invoke)
        return _AMS_TCP.pack(0, len(hdr) + len(body)) + hdr + body

    def _lookup(self, group: int, offset: int) -> AmsVariable | None:
        if group == IGRP_SYM_VALBYHND:
            return self._by_handle.get(offset)
        return self._by_index.get((group, offset))

    def _read_write(self, p: memoryview) -> bytes:
        group, offset, read_len, write_len = _RW_REQ.unpack_from(p, 0)
        wdata = bytes(p[16:16 + write_len])
        if group == IGRP_SUMUP_READ:
            return self._sum_read(offset, wdata)
        if group == IGRP_SUMUP_WRITE:
            return self._sum_write(offset, wdata)
        if group == IGRP_SUMUP_READWRITE:
            return self._sum_read_write(offset, wdata)
        if group in (IGRP_SYM_INFOBYNAMEEX, IGRP_SYM_HNDBYNAME):
            var = self._by_name.get(wdata.rstrip(b"\0").decode(errors="replace").upper())
            if var is None:
                return _U32X2.pack(ERR_SYMBOL_NOT_FOUND, 0)
            data = var.symbol_entry() if group == IGRP_SYM_INFOBYNAMEEX else _U32.pack(var.handle)
            if len(data) > read_len:
                return _U32X2.pack(ERR_INVALID_SIZE, 0)
            return _U32X2.pack(ERR_NONE, len(data)) + data
        return _U32X2.pack(ERR_SRV_NOT_SUPP, 0)

    def _sum_read(self, n: int, wdata: bytes) -> bytes:
        hit = self._sum_read_cache.get(wdata)
        if hit is None:
            results: list[int] = []
            chunks: list[bytes] = []
            found: list[AmsVariable] = []
            for k in range(n):
                group, offset, size = _SUB.unpack_from(wdata, 12 * k)
                var = self._lookup(group, offset)
                if var is not None and len(var.value) == size:
                    results.append(ERR_NONE)
                    chunks.append(var.value)
                    found.append(var)
                else:
                    results.append(ERR_INVALID_SIZE if var is not None else ERR_SYMBOL_NOT_FOUND)
                    chunks.append(bytes(size))  # TwinCAT keeps every slot's size
            if len(found) == n:
                # the same request arrives every scan: remember it parsed
                self._sum_read_cache[wdata] = (found, n)
            data = struct.pack(f"<{n}I", *results) + b"".join(chunks)
            return _U32X2.pack(ERR_NONE, len(data)) + data
        variables, _ = hit
        data = bytes(4 * n) + b"".join([v.value for v in variables])
        return _U32X2.pack(ERR_NONE, len(data)) + data

    def _sum_write(self, n: int, wdata: bytes) -> bytes:
        head = wdata[:12 * n]
        variables = self._sum_write_cache.get(head)
        pos = 12 * n
        if variables is None:
            results = []
            found: list[AmsVariable] = []
            for k in range(n):
                group, offset, size = _SUB.unpack_from(wdata, 12 * k)
                var = self._lookup(group, offset)
                if var is None or len(var.value) != size:
                    results.append(ERR_SYMBOL_NOT_FOUND if var is None else ERR_INVALID_SIZE)
                else:
                    var.value = wdata[pos:pos + size]
                    results.append(ERR_NONE)
                    found.append(var)
                pos += size
            if len(found) == n:
                self._sum_write_cache[head] = found
            data = struct.pack(f"<{n}I", *results)
            return _U32X2.pack(ERR_NONE, len(data)) + data
        for var in variables:
            size = len(var.value)
            var.value = wdata[pos:pos + size]
            pos += size
        return _U32X2.pack(ERR_NONE, 4 * n) + bytes(4 * n)

    def _sum_read_write(self, n: int, wdata: bytes) -> bytes:
        """Each sub-request in order: its write data stored, then its read length of the value
        answered (TwinCAT's order, so the writes ahead of a read are seen by it)."""
        head = wdata[:16 * n]
        plan = self._sum_rw_cache.get(head)
        if plan is None:
            plan = []
            for k in range(n):
                group, offset, rlen, wlen = _SUB_RW.unpack_from(wdata, 16 * k)
                var = self._lookup(group, offset)
                err = (ERR_SYMBOL_NOT_FOUND if var is None
                       else ERR_INVALID_SIZE if rlen not in (0, len(var.value)) or wlen not in (0, len(var.value))
                       else ERR_NONE)
                plan.append((var, rlen, wlen, err))
            if all(err == ERR_NONE for *_, err in plan):  # the same request arrives every scan
                self._sum_rw_cache[head] = plan
        pos = 16 * n
        pairs: list[int] = []
        chunks: list[bytes] = []
        for var, rlen, wlen, err in plan:
            if var is None or err:
                pairs += (err, 0)
            else:
                if wlen:
                    var.value = wdata[pos:pos + wlen]
                pairs += (ERR_NONE, rlen)
                if rlen:
                    chunks.append(var.value)
            pos += wlen
        data = struct.pack(f"<{2 * n}I", *pairs) + b"".join(chunks)
        return _U32X2.pack(ERR_NONE, len(data)) + data

    def _read(self, p: memoryview) -> bytes:
        group, offset, length = _RW_REQ3.unpack_from(p, 0)
        var = self._lookup(group, offset)
        if var is None:
            return _U32X2.pack(ERR_SYMBOL_NOT_FOUND if group == IGRP_SYM_VALBYHND else ERR_INVALID_OFFSET, 0)
        data = var.value[:length]
        return _U32X2.pack(ERR_NONE, len(data)) + data

    def _write(self, p: memoryview) -> bytes:
        group, offset, length = _RW_REQ3.unpack_from(p, 0)
        if group == IGRP_SYM_RELEASEHND:
            return _U32.pack(ERR_NONE)
        var = self._lookup(group, offset)
        if var is None:
            return _U32.pack(ERR_SYMBOL_NOT_FOUND if group == IGRP_SYM_VALBYHND else ERR_INVALID_OFFSET)
        if length != len(var.value):
            return _U32.pack(ERR_INVALID_SIZE)
        var.value = bytes(p[12:12 + length])
        return _U32.pack(ERR_NONE)

    def _device_info(self, p: memoryview) -> bytes:
        return _U32.pack(ERR_NONE) + bytes((3, 1)) + struct.pack("<H", 4024) + b"cablecell-plant".ljust(16, b"\0")

    def _read_state(self, p: memoryview) -> bytes:
        return _U32.pack(ERR_NONE) + struct.pack("<HH", ADSSTATE_RUN, 0)

    _handlers = MappingProxyType({  # read-only: the dispatch table is part of the protocol
        CMD_READ_WRITE: _read_write, CMD_READ: _read, CMD_WRITE: _write,
        CMD_READ_DEVICE_INFO: _device_info, CMD_READ_STATE: _read_state,
    })
