"""The controller contract: everything the harness and a controller (the unit under test) agree on.

Both sides import this module (it is the only part of ``hil`` a controller may import, with its siblings
in ``hil.links``): the harness writes the run's controller config from :class:`ControllerConfig`, and the
controller reads it with the same model, so no key, unit or default is written down twice. The reference
page ``docs/controller-contract.md`` is :func:`markdown`'s output (``hil contract --markdown``); the
config's JSON Schema is :func:`json_schema` (``hil contract --json-schema``).

Kept light on purpose (pydantic and the standard library only): a controller imports it at start-up.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

__all__ = [
    "CONFIG_ENV",
    "CONTROLLER_COMPONENT",
    "ENTRY_POINT_GROUP",
    "EXIT_BAD_INPUT",
    "EXIT_LAW_ERROR",
    "INTERNALS",
    "INTERNAL_FIELDS",
    "INTERNALS_NAME",
    "MESSAGES",
    "NOMINAL_MASS_KG",
    "PLANT_COMPONENT",
    "PLANT_SYSTEM",
    "SENSOR_LIMITS",
    "STAMPS",
    "FieldLimit",
    "THRUST_FULL_SCALE_N",
    "URL_ENV",
    "CanBus",
    "ControllerConfig",
    "Guard",
    "InternalField",
    "Message",
    "Surface",
    "Timing",
    "TIMING",
    "json_schema",
    "markdown",
    "registered_laws",
]

# -- identities and scales -------------------------------------------------------------------------------
PLANT_SYSTEM = 1  #: MAVLink system id of plant and controller (one vehicle)
PLANT_COMPONENT = 1  #: MAV_COMP_ID_AUTOPILOT1: the plant (the emulated flight controller)
CONTROLLER_COMPONENT = 191  #: MAV_COMP_ID_ONBOARD_COMPUTER: the controller
THRUST_FULL_SCALE_N = 4 * 5.58  #: SET_ATTITUDE_TARGET.thrust = 1.0 means this many newtons (4 rotors)
NOMINAL_MASS_KG = 0.65  #: the shipped vehicle's mass (kg); hover thrust = m g = 6.38 N = 0.286 normalised
GRAVITY_M_S2 = 9.81
URL_ENV = "HIL_MAVLINK_URL"  #: environment variable holding the plant's URL (also the {mavlink_url} token)
CONFIG_ENV = "HIL_CONFIG"  #: environment variable holding the config file (also the {config} token)
ENTRY_POINT_GROUP = "aerial_hil.controllers"  #: where control laws register by name
EXIT_BAD_INPUT = 2  #: controller exit code: its command line or config is wrong
EXIT_LAW_ERROR = 3  #: controller exit code: the control law raised (traceback in the controller log)
INTERNALS_NAME = "CTRL"  #: DEBUG_FLOAT_ARRAY.name of the internals frame
DEBUG_FLOAT_ARRAY_LEN = 58  #: DEBUG_FLOAT_ARRAY.data length in the common dialect


@dataclass(frozen=True)
class Timing:
    """Start-up, tick and shutdown rules; the scenario's ``clock`` block overrides the run's values."""

    heartbeat_period_s: float = 0.5  #: controller HEARTBEAT period (wall s) until the first frame comes
    startup_timeout_s: float = 30.0  #: default ``clock.startup_timeout_s``: first HEARTBEAT within this
    deadline_s: float = 2.0  #: default ``clock.deadline_s``: lockstep answer deadline (wall s)
    control_hz: float = 50.0  #: default ``rates.control_hz``
    compute_delay_us: int = 1000  #: default ``clock.compute_delay_us``: setpoint takes effect this later
    shutdown_signal: str = "SIGTERM"  #: what the harness sends at the end of a run
    shutdown_grace_s: float = 3.0  #: after the signal, SIGKILL follows this long later (wall s)
    harness_gone_s: float = 1.0  #: a controller must exit within this once its harness process is gone
    idle_timeout_s: float = 30.0  #: the shipped runtime exits after this long without any frame
    stamp_ahead_s: float = 1.0  #: sensor stamps more than this after the last tick are rejected
    stamp_behind_s: float = 10.0  #: ... or more than this before it (a delay fault's stale frames pass)
    max_sim_time_s: float = 86_400.0  #: ticks beyond a day of sim time are rejected


TIMING = Timing()


@dataclass(frozen=True)
class FieldLimit:
    """Fields of one sensor message whose magnitude must stay within ``limit`` (``unit``)."""

    fields: tuple[str, ...]
    limit: float
    unit: str


#: validation the controller runtime applies to every sensor field: finite and |value| <= limit, else the
#: frame is rejected (counted in ``rejected_frames``, logged) and the estimator carries on without it.
SENSOR_LIMITS: dict[str, tuple[FieldLimit, ...]] = {
    "ATTITUDE_QUATERNION": (
        FieldLimit(("q1", "q2", "q3", "q4"), 1.5, "-"),
        FieldLimit(("rollspeed", "pitchspeed", "yawspeed"), 100.0, "rad/s"),
    ),
    "HIGHRES_IMU": (
        FieldLimit(("xacc", "yacc", "zacc"), 500.0, "m/s^2"),
        FieldLimit(("xgyro", "ygyro", "zgyro"), 100.0, "rad/s"),
    ),
    "ATT_POS_MOCAP": (FieldLimit(("x", "y", "z"), 10_000.0, "m"), FieldLimit(("q",), 1.5, "-")),
    "NAMED_VALUE_FLOAT": (FieldLimit(("value",), 10_000.0, "N"),),
    "SET_POSITION_TARGET_LOCAL_NED": (
        FieldLimit(("x", "y", "z"), 10_000.0, "m"),
        FieldLimit(("vx", "vy", "vz"), 100.0, "m/s"),
        FieldLimit(("yaw",), 100.0, "rad"),
        FieldLimit(("afx",), 1_000.0, "N (read only with FORCE_SET)"),
    ),
}
#: the stamp field of each sensor message and its unit in microseconds
STAMPS: dict[str, tuple[str, int]] = {
    "ATTITUDE_QUATERNION": ("time_boot_ms", 1000),
    "HIGHRES_IMU": ("time_usec", 1),
    "ATT_POS_MOCAP": ("time_usec", 1),
    "NAMED_VALUE_FLOAT": ("time_boot_ms", 1000),
    "SET_POSITION_TARGET_LOCAL_NED": ("time_boot_ms", 1000),
}


@dataclass(frozen=True)
class InternalField:
    """One slot of the internals frame: name, unit, meaning and the harness features that read it."""

    name: str
    unit: str
    meaning: str
    feeds: str = ""


INTERNALS: tuple[InternalField, ...] = (
    InternalField(
        "mode_lon", "0/1", "longitudinal mode: 1 = PI (contact), 0 = FF", "no_stale_contact_claim, modes plot"
    ),
    InternalField("mode_lat", "0/1", "lateral mode"),
    InternalField("mode_alt", "0/1", "altitude mode"),
    InternalField("cost", "-", "optimal cost of the tick (NaN: the law has none)"),
    InternalField("solve_time_us", "us", "wall time of step()", "bench, review"),
    InternalField("est_x", "m NED", "estimated position north", "estimator_error, estimate plot"),
    InternalField("est_y", "m NED", "estimated position east", "estimator_error, estimate plot"),
    InternalField("est_z", "m NED", "estimated position down", "estimator_error, estimate plot"),
    InternalField("est_vx", "m/s NED", "estimated velocity north"),
    InternalField("est_vy", "m/s NED", "estimated velocity east"),
    InternalField("est_vz", "m/s NED", "estimated velocity down"),
    InternalField("est_sigma_pos", "m", "estimator position standard deviation"),
    InternalField("feasible", "0/1", "the MPC found a feasible sequence"),
    InternalField("out_of_domain", "0/1", "the explicit law's state was outside its partition"),
    InternalField("region", "-", "explicit law region index"),
    InternalField("sequence", "-", "chosen mode sequence index"),
    InternalField("mocap_age_s", "s", "age of the last mocap frame (-1: none yet)", "estimate plot"),
    InternalField("x_surface", "m", "paper's x: front contact point to surface, <= 0"),
    InternalField("force_est", "N", "estimated contact force"),
    InternalField(
        "rejected_frames", "count", "frames the controller rejected (bad CRC, non-finite, absurd, stamp)"
    ),
    InternalField("tactile_age_s", "s", "age of the last tactile frame", "no_stale_contact_claim"),
    InternalField("tactile_front", "N", "front pad force as last read"),
    InternalField("tactile_back", "N", "back pad force as last read"),
    InternalField("contact", "0/1", "the controller's contact flag"),
    InternalField("force_ref", "N", "force reference it was given (NaN: none)"),
    InternalField("touchdown", "0/1", "in the touch-down phase", "modes plot"),
    InternalField("cost_lon", "-", "longitudinal subsystem cost"),
    InternalField("cost_lat", "-", "lateral subsystem cost"),
    InternalField("cost_alt", "-", "altitude subsystem cost"),
    InternalField("feasible_lon", "0/1", "longitudinal subsystem feasible"),
    InternalField("feasible_lat", "0/1", "lateral subsystem feasible"),
    InternalField("feasible_alt", "0/1", "altitude subsystem feasible"),
    InternalField(
        "n_partial_online",
        "count",
        "explicit law: steps so far on which a partition cut off at its build budget was solved online"
        " (0 with a complete table)",
    ),
)
#: DEBUG_FLOAT_ARRAY "CTRL" layout: index -> field; unknown internals are dropped, missing ones are NaN
INTERNAL_FIELDS: tuple[str, ...] = tuple(f.name for f in INTERNALS)


@dataclass(frozen=True)
class Message:
    """One row of the message table: who sends it, how often, and what each field means."""

    direction: Literal["plant -> ctrl", "harness -> ctrl", "ctrl -> plant"]
    name: str
    rate: str
    content: str


MESSAGES: tuple[Message, ...] = (
    Message("plant -> ctrl", "HEARTBEAT", "1 Hz sim", "MAV_TYPE_QUADROTOR, armed; sysid 1 compid 1"),
    Message(
        "plant -> ctrl",
        "ATTITUDE_QUATERNION",
        "rates.attitude_hz (250 Hz)",
        "q1..q4 = q (w, x, y, z) of FRD body in NED; rollspeed/pitchspeed/yawspeed rad/s FRD; time_boot_ms",
    ),
    Message(
        "plant -> ctrl",
        "HIGHRES_IMU",
        "rates.imu_hz (250 Hz)",
        "xacc..zacc specific force m/s^2 FRD (hover: zacc = -9.81); xgyro..zgyro rad/s FRD; time_usec",
    ),
    Message(
        "plant -> ctrl",
        "ATT_POS_MOCAP",
        "rates.mocap_hz (100 Hz)",
        "x, y, z position m NED (north = world +x, towards the wall); q; time_usec",
    ),
    Message(
        "plant -> ctrl",
        "NAMED_VALUE_FLOAT TAC_FRONT / TAC_BACK",
        "rates.tactile_hz (100 Hz)",
        "value = pad normal force N, > 0 is contact; time_boot_ms",
    ),
    Message(
        "harness -> ctrl",
        "SET_POSITION_TARGET_LOCAL_NED",
        "rates.control_hz (50 Hz), before each tick",
        "x, y, z m NED, vx, vy, vz m/s NED, yaw rad: the CoG reference. With type_mask bit FORCE_SET (512) "
        "and AX_IGNORE clear, afx = contact force reference F_x in N along +x (north, into the wall; > 0 "
        "pushes); otherwise no force is asked",
    ),
    Message(
        "harness -> ctrl",
        "SYSTEM_TIME",
        "rates.control_hz (50 Hz)",
        "closes a control tick: time_boot_ms = the tick (sim ms); time_unix_usec = run start wall + sim",
    ),
    Message(
        "ctrl -> plant",
        "DEBUG_FLOAT_ARRAY CTRL",
        "once per tick (optional)",
        "time_usec = the tick (sim us), array_id 0, data[i] = INTERNALS[i] (NaN: not computed), sent "
        "before the setpoint",
    ),
    Message(
        "ctrl -> plant",
        "SET_ATTITUDE_TARGET",
        "once per tick",
        "time_boot_ms = the tick answered; q = attitude reference (Euler ZYX, FRD in NED); thrust = total "
        f"thrust / {THRUST_FULL_SCALE_N:.2f} N in [0, 1]; target 1/1; the plant reads only q and thrust "
        "(type_mask and body rates are not read: send the rates ignored, type_mask = 7)",
    ),
    Message(
        "ctrl -> plant",
        "HEARTBEAT",
        "every 0.5 s wall until connected, then 1 Hz sim",
        "MAV_TYPE_ONBOARD_CONTROLLER; sysid 1 compid 191; the first one is the start-up signal",
    ),
)


def registered_laws() -> dict[str, str]:
    """name -> ``module:Class`` of every law in the entry-point group, without importing any of them.

    Read from the installed metadata; a source checkout whose install predates an entry (an editable install
    not re-run) falls back to the group in its own pyproject.toml, so there is still one list of names.
    """
    from importlib import metadata

    laws = {ep.name: ep.value for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
    if pyproject.is_file():
        import tomllib

        try:
            eps = tomllib.loads(pyproject.read_text())["project"]["entry-points"][ENTRY_POINT_GROUP]
        except (KeyError, tomllib.TOMLDecodeError, OSError):
            eps = {}
        for name, value in eps.items():
            laws.setdefault(str(name), str(value))
    return laws


# -- the config file ---------------------------------------------------------------------------------------
class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Surface(_Model):
    """The inspected surface: a plane in NED (the wall), whose outward normal points back at the vehicle."""

    type: Literal["plane"] = Field("plane", description="surface kind; only planes are described")
    x_ned: float = Field(description="plane position along north (m, NED); the vehicle flies +north to it")
    normal_ned: tuple[float, float, float] = Field(
        (-1.0, 0.0, 0.0), description="outward unit normal (NED): -north, towards the vehicle"
    )


class Guard(_Model):
    """A guard polyhedron of the paper's P_o: an obstacle box grown by its guard margin, NED."""

    center: tuple[float, float, float] = Field(description="box centre (m, NED)")
    half_size: tuple[float, float, float] = Field(
        description="half extents along north, east, down (m), margin included"
    )


