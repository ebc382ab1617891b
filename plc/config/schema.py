"""Configuration: YAML files → one validated, frozen tree, loaded once at start-up.

Defaults are config/robot.yaml, config/task.yaml, config/line.yaml (and config/cell.yaml for the
real cell). `--config FILE` overlays any subset of keys; `--set a.b=v` overrides single values.
Every error names its dotted key.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
DEFAULT_FILES = ("robot.yaml", "task.yaml", "line.yaml", "cell.yaml")

CONTACT_TOLERANCE_M = 0.005  # task.target_x may differ this much from the neighbour-contact position
Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Vec2 = tuple[float, float]


class ConfigError(Exception):
    """A bad configuration value; `key` is the dotted path."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", strict=False)


class Geometry(_Frozen):
    pulley_top_m: Vec2
    pulley_left_m: Vec2
    pulley_right_m: Vec2
    workspace_x_m: Vec2
    workspace_y_m: Vec2


class BoxShape(_Frozen):
    width_m: Pos
    height_m: Pos


class Neighbour(_Frozen):
    centre_m: Vec2
    width_m: Pos
    height_m: Pos


class Cable(_Frozen):
    ea_N: Pos
    damping_Ns: NonNeg
    break_load_N: Pos


class Contact(_Frozen):
    stiffness_N_m: Pos
    damping_Ns_m: NonNeg
    friction_ground: NonNeg
    friction_box: NonNeg
    slip_speed_m_s: Pos


class Motor(_Frozen):
    torque_constant_Nm_A: Pos
    resistance_ohm: Pos
    inertia_kgm2: Pos
    gear_ratio: Pos
    drum_radius_m: Pos
    friction_coulomb_Nm: NonNeg
    friction_load_ratio: NonNeg  # sliding
    friction_load_ratio_static: NonNeg  # at rest (stiction)
    friction_viscous_Nms: NonNeg
    current_max_A: Pos
    voltage_max_V: Pos
    speed_max_rad_s: Pos
    speed_kp_A_s: NonNeg
    speed_ki_A: NonNeg
    current_time_constant_s: Pos
    brake_holding_torque_Nm: NonNeg
    brake_engage_delay_s: NonNeg
    brake_release_delay_s: NonNeg
    brake_normally_on: bool
    brake_coil_power_W: NonNeg
    bus_voltage_V: Pos
    drive_idle_W: NonNeg
    drive_loss_V: NonNeg

    @model_validator(mode="after")
    def _stiction_not_below_sliding(self) -> Motor:
        if self.friction_load_ratio_static < self.friction_load_ratio:
            raise ValueError(f"friction_load_ratio_static ({self.friction_load_ratio_static}) must not be below "
                             f"friction_load_ratio ({self.friction_load_ratio})")
        return self

    @property
    def cable_m_per_rad(self) -> float:
        """Cable length per motor shaft radian."""
        return self.drum_radius_m / self.gear_ratio


class Motors(_Frozen):
    top: Motor
    left: Motor
    right: Motor


class Camera(_Frozen):
    rate_hz: Annotated[float, Field(gt=0, le=10000)]
    resolution_m: NonNeg
    latency_frames: Annotated[int, Field(ge=0, le=10)]


class Plant(_Frozen):
    step_s: Annotated[float, Field(gt=0, le=1e-3)]
    gravity_m_s2: Pos


class Payload(_Frozen):
    mass: Annotated[float, Field(gt=0, le=100)]
    x0: float
    y0: float


class Task(_Frozen):
    target_x: float
    lift_height: Pos
    timeout_s: Pos


class Scan(_Frozen):
    period_s: Annotated[float, Field(ge=1e-4, le=0.02)]
    watchdog_overruns: Annotated[int, Field(ge=1)]
    trace_flush_s: Pos


class Controller(_Frozen):
    startup_s: NonNeg
    lift_speed_m_s: Pos
    accel_m_s2: Pos
    lift_feedback_gain_1_s: NonNeg
    creep_speed_m_s: Pos
    tension_current_A: NonNeg
    swing_tension_current_A: NonNeg
    drop_band_m: Pos
    drop_payout_factor: Pos
    drop_payout_margin_m_s: NonNeg
    brake_min_dwell_s: Pos
    slack_brake_m: Pos
    drop_offset_m: float
    impact_current_A: Pos
    impact_filter_s: Pos
    clearance_m: Pos
    clear_speed_m_s: Pos
    contact_still_s: Pos
    contact_speed_m_s: Pos
    place_speed_m_s: Pos
    ground_margin_m: Pos


