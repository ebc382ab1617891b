"""The cell's OPC UA server for the line (DESIGN §4.4), shaped after OPC 30050 (OPC UA for PackML).

asyncua 2.1 runs on its own daemon thread with its own asyncio loop, as `modbus_server.LineServer`
runs pymodbus. The address space is built in code (no nodeset file): an object `Cell` under
`Objects`, every browse name and NodeId in the namespace given by `OpcUaConfig.namespace_uri`
(NodeIds are strings, `ns=<idx>;s=Cell.Status.StateCurrent`, so they are the same on every start):

    Cell
      BaseStateMachine            CurrentState (LocalizedText, PackML state name; property Number)
                                  Abort(), Clear()
        MachineState              Stop(), Reset()
          ExecuteState            Start(), Hold(), Unhold(), Reset() (OPC 30050's place for it)
      Status                      StateCurrent (Int32, PackTags state number), UnitModeCurrent (Int32),
                                  MachSpeed, CurMachSpeed (Float, cycles/min), EquipmentBlocked,
                                  EquipmentStarved (Boolean), BoxX, BoxY (Double, m)
      Admin                       CyclesDone (UInt32), LastCycleEnergy, LastCycleSupplyEnergy,
                                  EnergyTotal, EnergySupplyTotal (Double, J), StopReason (Int32),
                                  StopReasonText (String), ProdProcessedCount (PackMLCountDataType[1])

The server is decoupled from the cell by two callables, both called on the server's thread:
  - `status()` returns the latest snapshot (`LineStatus`, or a `CellStatus` lifted with defaults);
    pulled every `poll_period_s` and right after an accepted command; it must not block;
  - `submit(command, client)` hands a PackML command to the one command queue and says whether the
    cell accepted it: a bool, an awaitable of one, or a concurrent.futures.Future of one (so the
    owner can answer from the scan thread). Refused → the method returns `BadInvalidState` and the
    server changes nothing; no answer within `submit_timeout_s` → `BadTimeout`.
A session whose user is not in `command_users` gets `BadUserAccessDenied` and `submit` is not
called. Method results are per operation (`CallMethodResult.StatusCode`), never service faults.

Security: `SecurityPolicy None` is offered only when the endpoint's host is a loopback address;
any other bind offers Basic256Sha256 with SignAndEncrypt only, with the configured certificate or
one generated on first start into `STATE_DIR/opcua/` (`ensure_certificate`). User names and
passwords are optional (`users`); anonymous sessions are allowed unless `allow_anonymous` is off.
Client application certificates are accepted without a trust list (see OpcUaConfig).

Session liveness: the session whose Start (or Unhold) was accepted is the cycle's session
(`cycle_session`). It is released when a status read that began after the accept shows a state
past the cycle (Completing, Complete, Stopping, Stopped, Aborting, Aborted, Clearing) or by
`release_cycle_session()`: a short cycle may pass through all its states between two polls, and a
read taken just before the accept still shows Idle, so neither "left the cycle states" nor Idle
can end it. If it closes first — CloseSession, the
connection dropped, or idle past `session_timeout_s` (the largest session timeout a client may
negotiate) — `on_cycle_session_lost(info)` is called once on the server thread, so the owner can
hold the cell (fault 12, as a stale Modbus heartbeat does). asyncua keeps a session that has
subscriptions alive after its connection drops (OPC UA Part 4 §6.7: the client may reconnect); it
then closes it after `session_timeout_s` without activity.

asyncua does not hand the calling session to a method callback, so this module gives asyncua its
own `InternalServer` (a constructor argument of `asyncua.Server`) whose sessions put themselves
into a context variable for the duration of a Call service; asyncua awaits async method callbacks
in the same task, so the callback reads it. The same sessions report their activation and close.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import hmac
import inspect
import ipaddress
import logging
import os
import socket
import tempfile
import threading
from collections.abc import Awaitable, Callable, Mapping
from concurrent.futures import Future as ConcurrentFuture
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from asyncua import Server, ua
from asyncua.common.manage_nodes import create_encoding
from asyncua.common.structures104 import new_struct_field
from asyncua.common.utils import ServiceError
from asyncua.crypto import cert_gen
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.internal_server import InternalServer
from asyncua.server.internal_session import InternalSession, SessionState
from asyncua.server.user_managers import UserManager
from cryptography import x509
from cryptography.hazmat.primitives.serialization import Encoding
from cryptography.x509.oid import ExtendedKeyUsageOID

from plc.line.packml import Command, State
from plc.line.registers import CellStatus
from plc.line.status import CYCLE_END_STATES, LineStatus, as_line_status
from plc.line.threaded import ThreadedServer

log = logging.getLogger(__name__)

ANONYMOUS = "anonymous"  # the user name of an anonymous session (for command_users)
CERT_DIR = "opcua"  # under the state directory
CERT_FILE = "server_cert.der"
KEY_FILE = "server_key.pem"
CERT_DAYS = 3650
INT32_MAX = 0x7FFF_FFFF
UINT32_MASK = 0xFFFF_FFFF

_START_TIMEOUT_S = 60.0  # asyncua loads the standard address space first (seconds on a loaded VM)
_STOP_TIMEOUT_S = 30.0

SubmitResult = bool | Awaitable[bool] | ConcurrentFuture
Submit = Callable[[Command, str], SubmitResult]
StatusSource = Callable[[], LineStatus | CellStatus]


class OpcUaServerError(RuntimeError):
    pass


@dataclass(frozen=True)
class OpcUaConfig:
    """What the OPC UA server needs from line.yaml and the command line."""

    endpoint: str = "opc.tcp://127.0.0.1:4840"  # port 0 picks a free port (`address` tells which)
    namespace_uri: str = "urn:cablecell:line"
    state_dir: Path | None = None  # a generated certificate is kept in STATE_DIR/opcua/
    certificate: Path | None = None  # DER or PEM; with private_key, used instead of a generated one
    private_key: Path | None = None
    users: Mapping[str, str] = field(default_factory=dict)  # user name → password (optional)
    allow_anonymous: bool = True
    command_users: frozenset[str] | None = None  # None: every session may command; "anonymous" names those
    session_timeout_s: float = 10.0  # the longest session timeout a client may negotiate
    poll_period_s: float = 0.05
    submit_timeout_s: float = 5.0
    server_name: str = "cablecell"
    application_uri: str | None = None  # default urn:<hostname>:cablecell
    # by the client's address (line.allowed_clients / line.command_clients): None lets everyone
    allowed_client: Callable[[str], bool] | None = None  # may open a session
    command_client: Callable[[str], bool] | None = None  # may call the command methods

    def __post_init__(self) -> None:
        url = urlparse(self.endpoint)
        if url.scheme != "opc.tcp" or not url.hostname:
            raise OpcUaServerError(f"OPC UA endpoint {self.endpoint!r}: expected opc.tcp://HOST:PORT")
        if url.port is None:
            raise OpcUaServerError(f"OPC UA endpoint {self.endpoint!r}: no port")
        if (self.certificate is None) != (self.private_key is None):
            raise OpcUaServerError("OPC UA: give both certificate and private_key, or neither")
        if not self.session_timeout_s > 0 or not self.poll_period_s > 0 or not self.submit_timeout_s > 0:
            raise OpcUaServerError("OPC UA: session_timeout_s, poll_period_s and submit_timeout_s must be > 0")

    @property
    def host(self) -> str:
        host = urlparse(self.endpoint).hostname
        assert host is not None
        return host

    @property
    def port(self) -> int:
        port = urlparse(self.endpoint).port
        assert port is not None
        return port

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)


def is_loopback(host: str) -> bool:
    """True for localhost and the loopback ranges (127.0.0.0/8, ::1); a name is not resolved."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True, slots=True)