class CanBus(_Model):
    """The CAN bus that carries the routed sensor channels (python-can parameters)."""

    interface: str = Field(description="python-can interface, e.g. udp_multicast or socketcan")
    channel: str | None = Field(None, description="python-can channel (an ff01:: group for udp_multicast)")
    port: int = Field(0, ge=0, le=65535, description="udp_multicast port (0: the interface's default)")
    route: list[str] = Field(
        default_factory=list,
        description="sensor channels sent on CAN instead of MAVLink (attitude, imu, ...)",
    )


class ControllerConfig(_Model):
    """The run's controller config, written by the harness as JSON and handed over as ``--config FILE``
    (also ``$HIL_CONFIG``). Every key is optional for a reader: defaults are those of a run without a
    surface, obstacles or CAN."""

    surface: Surface | None = Field(
        None,
        description="the inspected surface, or null when the world has none; every world has a wall at world "
        "x = 2.0 m unless world.wall is null, so hover's config has surface.x_ned = 2.0",
    )
    contact_offset_m: float = Field(
        0.312,
        gt=0,
        description="CoG to front contact point along body x (m): paper x = north + offset - surface.x_ned",
    )
    guards_ned: list[Guard] = Field(
        default_factory=list, description="obstacle guard boxes for the coupled law (14), NED"
    )
    control_period_s: float = Field(
        0.02, gt=0, description="control tick period (sim s) = 1 / rates.control_hz"
    )
    lockstep: bool = Field(
        True, description="true: the plant waits for each tick's answer; false: real time, latest setpoint"
    )
    can: CanBus | None = Field(None, description="the CAN bus, or null when no channel is routed over CAN")

    @classmethod
    def load(cls, path: str | Path | None) -> ControllerConfig:
        """Read and validate a config file; ``None`` gives the defaults. ValueError: one line naming it."""
        if not path:
            return cls()
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"--config {path}: {exc}") from None
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            e = exc.errors()[0]
            where = ".".join(str(p) for p in e["loc"]) or "(top level)"
            raise ValueError(f"--config {path}: {where}: {e['msg']}") from None

    def to_json(self) -> str:
        """The file's text: every key written, defaults included, so a reader in any language needs none."""
        return self.model_dump_json(indent=1)


