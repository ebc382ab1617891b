"""`cablecell serve`: the cell runs continuously under PackML, commanded by the line PLC over Modbus.

The application: the line server, the target, the scan runtime and the line cell (plc/line/cell.py)
composed and run until stopped."""

from __future__ import annotations

import contextlib
import queue
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from plc.app.exits import EXIT_CONFIG, EXIT_FAILED, EXIT_OK
from plc.app.registry import make_program, make_target
from plc.app.run import reference_swing_time, scan_config_for
from plc.config.schema import CellConfig
from plc.core.images import SAFE_OUTPUT
from plc.core.target import Target, TargetError
from plc.line.cell import STATS_WINDOW, LineCell
from plc.line.modbus_server import LineServer, LineServerError
from plc.line.packml import State
from plc.line.persistence import LineTotals, ServeError
from plc.line.planning import CyclePlanner
from plc.record.energy import EnergyMeter
from plc.runtime.inject import InjectError, Injection, parse_injections
from plc.runtime.scan import ScanRuntime, ScanStats

STATE_FILE = "line_state.json"
DEFAULT_STATE_DIR = Path("runs") / "serve"
FOREVER_S = 1e9  # the runtime's cell-time limit when serving (≈ 30 years)


# -- progress output ----------------------------------------------------------------------------
class LinePrinter:
    """State-change lines on stdout from a thread of their own: a slow or full stdout pipe must
    never block the scan (the scan only puts a string on a queue)."""

    def __init__(self, stream: Any = None) -> None:
        self._stream = stream if stream is not None else sys.stdout
        self._q: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="serve-printer", daemon=True)
        self._thread.start()

    def __call__(self, line: str) -> None:
        self._q.put(line)

    def _run(self) -> None:
        while (line := self._q.get()) is not None:
            try:
                self._stream.write(line + "\n")
                self._stream.flush()
            except (OSError, ValueError):  # stdout closed: the cell keeps running regardless
                pass

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(2.0)


class _NullTrace:
    """serve keeps no per-scan trace: TraceWriter holds every row in memory, which a process that
    runs for days cannot afford. Duck-types the runtime's use of TraceWriter."""

    def record(self, *args: object) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def _bounded_stats() -> ScanStats:
    return ScanStats(exec_ns=deque(maxlen=STATS_WINDOW), lateness_ns=deque(maxlen=STATS_WINDOW))  # type: ignore[arg-type]


# -- the application --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ServeOptions:
    target: str = "fmu"
    host: str | None = None  # None: cfg.line
    port: int | None = None
    pace: float = 1.0
    state_dir: Path = DEFAULT_STATE_DIR
    max_cycles: int = 0  # 0: serve until stopped
    injections: tuple[Injection, ...] = ()
    can_log: Path | None = None