class Monitors(_Frozen):
    """The thresholds the task monitors use (task.yaml `monitors:` says each one's reason)."""

    lift_height_tolerance_m: NonNeg
    apex_min_time_s: NonNeg
    apex_min_travel_m: NonNeg
    apex_far_reel_speed_rad_s: NonNeg
    apex_turn_back_m: Pos
    impact_window_m: Pos
    ground_camera_margin_m: NonNeg
    still_speed_m_s: Pos
    drop_ground_hold_s: NonNeg
    place_ground_hold_s: NonNeg
    contact_window_m: Pos
    contact_min_time_s: NonNeg
    airborne_m: Pos
    arrive_tolerance_m: Pos
    fk_agree_m: Pos
    expected_state_s: Pos
    expected_done_s: Pos


class Ptp(_Frozen):
    accel_fraction: Annotated[float, Field(gt=0, le=0.5)]
    hover_m: NonNeg
    position_gain_1_s: NonNeg
    # paper: the swing's own lift, then every cable position-tracked along the inverse kinematics;
    # cartesian: the Cartesian controller throughout, the far side on its tension current;
    # tracked: every cable position-tracked from the start (a joint-space program)
    variant: Literal["paper", "cartesian", "tracked"] = "paper"
    total_time_s: Annotated[float, Field(gt=0, le=600)] | None = None  # None: scaled to the swing's reference run


class Limits(_Frozen):
    camera_stale_s: Pos
    drive_stale_s: Pos
    tension_max_N: Pos
    slack_m: Pos
    slack_hold_s: NonNeg
    state_timeout_factor: Annotated[float, Field(gt=1)]


WILDCARD_HOSTS = frozenset({"0.0.0.0", "::"})
Seconds = Annotated[float, Field(gt=0, le=86_400, allow_inf_nan=False)]


class Line(_Frozen):
    """The line interface (config/line.yaml): Modbus, OPC UA, access, limits."""

    host: str
    port: Annotated[int, Field(ge=1, le=65535)]
    device_id: Annotated[int, Field(ge=0, le=247)]
    heartbeat_timeout_s: Seconds
    cell_heartbeat_s: Seconds
    max_connections: Annotated[int, Field(ge=1, le=10_000)] = 32
    idle_timeout_s: Seconds = 60.0
    refused_log_interval_s: Seconds = 10.0
    allowed_clients: tuple[str, ...] | None = None  # None: any address may connect
    command_clients: tuple[str, ...] | None = None  # None: every allowed client may command
    opcua_namespace_uri: str = "urn:cablecell:line"
    opcua_session_timeout_s: Seconds = 10.0
    opcua_users: dict[str, str] = Field(default_factory=dict)
    opcua_command_users: tuple[str, ...] | None = None  # None: every session may command
    opcua_certificate: str | None = None
    opcua_private_key: str | None = None

    @model_validator(mode="after")
    def _checked(self) -> Line:
        import ipaddress

        if not self.host.strip():
            raise _Keyed("line.host", "empty: write 0.0.0.0 to listen on every interface (open to the network)")
        for key in ("allowed_clients", "command_clients"):
            for entry in getattr(self, key) or ():
                try:
                    ipaddress.ip_network(entry.strip(), strict=False)
                except ValueError:
                    raise _Keyed(f"line.{key}",
                                 f"{entry!r} is not an address or network (e.g. 10.0.0.5, 10.0.0.0/24)") from None
        if not self.opcua_namespace_uri.strip():
            raise _Keyed("line.opcua_namespace_uri", "empty")
        if (self.opcua_certificate is None) != (self.opcua_private_key is None):
            raise _Keyed("line.opcua_certificate", "give opcua_certificate and opcua_private_key together, or neither")
        return self


IPv4 = Annotated[str, Field(pattern=r"^\d{1,3}(\.\d{1,3}){3}$")]
AmsNetId = Annotated[str, Field(pattern=r"^\d{1,3}(\.\d{1,3}){5}$")]


class VescNode(_Frozen):
    """One VESC on the CAN bus (hw/vesc)."""

    controller_id: Annotated[int, Field(ge=0, le=255)]
    pole_pairs: Annotated[int, Field(ge=1, le=64)] = 7
    direction: Annotated[int, Field(ge=-1, le=1)] = 1  # +1: positive ERPM reels the cable in

    @model_validator(mode="after")
    def _direction_nonzero(self) -> VescNode:
        if self.direction == 0:
            raise ValueError("direction must be +1 or -1")
        return self