class SessionInfo:
    """A client session as the owner sees it."""

    session_id: str  # the session's NodeId, e.g. "i=12"
    name: str  # the SessionName the client gave
    user: str  # user name, ANONYMOUS for an anonymous session
    peer: str  # "host:port" of the client's connection

    @property
    def client(self) -> str:
        """The `client` string passed to submit(): protocol, user, peer and session."""
        return f"opcua:{self.user}@{self.peer}/{self.session_id}"


@dataclass(frozen=True, slots=True)
class OpcUaStats:
    sessions: int
    commands_accepted: int
    commands_refused: int
    commands_denied: int
    polls: int


# -- certificates ---------------------------------------------------------------------------------
def default_application_uri() -> str:
    return f"urn:{socket.gethostname()}:cablecell"


def ensure_certificate(directory: Path, application_uri: str, *, hosts: tuple[str, ...] = (),
                       common_name: str = "cablecell") -> tuple[Path, Path, bool]:
    """The server's certificate (DER) and private key (PEM) in `directory`, generated when either is
    missing: RSA 2048, self-signed, SubjectAltName URI = application URI plus DNS/IP entries for the
    host name and `hosts`, valid CERT_DAYS. Written atomically, the key readable by the owner only.
    Returns (cert, key, generated)."""
    cert_path, key_path = directory / CERT_FILE, directory / KEY_FILE
    if cert_path.is_file() and key_path.is_file():
        return cert_path, key_path, False
    directory.mkdir(parents=True, exist_ok=True)
    key = cert_gen.generate_private_key()
    names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(application_uri)]
    dns = {socket.gethostname(), "localhost"}
    ips: set[str] = set()
    for host in hosts:
        try:
            addr = ipaddress.ip_address(host.strip("[]"))
        except ValueError:
            dns.add(host)
            continue
        if not addr.is_unspecified:
            ips.add(str(addr))
    names += [x509.DNSName(d) for d in sorted(dns)]
    names += [x509.IPAddress(ipaddress.ip_address(i)) for i in sorted(ips)]
    cert = cert_gen.generate_self_signed_app_certificate(
        key, common_name, {"organizationName": "cablecell"}, names,
        extended=[ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH], days=CERT_DAYS,
    )
    _write_atomic(key_path, cert_gen.dump_private_key_as_pem(key), mode=0o600)
    _write_atomic(cert_path, cert.public_bytes(Encoding.DER), mode=0o644)
    log.info("generated OPC UA server certificate %s (application URI %s)", cert_path, application_uri)
    return cert_path, key_path, True