class ServeApp:
    """`start()` (target, Modbus server, cell), `run()` the paced scan until `stop()` or max_cycles,
    `close()` (safe outputs, server stopped, target closed). Tests run `run()` on a thread."""

    def __init__(self, cfg: CellConfig, opts: ServeOptions, log: Callable[[str], None] | None = None) -> None:
        if opts.target == "hw" and opts.pace != 1.0:
            raise ServeError("--pace must be 1 on the real cell (its time is the wall clock)")
        if not opts.pace > 0:
            raise ServeError(f"--pace {opts.pace}: must be > 0")
        self.cfg = cfg
        self.opts = opts
        self._printer: LinePrinter | None = None
        if log is None:
            self._printer = LinePrinter()
            log = self._printer
        self.log = log
        self.state_path = opts.state_dir / STATE_FILE
        self.totals = LineTotals.load(self.state_path)
        self._stop = threading.Event()
        self.ready = threading.Event()  # set once listening (tests wait on it)
        self.stopped = threading.Event()
        self.target: Target | None = None
        self.server: LineServer | None = None
        self.cell: LineCell | None = None
        self.runtime: ScanRuntime | None = None
        self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="serve-worker")
        self.error: BaseException | None = None

    @property
    def address(self) -> tuple[str, int]:
        assert self.server is not None
        return self.server.address

    def start(self) -> None:
        cfg, opts = self.cfg, self.opts
        self.target = make_target(cfg, opts.target, opts.can_log, opts.pace)
        self.target.start()
        self.server = LineServer(cfg, host=opts.host, port=opts.port)
        try:
            self.server.start()
        except LineServerError as exc:
            raise ServeError(str(exc)) from exc
        planner = CyclePlanner(cfg, self.worker, reference_swing_time)
        self.cell = LineCell(cfg, self.target, self.server, planner, self.worker,
                             self.state_path, self.totals, list(opts.injections), self.log, make_program)
        # The program slot holds the PackML cell; meter and trace are swapped per cycle / unused.
        self.runtime = ScanRuntime(self.target, self.cell, EnergyMeter(cfg), _NullTrace(),
                                   cfg.scan.period_s, pace=opts.pace, watchdog_overruns=cfg.scan.watchdog_overruns)
        self.runtime.stats = _bounded_stats()
        self.cell.runtime = self.runtime
        host, port = self.server.address
        self.log(f"listening on {host}:{port}")
        self.log(f"[serve] target {self.target.name}, pace {opts.pace:g}, state {self.state_path} "
                 f"(cycles_done {self.totals.cycles_done}), PackML {self.cell.state.name.title()}")
        self.ready.set()

    def run(self) -> None:
        """The paced scan until stop() or max_cycles completed cycles; then close()."""
        try:
            if self.runtime is None:
                self.start()
            runtime, cell = self.runtime, self.cell
            assert runtime is not None and cell is not None
            max_cycles = self.opts.max_cycles

            def until(_: object) -> bool:
                return self._stop.is_set() or (0 < max_cycles <= cell.cycles_this_run
                                               and cell.state is State.COMPLETE)

            while not until(None):
                runtime.run(until, max_time_s=FOREVER_S)
                if runtime.target_error is not None:
                    # Abort and keep serving the line; Reset (scenario reset) is the way back.
                    err, runtime.target_error = runtime.target_error, None
                    cell.abort_on_target_error(err)
                    cell.idle_scan()
                    self._stop.wait(self.cfg.scan.period_s / self.opts.pace)
        except BaseException as exc:
            self.error = exc
            raise
        finally:
            self.close()

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        if self.stopped.is_set():
            return
        try:
            if self.target is not None:
                with contextlib.suppress(TargetError):
                    self.target.write(SAFE_OUTPUT)  # drives off, coils off: the normally-on brakes hold
            if self.cell is not None:
                self.log(f"[serve] stopped in {self.cell.state.name.title()}, "
                         f"cycles_done {self.cell.totals.cycles_done}")
            if self.server is not None:
                self.server.stop()
            self.worker.shutdown(wait=True, cancel_futures=True)
            if self.target is not None:
                self.target.close()
        finally:
            if self._printer is not None:
                self._printer.close()
            self.stopped.set()

    # -- diagnostics (tests, benchmarks) ---------------------------------------------------------
    def scan_report(self) -> dict[str, Any]:
        rt, cell = self.runtime, self.cell
        assert rt is not None and cell is not None
        st = rt.stats
        ex = list(cell.exchange_ns)
        return {
            "scans": st.scans,
            "overruns": st.overruns,
            "watchdog_ignored": cell.watchdog_ignored,
            "exec_us_p50": st.percentile_us(list(st.exec_ns), 50),
            "exec_us_p99": st.percentile_us(list(st.exec_ns), 99),
            "lateness_us_p50": st.percentile_us(list(st.lateness_ns), 50),
            "lateness_us_p99": st.percentile_us(list(st.lateness_ns), 99),
            "exchange_us_p50": st.percentile_us(ex, 50),
            "exchange_us_p99": st.percentile_us(ex, 99),
        }


def parse_hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ServeError(f"--modbus {text!r}: expected HOST:PORT, e.g. 127.0.0.1:5020")
    try:
        number = int(port)
    except ValueError:
        raise ServeError(f"--modbus {text!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ServeError(f"--modbus {text!r}: port must be 0-65535 (0 picks a free one)")
    return host, number


def options_from_args(args: Any) -> ServeOptions:
    host, port = parse_hostport(args.modbus) if args.modbus else (None, None)
    try:
        injections = tuple(parse_injections(args.inject, args.target))
    except InjectError as exc:
        raise ServeError(str(exc)) from exc
    return ServeOptions(target=args.target, host=host, port=port, pace=args.pace,
                        state_dir=args.state_dir or DEFAULT_STATE_DIR, max_cycles=args.max_cycles,
                        injections=injections, can_log=args.can_log)


@contextlib.contextmanager
def _stop_on_signals(app: ServeApp) -> Iterator[None]:
    """SIGINT/SIGTERM → a clean stop at the end of the current scan (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        app.stop()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def serve(cfg: CellConfig, args: Any) -> int:
    """The `cablecell serve` verb."""
    try:
        opts = options_from_args(args)
        app = ServeApp(scan_config_for(cfg, opts.target, quiet=False), opts)
    except ServeError as exc:
        print(f"cablecell: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    with _stop_on_signals(app):
        try:
            app.start()
        except ServeError as exc:
            app.close()
            print(f"cablecell: {exc}", file=sys.stderr)
            return EXIT_FAILED
        except BaseException:
            app.close()
            raise
        app.run()
    return EXIT_OK