def json_schema() -> dict[str, Any]:
    """The JSON Schema of the config file (draft 2020-12, as pydantic writes it)."""
    schema = ControllerConfig.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "aerial-hil controller config"
    return schema


# -- the reference page -----------------------------------------------------------------------------------
def _md_table(header: tuple[str, ...], rows: Sequence[tuple[str, ...]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
    return out


def _type_name(ann: Any) -> str:
    return (
        str(ann)
        .replace("typing.", "")
        .replace("hil.links.contract.", "")
        .replace("<class '", "")
        .replace("'>", "")
    )


def config_keys() -> list[tuple[str, str, str, str]]:
    """(key, type, default, description) for every config key, nested keys dotted."""
    rows: list[tuple[str, str, str, str]] = []

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, f in model.model_fields.items():
            default = "required" if f.is_required() else json.dumps(f.get_default(call_default_factory=True))
            rows.append((prefix + name, _type_name(f.annotation), default, f.description or ""))
            for sub in (Surface, Guard, CanBus):
                if sub.__name__ in _type_name(f.annotation):
                    walk(sub, f"{prefix}{name}{'[]' if name == 'guards_ned' else ''}.")

    walk(ControllerConfig, "")
    return rows


def markdown(rules: list[tuple[str, bool, str]] | None = None) -> str:
    """The reference page. ``rules``: (name, required, what) of ``hil check-controller``, when known."""
    t = TIMING
    lines = [
        "# Controller contract",
        "",
        "<!-- generated by `hil contract --markdown` from hil/links/contract.py; do not edit -->",
        "",
        "The unit under test is a separate process that speaks MAVLink 2 (common dialect) over UDP on",
        "loopback. This page is everything it must know; `hil check-controller CMD` checks a controller",
        "against it. Frames: NED world (north = world +x, towards the wall; east = world -y; down = world -z),",
        "FRD body; SI units, radians; sim time in integer microseconds (`time_usec`) or milliseconds",
        "(`time_boot_ms`).",
        "",
        "## Start-up",
        "",
        "The harness binds its UDP port on 127.0.0.1, writes the config file, and starts the controller",
        "command. Registered laws run as `hil-controller --controller NAME` (or `module:Class`); any other",
        "command line may contain `{mavlink_url}` and `{config}`, which are also in the environment as",
        f"`${URL_ENV}` and `${CONFIG_ENV}` (`hil-controller` reads them when `--mavlink`/`--config` are absent).",
        "",
        "- The URL is `udp:127.0.0.1:PORT`: the **plant's** socket. The controller binds its own socket",
        "  (any free port) and sends to PORT. In pymavlink that is `udpout:127.0.0.1:PORT`",
        "  (pymavlink's `udp:` would try to bind the plant's port and fail); in C, `sendto()` from a socket",
        "  bound to 127.0.0.1:0.",
        "- The plant adopts the source address of the first valid frame it receives (the controller's",
        "  HEARTBEAT) as its peer and sends everything there; send every frame from that one socket.",
        f"- Send HEARTBEAT every {t.heartbeat_period_s:g} s (wall) until the first frame from the plant arrives.",
        f"  No HEARTBEAT within `clock.startup_timeout_s` (default {t.startup_timeout_s:g} s wall) ends the run:",
        "  `controller unresponsive: no HEARTBEAT within ... s of start`.",
        f"- Vehicle: nominal mass {NOMINAL_MASS_KG} kg, hover thrust {NOMINAL_MASS_KG * GRAVITY_M_S2:.2f} N",
        f"  = {NOMINAL_MASS_KG * GRAVITY_M_S2 / THRUST_FULL_SCALE_N:.3f} normalised (a scenario's `vehicle.mass_kg` may",
        "  differ on purpose: the controller is not told the plant's parameters).",
        "",
        "## Ticks",
        "",
        f"Every control period (`rates.control_hz`, default {t.control_hz:g} Hz) the harness sends the sensor",
        "frames due, then SET_POSITION_TARGET_LOCAL_NED (the reference), then SYSTEM_TIME, whose",
        "`time_boot_ms` is the tick. The controller answers with DEBUG_FLOAT_ARRAY `CTRL` (optional) and",
        "then SET_ATTITUDE_TARGET whose `time_boot_ms` equals that tick's `time_boot_ms` exactly.",
        f"The setpoint takes effect `clock.compute_delay_us` (default {t.compute_delay_us} us) of sim time later.",
        "",
        f"- Lockstep (default): the plant waits up to `clock.deadline_s` (default {t.deadline_s:g} s wall) for",
        "  the answer; none ends the run `controller unresponsive: no answer to the tick at t=...`. When",
        "  answers came with another stamp, the verdict names it: `answered tick 1000 with time_boot_ms 1007`.",
        "- `--clock realtime`: the plant runs at wall-clock pace and applies the latest setpoint; an answer",
        "  later than the next tick is a deadline miss (`deadline_misses` check).",
        "- Several frames may share a datagram; parse every frame of each datagram. A frame never spans two",
        "  datagrams: parse each datagram on its own. pymavlink's `mavutil` connections and C's",
        "  `mavlink_parse_char` treat UDP as a stream, so a truncated frame swallows the start of the next",
        "  datagram (reset the parser per datagram: `mavlink_reset_channel_status`, or a fresh",
        "  `MAVLink(None).parse_buffer(data)`); `hil check-controller`'s garbage rule catches this.",
        "",
        "## What is clipped, what is rejected",
        "",
        "- SET_ATTITUDE_TARGET with a non-finite q or thrust, or |q| < 1e-6, is **rejected**: `/log` says",
        "  `setpoint with a non-finite field rejected` and the tick stays unanswered.",
        "- q is normalised; thrust outside [0, 1] is not rejected, each rotor saturates at",
        f"  [0, rotor_max_thrust_n] ({THRUST_FULL_SCALE_N / 4:.2f} N nominal); the shipped runtime clips",
        "  thrust to [0, 1] before sending.",
        "- An answer with another tick's stamp is **ignored** (named in `/log` and in the verdict if the",
        "  tick times out).",
        "- Bad frames (garbage, bad CRC) on either port are counted (`link_stats` in the recording's",
        "  `verdict` metadata), logged on `/log`, recorded on `/bus/mavlink/raw` with `ok: false`; the run",
        "  goes on.",
        "- The controller runtime (controllers/runtime.py) rejects sensor frames with a non-finite field,",
        f"  a magnitude over the limits below, or a stamp more than {t.stamp_ahead_s:g} s after (or",
        f"  {t.stamp_behind_s:g} s before) the last tick; ticks beyond {t.max_sim_time_s:g} s of sim time are ignored;",
        "  each is counted in the `rejected_frames` internal and logged, and the estimator carries on without it.",
        "",
        *_md_table(
            ("message", "stamp", "field limits: finite and abs(value) <= limit"),
            [
                (
                    m,
                    STAMPS[m][0],
                    "; ".join(f"{', '.join(fl.fields)}: {fl.limit:g} {fl.unit}" for fl in lim),
                )
                for m, lim in SENSOR_LIMITS.items()
            ],
        ),
        "",
        "## Shutdown",
        "",
        f"- At the end of a run the harness sends {t.shutdown_signal} (after SIGCONT); the controller should",
        f"  exit with code 0 within {t.shutdown_grace_s:g} s, after which it gets SIGKILL.",
        f"- When the harness process dies (even by SIGKILL), a controller must exit within {t.harness_gone_s:g} s:",
        "  the shipped runtime uses Linux's parent-death signal and watches its parent pid.",
        f"- Exit codes of the shipped runtime: 0 clean, {EXIT_BAD_INPUT} bad command line or config, {EXIT_LAW_ERROR} the",
        "  control law raised (traceback in the controller log); the run's verdict is then `controller error`.",
        "  Any other exit is `controller exited (code N)`.",
        "",
        "## Messages",
        "",
        *_md_table(
            ("direction", "message", "rate", "content, frame, units"),
            [(m.direction, m.name, m.rate, m.content) for m in MESSAGES],
        ),
        "",
        "## Config file",
        "",
        "JSON, validated by `hil contract --json-schema`. Every key is written by the harness:",
        "",
        *_md_table(("key", "type", "default", "meaning"), config_keys()),
        "",
        "## Internals (DEBUG_FLOAT_ARRAY `CTRL`)",
        "",
        f"`data[i]` is the field at index i (array of {DEBUG_FLOAT_ARRAY_LEN} floats, unused tail 0). A",
        "controller that does not send it gives up the checks and plots in the last column: they read NaN",
        "(`estimator_error` fails with no estimator samples; `no_stale_contact_claim` sees no claim).",
        "",
        *_md_table(
            ("index", "field", "unit", "meaning", "feeds"),
            [(str(i), f.name, f.unit, f.meaning, f.feeds) for i, f in enumerate(INTERNALS)],
        ),
        "",
        "## Writing a controller",
        "",
        "- Any language: follow this page (examples/pymavlink_pd, examples/c_pd).",
        "- Python SDK: a class with `reset(config)` and `step(inputs) -> setpoint`",
        "  (`controllers.base.Controller`); `hil-controller --controller module:Class` runs it, or register",
        f"  it by name in your package's pyproject under the entry-point group `{ENTRY_POINT_GROUP}`",
        "  (examples/sdk_law).",
        "",
    ]
    if rules:
        lines += ["## Conformance rules (`hil check-controller CMD`)", ""]
        lines += _md_table(("rule", "required", "what"), [(n, "yes" if r else "no", w) for n, r, w in rules])
        lines += ["", "Exit 0 when every required rule holds, 1 otherwise, 2 for a bad command.", ""]
    return "\n".join(lines)


def finite(*values: float) -> bool:
    """Whether every value is a finite float (helper for both sides' validation)."""
    return all(math.isfinite(v) for v in values)