def _write_atomic(path: Path, data: bytes, mode: int) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# -- asyncua extension: sessions that say who calls and when they close ---------------------------
_CALLER: contextvars.ContextVar[_CellSession | None] = contextvars.ContextVar("cablecell_opcua_caller", default=None)


class _CellSession(InternalSession):
    client_name: str = ""

    async def create_session(self, params: ua.CreateSessionParameters,
                             sockname: tuple[str, int] | None = None) -> ua.CreateSessionResult:
        self.client_name = params.SessionName or ""
        if isinstance(self.iserver, _CellInternalServer) and not self.iserver.admits(self):
            raise ServiceError(ua.StatusCodes.BadUserAccessDenied)
        return await super().create_session(params, sockname)

    def activate_session(self, params: ua.ActivateSessionParameters,
                         peer_certificate: bytes | None) -> ua.ActivateSessionResult:
        first = self.state is not SessionState.Activated
        result = super().activate_session(params, peer_certificate)
        if first and isinstance(self.iserver, _CellInternalServer):
            self.iserver.session_event(self, opened=True)
        return result

    async def call(self, params: list[ua.CallMethodRequest]) -> list[ua.CallMethodResult]:
        token = _CALLER.set(self)
        try:
            return await super().call(params)
        finally:
            _CALLER.reset(token)

    async def close_session(self, delete_subs: bool = True) -> None:
        was_activated = self.state is SessionState.Activated
        await super().close_session(delete_subs)
        if was_activated and isinstance(self.iserver, _CellInternalServer):
            self.iserver.session_event(self, opened=False)


class _CellInternalServer(InternalServer):
    def __init__(self, user_manager: UserManager, on_session: Callable[[_CellSession, bool], None],
                 allowed_client: Callable[[str], bool] | None = None) -> None:
        super().__init__(user_manager=user_manager)
        self._on_session = on_session
        self._allowed = allowed_client
        self.refused_sessions = 0

    def admits(self, session: _CellSession) -> bool:
        host = _peer_host(session)
        if self._allowed is None or self._allowed(host):
            return True
        self.refused_sessions += 1
        log.warning("OPC UA session from %s refused: not in line.allowed_clients", host)
        return False

    def create_session(self, name: str, user: User = User(role=UserRole.Anonymous),  # noqa: B008 (asyncua's own signature)
                       external: bool = False) -> InternalSession:
        return _CellSession(self, self.aspace, self.subscription_service, name, user=user, external=external)

    def session_event(self, session: _CellSession, opened: bool) -> None:
        try:
            self._on_session(session, opened)
        except Exception:  # a bookkeeping bug must not break asyncua's session handling
            log.exception("OPC UA session bookkeeping failed")