class VescBus(_Frozen):
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: Annotated[int, Field(gt=0)] = 1_000_000
    left: VescNode = VescNode(controller_id=11)
    right: VescNode = VescNode(controller_id=12)
    status_timeout_s: Pos = 0.020
    command_timeout_s: Pos = 0.100
    status_rate_hz: Annotated[float, Field(gt=0, le=1000)] = 200.0
    supply_voltage_V: Pos = 24.0


class AdsVariables(_Frozen):
    """TwinCAT PLC variable names (hw/ads); SI units at the motor shaft, positive reels in."""

    enable: str = "GVL_Cell.bTopEnable"
    mode: str = "GVL_Cell.nTopMode"
    velocity_set: str = "GVL_Cell.fTopVelocitySet"
    current_set: str = "GVL_Cell.fTopCurrentSet"
    heartbeat: str = "GVL_Cell.nHeartbeat"
    coil_top: str = "GVL_Cell.bBrakeCoilTop"
    coil_left: str = "GVL_Cell.bBrakeCoilLeft"
    coil_right: str = "GVL_Cell.bBrakeCoilRight"
    position: str = "GVL_Cell.fTopPosition"
    velocity: str = "GVL_Cell.fTopVelocity"
    current: str = "GVL_Cell.fTopCurrent"
    voltage: str = "GVL_Cell.fTopVoltage"
    power: str = "GVL_Cell.fTopPower"
    drive_error: str = "GVL_Cell.bTopDriveError"
    watchdog_tripped: str = "GVL_Cell.bWatchdogTripped"
    brake_engaged_top: str = "GVL_Cell.bBrakeEngagedTop"
    brake_engaged_left: str = "GVL_Cell.bBrakeEngagedLeft"
    brake_engaged_right: str = "GVL_Cell.bBrakeEngagedRight"


class AdsLink(_Frozen):
    ams_net_id: AmsNetId = "127.0.0.1.1.1"
    ip_address: IPv4 = "127.0.0.1"
    port: Annotated[int, Field(ge=1, le=65535)] = 851
    timeout_ms: Annotated[int, Field(ge=1, le=5000)] = 50
    watchdog_s: Pos = 0.050
    variables: AdsVariables = AdsVariables()


class CameraLink(_Frozen):
    bind_host: str = "0.0.0.0"
    port: Annotated[int, Field(ge=0, le=65535)] = 5005


class VirtualCellConfig(_Frozen):
    plant_period_s: Annotated[float, Field(gt=0, le=0.01)] = 0.001
    scan_period_s: Annotated[float, Field(ge=1e-4, le=0.02)] = 0.002
    time_factor: Annotated[float, Field(gt=0, le=10)] = 1.0
    command_timeout_s: Pos = 0.100
    ads_timeout_ms: Annotated[int, Field(ge=1, le=5000)] = 250
    camera_host: str = "127.0.0.1"


class CellIo(_Frozen):
    """The real cell's I/O map (config/cell.yaml), read by hw/."""

    vesc: VescBus = VescBus()
    ads: AdsLink = AdsLink()
    camera: CameraLink = CameraLink()
    virtual: VirtualCellConfig = VirtualCellConfig()