class _UserManager(UserManager):
    """Anonymous (if allowed) and user name/password from the config. Every accepted user gets
    asyncua's User role (read, browse, subscribe, call); who may command is checked per call."""

    def __init__(self, users: Mapping[str, str], allow_anonymous: bool) -> None:
        self._users = dict(users)
        self._anonymous = allow_anonymous

    def get_user(self, iserver: InternalServer, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> User | None:
        if username is None:
            # Anonymous: X509 user tokens are not offered, so `certificate` here is only the secure
            # channel's client application certificate, not an identity.
            return User(role=UserRole.User, name=ANONYMOUS) if self._anonymous else None
        expected = self._users.get(username)
        if expected is None or password is None:
            log.warning("OPC UA login refused for user %r", username)
            return None
        given = password.encode() if isinstance(password, str) else bytes(password)
        if not hmac.compare_digest(given, expected.encode()):
            log.warning("OPC UA login refused for user %r (wrong password)", username)
            return None
        return User(role=UserRole.User, name=username)


# -- the address space ----------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class _Var:
    path: str  # under Cell, "/"-separated
    vtype: ua.VariantType
    get: Callable[[LineStatus], Any]


def _clamp_int32(n: int) -> int:
    return n & INT32_MAX  # PackML counters roll over to 0 past 2,147,483,647


VARIABLES: tuple[_Var, ...] = (
    _Var("BaseStateMachine/CurrentState", ua.VariantType.LocalizedText,
         lambda s: ua.LocalizedText(state_name(s.state), "en")),
    _Var("BaseStateMachine/CurrentState/Number", ua.VariantType.UInt32, lambda s: int(s.state)),
    _Var("Status/StateCurrent", ua.VariantType.Int32, lambda s: int(s.state)),
    _Var("Status/UnitModeCurrent", ua.VariantType.Int32, lambda s: int(s.unit_mode)),
    _Var("Status/MachSpeed", ua.VariantType.Float, lambda s: float(s.mach_speed)),
    _Var("Status/CurMachSpeed", ua.VariantType.Float, lambda s: float(s.cur_mach_speed)),
    _Var("Status/EquipmentBlocked", ua.VariantType.Boolean, lambda s: bool(s.equipment_blocked)),
    _Var("Status/EquipmentStarved", ua.VariantType.Boolean, lambda s: bool(s.equipment_starved)),
    _Var("Status/BoxX", ua.VariantType.Double, lambda s: float(s.box_x_m)),
    _Var("Status/BoxY", ua.VariantType.Double, lambda s: float(s.box_y_m)),
    _Var("Admin/CyclesDone", ua.VariantType.UInt32, lambda s: int(s.cycles_done) & UINT32_MASK),
    _Var("Admin/LastCycleEnergy", ua.VariantType.Double, lambda s: float(s.last_cycle_energy_J)),
    _Var("Admin/LastCycleSupplyEnergy", ua.VariantType.Double, lambda s: float(s.last_cycle_supply_energy_J)),
    _Var("Admin/EnergyTotal", ua.VariantType.Double, lambda s: float(s.energy_total_J)),
    _Var("Admin/EnergySupplyTotal", ua.VariantType.Double, lambda s: float(s.supply_energy_total_J)),
    _Var("Admin/StopReason", ua.VariantType.Int32, lambda s: int(s.fault)),
    _Var("Admin/StopReasonText", ua.VariantType.String, lambda s: s.stop_reason),
)
PROPERTIES = frozenset({"BaseStateMachine/CurrentState/Number"})  # HasProperty, the rest HasComponent

METHODS: tuple[tuple[str, Command], ...] = (
    ("BaseStateMachine/Abort", Command.ABORT),
    ("BaseStateMachine/Clear", Command.CLEAR),
    ("BaseStateMachine/MachineState/Stop", Command.STOP),
    ("BaseStateMachine/MachineState/Reset", Command.RESET),
    ("BaseStateMachine/MachineState/ExecuteState/Start", Command.START),
    ("BaseStateMachine/MachineState/ExecuteState/Hold", Command.HOLD),
    ("BaseStateMachine/MachineState/ExecuteState/Unhold", Command.UNHOLD),
    # OPC 30050 §6.7.8 defines Reset on the execute state machine; DESIGN §4.4 puts it on MachineState.
    # Both are offered (the same command), so clients written to either find it.
    ("BaseStateMachine/MachineState/ExecuteState/Reset", Command.RESET),
)
OBJECTS: tuple[str, ...] = (
    "BaseStateMachine", "BaseStateMachine/MachineState", "BaseStateMachine/MachineState/ExecuteState",
    "Status", "Admin",
)
PROD_PROCESSED_COUNT = "Admin/ProdProcessedCount"
COUNT_TYPE = "PackMLCountDataType"
PRODUCT_ID = 1
PRODUCT_NAME = "box placed"


def state_name(state: State) -> str:
    """OPC 30050 display name of a PackML state ("Execute", "Unholding", ...)."""
    return State(state).name.title()


def node_id_text(path: str) -> str:
    """The string identifier of the node at `path` under Cell (e.g. "Cell.Status.StateCurrent")."""
    return "Cell" if not path else "Cell." + path.replace("/", ".")


# -- the server -----------------------------------------------------------------------------------
class OpcUaServer(ThreadedServer):
    """OPC UA server of the line interface. `start()` (returns once listening), `stop()` at the end.
    The callables and callbacks run on the server's thread and must not block."""

    error = OpcUaServerError
    kind = "OPC UA"
    thread_name = "line-opcua"
    start_timeout_s = _START_TIMEOUT_S
    stop_timeout_s = _STOP_TIMEOUT_S

    def __init__(self, config: OpcUaConfig, status: StatusSource, submit: Submit, *,
                 on_cycle_session_lost: Callable[[SessionInfo], None] | None = None) -> None:
        self.config = config
        self._status = status
        self._submit = submit
        self._on_cycle_session_lost = on_cycle_session_lost
        self._application_uri = config.application_uri or default_application_uri()

        self._lock = threading.Lock()
        self._sessions: dict[str, SessionInfo] = {}  # guarded by _lock
        self._cycle_session: SessionInfo | None = None  # guarded by _lock
        self._cycle_read = 0  # the status read count when the cycle's session was set; guarded by _lock
        self._accepted = self._refused = self._denied = self._polls = 0

        self._init_thread()
        self._poll_now: asyncio.Event | None = None
        self._server: Server | None = None
        self._stopping = False
        self._ns: int | None = None
        self._nodes: dict[str, ua.NodeId] = {}
        self._count_type: type | None = None
        self.certificate_path: Path | None = None
        self.certificate_generated = False
        self.security_policies: tuple[str, ...] = ()

    # -- lifecycle (ThreadedServer: start, stop, address, running) ---------------------------------
    def _before_start(self) -> None:
        self._stopping = False

    def _where(self) -> str:
        return self.config.endpoint

    @property
    def endpoint_url(self) -> str:
        """opc.tcp://HOST:PORT with the bound port (the configured host)."""
        host = self.config.host
        if ":" in host and not host.startswith("["):
            host = f"[{host}]"
        return f"opc.tcp://{host}:{self.address[1]}"

    @property
    def namespace_index(self) -> int:
        if self._ns is None:
            raise OpcUaServerError("not started")
        return self._ns

    @property
    def application_uri(self) -> str:
        return self._application_uri

    def stats(self) -> OpcUaStats:
        with self._lock:
            return OpcUaStats(len(self._sessions), self._accepted, self._refused, self._denied, self._polls)

    # -- sessions -------------------------------------------------------------------------------
    def sessions(self) -> tuple[SessionInfo, ...]:
        """The activated sessions."""
        with self._lock:
            return tuple(self._sessions.values())

    @property
    def cycle_session(self) -> SessionInfo | None:
        """The session whose Start (or Unhold) the cell accepted, until the cycle ends."""
        with self._lock:
            return self._cycle_session

    def release_cycle_session(self) -> SessionInfo | None:
        """Forget the cycle's session (e.g. the owner hands liveness of this cycle to another guard)."""
        with self._lock:
            info, self._cycle_session = self._cycle_session, None
        return info

    def _on_session(self, session: _CellSession, opened: bool) -> None:
        info = _session_info(session)
        lost: SessionInfo | None = None
        with self._lock:
            if opened:
                self._sessions[info.session_id] = info
            else:
                self._sessions.pop(info.session_id, None)
                if self._cycle_session is not None and self._cycle_session.session_id == info.session_id:
                    lost, self._cycle_session = self._cycle_session, None
        log.info("OPC UA session %s %s (%r)", info.client, "opened" if opened else "closed", info.name)
        if lost is not None and not self._stopping:
            log.warning("OPC UA session %s that started the cycle closed", lost.client)
            if self._on_cycle_session_lost is not None:
                try:
                    self._on_cycle_session_lost(lost)
                except Exception:
                    log.exception("on_cycle_session_lost failed")

    # -- the server thread ----------------------------------------------------------------------
    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported to start(); the thread must not die silently
            self._start_error = exc
            if self._ready.is_set():
                log.exception("OPC UA server failed")
        finally:
            self._ready.set()
            try:
                _cancel_all(loop)
                loop.run_until_complete(loop.shutdown_asyncgens())
            finally:
                loop.close()
                self._loop = None

    async def _serve(self) -> None:
        self._stop_event = asyncio.Event()
        self._poll_now = asyncio.Event()
        cfg = self.config
        iserver = _CellInternalServer(_UserManager(cfg.users, cfg.allow_anonymous), self._on_session,
                                      cfg.allowed_client)
        timeout_ms = cfg.session_timeout_s * 1000.0
        iserver.max_session_timeout_ms = timeout_ms
        iserver.min_session_timeout_ms = min(iserver.min_session_timeout_ms, timeout_ms)
        server = Server(iserver=iserver)
        await server.init()
        server.set_server_name(cfg.server_name)
        server.product_uri = "urn:cablecell"
        server.manufacturer_name = "cablecell"
        await server.set_application_uri(self._application_uri)
        bind_host = "127.0.0.1" if cfg.host.lower() == "localhost" else cfg.host
        server.set_endpoint(f"opc.tcp://{_netloc(bind_host, cfg.port)}")
        await self._security(server)
        tokens: list[type] = []
        if cfg.allow_anonymous:
            tokens.append(ua.AnonymousIdentityToken)
        if cfg.users:
            tokens.append(ua.UserNameIdentityToken)
        if not tokens:
            raise OpcUaServerError("no way to log in: allow_anonymous is off and no users are configured")
        server.set_identity_tokens(tokens)
        await self._build(server)
        await server.start()
        self._server = server
        try:
            bserver = server.bserver
            assert bserver is not None
            self._address = (bserver.hostname, int(bserver.port))
            await self._publish(as_line_status(self._status()), {})
            self._ready.set()
            poll = asyncio.create_task(self._poll_loop())
            try:
                await self._stop_event.wait()
            finally:
                poll.cancel()
                await asyncio.gather(poll, return_exceptions=True)
        finally:
            self._stopping = True  # sessions closed by the shutdown are not lost cycle sessions
            self._server = None
            await server.stop()

    async def _security(self, server: Server) -> None:
        cfg = self.config
        cert, key = cfg.certificate, cfg.private_key
        if cert is None and not cfg.loopback:
            if cfg.state_dir is None:
                raise OpcUaServerError(
                    f"{cfg.endpoint} is not loopback: it needs a certificate (configure one or a state directory)"
                )
            cert, key, self.certificate_generated = await asyncio.to_thread(
                ensure_certificate, cfg.state_dir / CERT_DIR, self._application_uri,
                hosts=(cfg.host,), common_name=cfg.server_name,
            )
        policies: list[ua.SecurityPolicyType] = []
        names: list[str] = []
        if cfg.loopback:
            policies.append(ua.SecurityPolicyType.NoSecurity)
            names.append("None")
        if cert is not None and key is not None:
            await server.load_certificate(str(cert))
            await server.load_private_key(str(key))
            policies.append(ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt)
            names.append("Basic256Sha256/SignAndEncrypt")
            self.certificate_path = Path(cert)
        server.set_security_policy(policies)
        self.security_policies = tuple(names)

    async def _build(self, server: Server) -> None:
        ns = await server.register_namespace(self.config.namespace_uri)
        self._ns = ns

        def nid(path: str) -> ua.NodeId:
            return ua.NodeId(node_id_text(path), ns)

        def qn(path: str) -> ua.QualifiedName:
            return ua.QualifiedName(path.rsplit("/", 1)[-1], ns)

        cell = await server.nodes.objects.add_object(nid(""), qn("Cell"))
        nodes: dict[str, Any] = {"": cell}
        for path in OBJECTS:
            parent = nodes[path.rpartition("/")[0]]
            nodes[path] = await parent.add_object(nid(path), qn(path))
        initial = LineStatus()
        for var in VARIABLES:
            parent = nodes[var.path.rpartition("/")[0]]
            add = parent.add_property if var.path in PROPERTIES else parent.add_variable
            nodes[var.path] = await add(nid(var.path), qn(var.path), var.get(initial), varianttype=var.vtype)
            self._nodes[var.path] = nodes[var.path].nodeid
        for path, command in METHODS:
            parent = nodes[path.rpartition("/")[0]]
            nodes[path] = await parent.add_method(nid(path), qn(path), self._method(command), [], [])
        await self._add_prod_processed_count(server, nodes["Admin"], nid, qn)

    async def _add_prod_processed_count(self, server: Server, admin: Any, nid: Callable[[str], ua.NodeId],
                                        qn: Callable[[str], ua.QualifiedName]) -> None:
        """Admin/ProdProcessedCount as OPC 30050 shapes it: an array of PackMLCountDataType (ID, Name,
        Unit, Count, AccCount), here one entry for the boxes placed. The structure is defined in the
        server's own namespace (the PackML namespace is not loaded)."""
        ns = self.namespace_index
        base = server.nodes.base_structure_type
        dtype = await base.add_data_type(ua.NodeId(COUNT_TYPE, ns), ua.QualifiedName(COUNT_TYPE, ns))
        # A fixed encoding NodeId: the decoder registry asyncua keeps is process-wide, keyed by it.
        encoding = await create_encoding(dtype, ua.NodeId(f"{COUNT_TYPE}.DefaultBinary", ns),
                                         ua.QualifiedName("Default Binary", 0))
        sdef = ua.StructureDefinition(
            DefaultEncodingId=encoding.nodeid, BaseDataType=base.nodeid, StructureType=ua.StructureType.Structure,
            Fields=[
                new_struct_field("ID", ua.VariantType.Int32),
                new_struct_field("Name", ua.VariantType.String),
                new_struct_field("Unit", ua.NodeId(ua.ObjectIds.EUInformation)),
                new_struct_field("Count", ua.VariantType.Int32),
                new_struct_field("AccCount", ua.VariantType.Int32),
            ],
        )
        await dtype.write_data_type_definition(sdef)
        # Generates the Python class (skipped when an earlier server in this process made it already).
        await server.load_data_type_definitions()
        self._count_type = getattr(ua, COUNT_TYPE)
        value = self._count_value(LineStatus())
        node = await admin.add_variable(nid(PROD_PROCESSED_COUNT), qn(PROD_PROCESSED_COUNT), value,
                                        varianttype=ua.VariantType.ExtensionObject,
                                        datatype=ua.NodeId(COUNT_TYPE, ns))
        await node.write_value_rank(ua.ValueRank.OneDimension)
        await node.write_array_dimensions([1])
        self._nodes[PROD_PROCESSED_COUNT] = node.nodeid

    def _count_value(self, s: LineStatus) -> list[Any]:
        assert self._count_type is not None
        unit = ua.EUInformation(NamespaceUri="http://www.opcfoundation.org/UA/units/un/cefact",
                                UnitId=-1, DisplayName=ua.LocalizedText("pcs", "en"),
                                Description=ua.LocalizedText("boxes", "en"))
        return [self._count_type(ID=PRODUCT_ID, Name=PRODUCT_NAME, Unit=unit,
                                 Count=_clamp_int32(s.cycles_this_run), AccCount=_clamp_int32(s.cycles_done))]

    # -- status ---------------------------------------------------------------------------------
    async def _poll_loop(self) -> None:
        assert self._poll_now is not None
        last: LineStatus | CellStatus | None = None
        values: dict[str, Any] = {}
        failing = False
        while True:
            with self._lock:
                self._polls += 1
                read = self._polls
            try:
                raw = self._status()
                snap = as_line_status(raw)
            except Exception:
                if not failing:
                    log.exception("OPC UA: the status source failed (the address space keeps the last values)")
                failing = True
            else:
                failing = False
                if snap.state in CYCLE_END_STATES:
                    with self._lock:
                        if self._cycle_session is not None and read > self._cycle_read:
                            self._cycle_session = None
                if raw is not last:
                    last = raw
                    await self._publish(snap, values)
            try:
                await asyncio.wait_for(self._poll_now.wait(), self.config.poll_period_s)
            except TimeoutError:
                pass
            self._poll_now.clear()

    async def _publish(self, snap: LineStatus, values: dict[str, Any]) -> None:
        server = self._server
        if server is None:
            return
        for var in VARIABLES:
            value = var.get(snap)
            if values.get(var.path) != value:
                values[var.path] = value
                await server.write_attribute_value(self._nodes[var.path], ua.DataValue(ua.Variant(value, var.vtype)))
        counts = (snap.cycles_this_run, snap.cycles_done)
        if self._count_type is not None and values.get(PROD_PROCESSED_COUNT) != counts:
            values[PROD_PROCESSED_COUNT] = counts
            await server.write_attribute_value(
                self._nodes[PROD_PROCESSED_COUNT],
                ua.DataValue(ua.Variant(self._count_value(snap), ua.VariantType.ExtensionObject)),
            )

    # -- commands -------------------------------------------------------------------------------
    def _method(self, command: Command) -> Callable[[ua.NodeId], Awaitable[Any]]:
        async def call(parent: ua.NodeId, *args: Any) -> Any:
            return await self._command(command, args)

        call.__name__ = f"opcua_{command.name.lower()}"
        return call

    async def _command(self, command: Command, args: tuple[Any, ...]) -> Any:
        session = _CALLER.get()
        if session is None:  # the server's own internal session: not a line client
            return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
        if args:
            return ua.StatusCode(ua.StatusCodes.BadTooManyArguments)
        info = _session_info(session)
        allowed = self.config.command_users
        by_address = self.config.command_client
        if (allowed is not None and info.user not in allowed) or (
                by_address is not None and not by_address(_peer_host(session))):
            with self._lock:
                self._denied += 1
            log.warning("OPC UA %s denied for %s: not allowed to command", command.name.title(), info.client)
            return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
        try:
            result = self._submit(command, info.client)
            if isinstance(result, ConcurrentFuture):
                result = asyncio.wrap_future(result)
            if inspect.isawaitable(result):
                # shielded: a timeout must not cancel the owner's future (its late answer would raise)
                accepted = bool(await asyncio.wait_for(asyncio.shield(result), self.config.submit_timeout_s))
            else:
                accepted = bool(result)
        except TimeoutError:
            log.error("OPC UA %s from %s: no answer from the cell within %.1f s",
                      command.name.title(), info.client, self.config.submit_timeout_s)
            return ua.StatusCode(ua.StatusCodes.BadTimeout)
        except Exception:
            log.exception("OPC UA %s from %s: submit failed", command.name.title(), info.client)
            return ua.StatusCode(ua.StatusCodes.BadInternalError)
        if not accepted:
            with self._lock:
                self._refused += 1
            log.info("OPC UA %s from %s refused", command.name.title(), info.client)
            return ua.StatusCode(ua.StatusCodes.BadInvalidState)
        with self._lock:
            self._accepted += 1
            if command in (Command.START, Command.UNHOLD):
                self._cycle_session, self._cycle_read = info, self._polls
        log.info("OPC UA %s from %s accepted", command.name.title(), info.client)
        if self._poll_now is not None:
            self._poll_now.set()
        return []


def _session_info(session: _CellSession) -> SessionInfo:
    user = session.user.name if session.user is not None and session.user.name else ANONYMOUS
    peer: Any = session.name
    if isinstance(peer, tuple) and len(peer) >= 2:
        peer = _netloc(str(peer[0]), int(peer[1]))
    return SessionInfo(session_id=session.session_id.to_string(), name=session.client_name,
                       user=user, peer=str(peer))


def _peer_host(session: InternalSession) -> str:
    peer: Any = session.name
    if isinstance(peer, tuple) and peer:
        return str(peer[0])
    return str(peer).rsplit(":", 1)[0].strip("[]")


def _netloc(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def _cancel_all(loop: asyncio.AbstractEventLoop) -> None:
    tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
    for task in tasks:
        task.cancel()
    if tasks:
        loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