class CellConfig(_Frozen):
    """The whole validated configuration."""

    geometry: Geometry
    box: BoxShape
    neighbour: Neighbour
    cable: Cable
    contact: Contact
    motors: Motors
    camera: Camera
    plant: Plant
    payload: Payload
    task: Task
    scan: Scan
    controller: Controller
    monitors: Monitors
    ptp: Ptp
    limits: Limits
    line: Line
    cell: CellIo = CellIo()  # real-cell I/O map (config/cell.yaml)

    @model_validator(mode="after")
    def _scenario_is_consistent(self) -> CellConfig:
        ws_x = self.geometry.workspace_x_m
        if not ws_x[0] < self.payload.x0 < ws_x[1]:
            raise _Keyed("payload.x0", f"{self.payload.x0} m is outside the workspace x {list(ws_x)}")
        if not ws_x[0] < self.task.target_x < ws_x[1]:
            raise _Keyed("task.target_x", f"{self.task.target_x} m is outside the workspace x {list(ws_x)}")
        if not self.payload.y0 - self.box.height_m / 2 >= -1e-9:
            raise _Keyed("payload.y0", "the box would start below the ground")
        nb = self.neighbour
        gap_x = abs(self.payload.x0 - nb.centre_m[0]) - (self.box.width_m + nb.width_m) / 2
        gap_y = abs(self.payload.y0 - nb.centre_m[1]) - (self.box.height_m + nb.height_m) / 2
        if gap_x < 0 and gap_y < 0:
            raise _Keyed("payload.x0", "the box would start inside the previously placed box")
        # the swing method gets its precision from contact: the target is the place touching the
        # neighbour's right face (the PTP baseline goes there by tracking)
        contact_x = nb.centre_m[0] + (self.box.width_m + nb.width_m) / 2
        if abs(self.task.target_x - contact_x) > CONTACT_TOLERANCE_M:
            raise _Keyed("task.target_x", f"{self.task.target_x} m: the box is placed touching the neighbour's "
                         f"right face, at x = {contact_x:.4f} m (± {CONTACT_TOLERANCE_M * 1000:g} mm)")
        if not self.lift_clearance_ok():
            raise _Keyed("task.lift_height", "the box would not clear the neighbour box at this height")
        if self.plant.step_s > self.scan.period_s:
            raise _Keyed("plant.step_s", "must not exceed scan.period_s")
        ratio = self.scan.period_s / self.plant.step_s
        if abs(ratio - round(ratio)) > 1e-9:
            raise _Keyed("scan.period_s", f"must be a whole multiple of plant.step_s ({self.plant.step_s})")
        return self

    def lift_clearance_ok(self) -> bool:
        top = self.geometry.pulley_top_m
        radius = ((self.payload.x0 - top[0]) ** 2 + (self.task.lift_height - top[1]) ** 2) ** 0.5
        lowest_centre = top[1] - radius
        neighbour_top = self.neighbour.centre_m[1] + self.neighbour.height_m / 2
        return lowest_centre - self.box.height_m / 2 > neighbour_top + 0.02


class _Keyed(ValueError):
    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key


def _merge(base: dict, over: dict, path: str = "") -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value, f"{path}{key}.")
        else:
            out[key] = copy.deepcopy(value)
    return out


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(str(path), "file not found") from None
    except OSError as exc:  # a directory, no permission, ...
        raise ConfigError(str(path), f"cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), f"not valid YAML: {exc}".splitlines()[0]) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), "top level must be a mapping")
    return data


def parse_override(text: str) -> tuple[list[str], Any]:
    """`a.b.c=value` → (['a','b','c'], parsed YAML value)."""
    if "=" not in text:
        raise ConfigError(text, "override must look like key=value")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(key, "empty key segment")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return parts, value


def _apply_override(tree: dict, parts: list[str], value: Any) -> None:
    node = tree
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if not isinstance(nxt, dict):
            raise ConfigError(".".join(parts[: i + 1]), "unknown key")
        node = nxt
    if parts[-1] not in node:
        raise ConfigError(".".join(parts), "unknown key")
    node[parts[-1]] = value


def raw_defaults(config_dir: Path = CONFIG_DIR) -> dict:
    tree: dict = {}
    for name in DEFAULT_FILES:
        path = config_dir / name
        if path.exists():
            tree = _merge(tree, _read_yaml(path))
    return tree


def load_config(
    overlay: str | Path | Sequence[str | Path] | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    config_dir: Path = CONFIG_DIR,
) -> CellConfig:
    """Defaults ← overlay file(s), in order ← `key=value` overrides, validated once."""
    tree = raw_defaults(config_dir)
    overlays = [] if overlay is None else [overlay] if isinstance(overlay, str | Path) else list(overlay)
    for path in overlays:
        tree = _merge(tree, _read_yaml(Path(path)))
    for text in overrides:
        parts, value = parse_override(text)
        _apply_override(tree, parts, value)
    return validate(tree)


def load_config_from_tree(cfg: CellConfig, overlay: dict) -> CellConfig:
    """A validated copy of `cfg` with `overlay` merged in (e.g. a sweep's payload mass)."""
    return validate(_merge(cfg.model_dump(mode="python"), overlay))


def validate(tree: dict) -> CellConfig:
    try:
        return CellConfig.model_validate(tree)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])  # list indices too: pulley_top_m.1
        ctx = err.get("ctx", {})
        inner = ctx.get("error") if isinstance(ctx, dict) else None
        if isinstance(inner, _Keyed):
            raise ConfigError(inner.key, str(inner)) from None
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "missing key"
        raise ConfigError(loc or "<root>", msg) from None
