"""Scenario files: YAML, validated with pydantic, errors as one line naming file, key and expectation."""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, model_validator

from faults.spec import DockedWithin, EstimatorError, FaultSpec, FaultTookEffect
from hil.clock import LatencyP99, MaxStepLateness
from hil.excitation import ExcitationCfg
from hil.links.can_route import LinksCfg, NoStaleContactClaim
from hil.precheck import (
    MAX_DEPTH,
    MAX_ITEMS,
    MAX_STRING,
    MISSION_KINDS,
    NAME_PATTERN,
    NUMBER_LIMIT,
    ScenarioError,
    check_shape,
    first_error,
    read_yaml,
)

__all__ = [
    "DAY_S",
    "HERSHEY_FONTS",
    "MAX_DEPTH",
    "MAX_ITEMS",
    "MAX_STRING",
    "MISSION_KINDS",
    "NAME_PATTERN",
    "NUMBER_LIMIT",
    "CheckCfg",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
]

DAY_S = 86_400.0  # longest duration any key may give (s): a run, a wait, a trigger time
COORD_LIMIT_M = 1_000.0  # |world coordinate| (m): the harness simulates a site, not a continent
# NUMBER_LIMIT, MAX_DEPTH, MAX_ITEMS, MAX_STRING, NAME_PATTERN, MISSION_KINDS: hil.precheck (pydantic-free)
MAX_PHYSICS_HZ = 100_000.0  # the physics step must stay a whole number of microseconds (>= 10 us)

#: HersheyFonts().default_font_names of Hershey-Fonts 2.1 (tests/test_scenario_bounds.py keeps it current)
HERSHEY_FONTS = (
    "futural", "astrology", "cursive", "cyrilc_1", "cyrillic", "futuram", "gothgbt", "gothgrt",
    "gothiceng", "gothicger", "gothicita", "gothitt", "greek", "greekc", "greeks", "japanese", "markers",
    "mathlow", "mathupp", "meteorology", "music", "rowmand", "rowmans", "rowmant", "scriptc", "scripts",
    "symbolic", "timesg", "timesi", "timesib", "timesr", "timesrb",
)  # fmt: skip

#: a command line or a file path: printable, no control characters
Command = Annotated[
    str, StringConstraints(min_length=1, max_length=MAX_STRING, pattern=r"^[^\x00-\x1f\x7f]*$")
]
Coord = Annotated[float, Field(ge=-COORD_LIMIT_M, le=COORD_LIMIT_M)]
Vec3 = tuple[Coord, Coord, Coord]
Seconds = Annotated[float, Field(ge=0, le=DAY_S)]
Name = Annotated[str, StringConstraints(pattern=NAME_PATTERN)]


class _Model(BaseModel):
    # allow_inf_nan=False: every float key is finite (.inf and .nan in YAML are input errors)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class WallCfg(_Model):
    """A flat wall; its surface is the plane x = x_m (world), outward normal -x."""

    x_m: Coord = 2.0
    width_m: float = Field(6.0, gt=0, le=100)
    height_m: float = Field(4.0, gt=0, le=100)
    friction: float = Field(0.3, ge=0, le=10)


class PipeWallCfg(_Model):
    """A boiler pipe-wall: ``count`` vertical tubes side by side whose front line is the plane x = x_m
    (world), centred on y = 0; rougher than a painted wall (``friction``)."""

    x_m: Coord = 2.0
    tube_radius_m: float = Field(0.03, gt=0, le=1)
    pitch_m: float = Field(0.065, gt=0, le=2)
    count: int = Field(9, ge=1, le=200)
    height_m: float = Field(3.0, gt=0, le=100)
    friction: float = Field(0.6, ge=0, le=10)


class ObstacleCfg(_Model):
    """A known box obstacle (world, m): centre and half sizes; the controller gets ``guard_margin_m``
    added on every side as its guard polyhedron (the paper's P_o, larger than the obstacle)."""

    center: Vec3
    half_size: tuple[
        Annotated[float, Field(gt=0, le=100)],
        Annotated[float, Field(gt=0, le=100)],
        Annotated[float, Field(gt=0, le=100)],
    ]
    guard_margin_m: float = Field(0.35, ge=0, le=10)


class WorldCfg(_Model):
    """The inspected surface (a flat wall or a pipe-wall, not both) and known obstacles."""

    wall: WallCfg | None = WallCfg()
    pipe_wall: PipeWallCfg | None = None
    obstacles: list[ObstacleCfg] = Field([], max_length=100)

    @model_validator(mode="after")
    def _one_surface(self) -> WorldCfg:
        if self.wall is not None and self.pipe_wall is not None:
            raise ValueError("world: give either wall or pipe_wall (set wall: null for a pipe-wall)")
        return self


class VehicleCfg(_Model):
    """Overrides of the emulated vehicle (hil.plant.VehicleParams); omitted keys keep their defaults."""

    mass_kg: float | None = Field(None, ge=0.05, le=50)
    rotor_tau_up_s: float | None = Field(None, ge=0, le=1)
    rotor_tau_down_s: float | None = Field(None, ge=0, le=1)
    rotor_max_thrust_n: float | None = Field(None, gt=0, le=1000)
    drag_per_s: (
        tuple[
            Annotated[float, Field(ge=0, le=100)],
            Annotated[float, Field(ge=0, le=100)],
            Annotated[float, Field(ge=0, le=100)],
        ]
        | None
    ) = None


class StartCfg(_Model):
    """Initial CoG position (world, m) and yaw (deg, about world +z)."""

    pos: Vec3 = (0.5, 0.0, 1.0)
    yaw_deg: float = Field(0.0, ge=-360, le=360)


class HoverMission(_Model):
    """Hold ``pos`` (world, m); the start position when omitted."""

    pos: Vec3 | None = None


class DockMission(_Model):
    """Hover ``settle_s``, then approach the wall along +x at ``approach_speed_m_s`` to a CoG reference
    ``push_past_m`` behind the surface (the paper: 5 cm), and stay. ``force_schedule`` lists
    (time s, force N) pairs from which on the force reference F_x holds (output-feedback force tracking).
    ``via``: CoG waypoints (world, m) flown first at ``via_speed_m_s``; hover and approach then start from
    the last one."""

    approach_speed_m_s: float = Field(0.25, gt=0, le=1.5)
    push_past_m: float = Field(0.05, ge=0, le=0.5)
    settle_s: Seconds = 1.0
    force_schedule: list[tuple[Seconds, Annotated[float, Field(ge=0, le=20)]]] = Field([], max_length=1000)
    via: list[Vec3] = Field([], max_length=1000)
    via_speed_m_s: float = Field(0.3, gt=0, le=1.5)


class ScanMission(_Model):
    """Dock at the first corner of a rectangle on the surface, then a raster scan of it in contact:
    horizontal lines ``line_spacing_m`` apart at ``speed_m_s``, pressing with ``force_n``."""

    dock: DockMission = DockMission()
    y_m: tuple[Coord, Coord] = (0.5, -0.5)
    z_m: tuple[Coord, Coord] = (1.3, 0.7)
    line_spacing_m: float = Field(0.15, ge=0.005, le=10)
    speed_m_s: float = Field(0.1, gt=0, le=0.5)
    force_n: float = Field(0.5, ge=0, le=20)
    dwell_s: Seconds = 2.0

    @model_validator(mode="after")
    def _lines(self) -> ScanMission:
        n = abs(self.z_m[1] - self.z_m[0]) / self.line_spacing_m
        if n > 1000:
            raise ValueError(f"z_m over line_spacing_m gives {n:.0f} scan lines (expected at most 1000)")
        return self


@functools.cache
def _glyph_set(font: str) -> frozenset[str]:
    """The characters Hershey font ``font`` can draw (decompressing a font costs milliseconds)."""
    from HersheyFonts import HersheyFonts

    f = HersheyFonts()
    f.load_default_font(font)
    return frozenset(f.all_glyphs)


class WriteMission(_Model):
    """Dock, then write ``text`` on the surface with the pen in a Hershey stroke font: letters
    ``height_m`` tall, starting at ``origin`` (world y, z of the first letter's baseline left end; text
    runs towards world -y, i.e. left to right as seen from the vehicle). The pen stays on the surface
    between strokes (a contact pen cannot lift without undocking); ink there is part of the reference."""

    text: str = Field(min_length=1, max_length=200)
    dock: DockMission = DockMission()
    origin: tuple[Coord, Coord] = (0.45, 0.85)
    height_m: float = Field(0.3, ge=0.01, le=5)
    font: Literal[HERSHEY_FONTS] = "futural"  # type: ignore[valid-type]
    speed_m_s: float = Field(0.06, gt=0, le=0.5)
    force_n: float = Field(0.5, ge=0, le=20)
    dwell_s: Seconds = 2.0

    @model_validator(mode="after")
    def _glyphs(self) -> WriteMission:
        glyphs = _glyph_set(self.font)
        missing = [ch for ch in dict.fromkeys(self.text) if ch not in glyphs]
        if missing:
            raise ValueError(
                f"text: {''.join(missing)!r} not in the glyph set of font {self.font!r} "
                f"(it has {len(glyphs)} glyphs, e.g. printable ASCII)"
            )
        if not self.text.strip():
            raise ValueError("text: only spaces, nothing to write")
        return self


class SlideMission(_Model):
    """Dock, then slide along the surface through the (y, z) ``waypoints`` (world, m) in contact."""

    dock: DockMission = DockMission()
    waypoints: list[tuple[Coord, Coord]] = Field(min_length=1, max_length=10_000)
    speed_m_s: float = Field(0.08, gt=0, le=0.5)
    force_n: float = Field(0.5, ge=0, le=20)
    dwell_s: Seconds = 2.0


class WaypointMission(_Model):
    """Fly through CoG ``waypoints`` (world, m) at ``speed_m_s``, then hold the last one."""

    waypoints: list[Vec3] = Field(min_length=1, max_length=10_000)
    speed_m_s: float = Field(0.3, gt=0, le=1.5)


class MissionCfg(_Model):
    """The mission: exactly one of the kinds below."""

    hover: HoverMission | None = None
    dock: DockMission | None = None
    scan: ScanMission | None = None
    write: WriteMission | None = None
    slide: SlideMission | None = None
    waypoints: WaypointMission | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> MissionCfg:
        given = [k for k in MISSION_KINDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"exactly one mission kind expected ({', '.join(MISSION_KINDS)}), got {given or 'none'}"
            )
        return self


class GcsCfg(_Model):
    """The ground-station endpoint (hil.gcs): udp 127.0.0.1:``port`` (0: a free one, null: none);
    ``wait_s``: hold sim time 0 up to this many wall seconds for a GCS HEARTBEAT; ``max_rtf``: cap a
    lockstep run's speed (1 = real time) so a GCS can follow."""

    port: int | None = Field(14550, ge=0, le=65535)
    wait_s: float = Field(0.0, ge=0, le=3600)
    max_rtf: float | None = Field(None, ge=0.01, le=1000)


class ClockCfg(_Model):
    """``lockstep``: the plant waits for every answer (deterministic); ``realtime``: paced to the wall clock."""

    mode: Literal["lockstep", "realtime"] = "lockstep"
    deadline_s: float = Field(2.0, gt=0, le=3600)
    # ~5x the slowest measured start (hybrid-explicit, 18.7 s to its HEARTBEAT at load 18 on 2 cores;
    # 30 s timed out beside 4 CPU hogs): docs/results.md. A controller that exits is noticed at once.
    startup_timeout_s: float = Field(90.0, gt=0, le=3600)
    compute_delay_us: int = Field(1000, ge=0, le=1_000_000)


Rate = Annotated[float, Field(ge=0.1, le=MAX_PHYSICS_HZ)]


class RatesCfg(_Model):
    """Rates (Hz). The physics step is a whole number of microseconds, and every other rate's period is
    a whole multiple of it (the plant publishes frames only at physics steps)."""

    physics_hz: Rate = 1000.0
    control_hz: Rate = 50.0
    attitude_hz: Rate = 250.0
    imu_hz: Rate = 250.0
    mocap_hz: Rate = 100.0
    tactile_hz: Rate = 100.0
    truth_hz: Rate = 100.0

    @model_validator(mode="after")
    def _divide(self) -> RatesCfg:
        step = 1e6 / self.physics_hz
        if abs(step - round(step)) > 1e-6:
            raise ValueError(f"physics_hz: {self.physics_hz:g} Hz is not a whole number of microseconds")
        for name, hz in self.model_dump().items():
            period = round(1e6 / hz)
            if abs(1e6 / hz - period) > 1e-6 or period % round(step):
                raise ValueError(
                    f"{name}: {hz:g} Hz is not a whole multiple of the physics step ({round(step)} us)"
                )
        return self


class NoiseCfg(_Model):
    """Standard deviations of the white sensor noise."""

    mocap_pos_m: float = Field(0.0005, ge=0, le=1)
    mocap_att_rad: float = Field(0.001, ge=0, le=1)
    attitude_rad: float = Field(0.001, ge=0, le=1)
    gyro_rad_s: float = Field(0.005, ge=0, le=10)
    accel_m_s2: float = Field(0.05, ge=0, le=100)
    tactile_n: float = Field(0.01, ge=0, le=10)


class _Check(_Model):
    name: Name | None = None


class FinalPosition(_Check):
    """Mean position over the last ``over_s`` within ``tol_m`` of ``target`` (world; mission's final
    reference when omitted)."""

    type: Literal["final_position"]
    target: Vec3 | None = None
    tol_m: float = Field(0.1, gt=0)
    over_s: float = Field(1.0, gt=0)


class MaxTilt(_Check):
    """Largest roll/pitch magnitude over the run, degrees."""

    type: Literal["max_tilt"]
    bound_deg: float = Field(20.0, gt=0)


class DeadlineMisses(_Check):
    """Control ticks the controller answered late or not at all."""

    type: Literal["deadline_misses"]
    max: int = Field(0, ge=0)


class LinkDrops(_Check):
    """Link datagrams the kernel dropped on the plant's or the unit's socket (full receive buffers; UDP on
    loopback): a lockstep run that lost frames may have answered every tick and still not be the run its
    seed makes."""

    type: Literal["link_drops"]
    max: int = Field(0, ge=0)


class ContactEstablished(_Check):
    """A pad touches the surface before ``before_s``."""

    type: Literal["contact_established"]
    before_s: float = Field(math.inf, gt=0)


class ContactSpeed(_Check):
    """Approach speed (m/s, along +x) at the first touch."""

    type: Literal["contact_speed"]
    max_m_s: float = Field(0.3, gt=0)


class DockedFor(_Check):
    """Longest unbroken contact (s)."""

    type: Literal["docked_for"]
    min_s: float = Field(5.0, gt=0)


class NoRebound(_Check):
    """After the first touch, the front pad never leaves the surface by more than ``max_gap_m``."""

    type: Literal["no_rebound"]
    max_gap_m: float = Field(0.01, gt=0)


class MinForceInContact(_Check):
    """Smallest pad normal force (N) over samples in contact, from ``settle_s`` after the first touch
    (the paper's rule (11): F_x >= 0.2 N)."""

    type: Literal["min_force_in_contact"]
    bound_n: float = 0.2
    settle_s: float = Field(0.0, ge=0)


class MaxPitchInContact(_Check):
    """Largest |pitch| (rad) over samples in contact (the paper's rule (12): pi/12)."""

    type: Literal["max_pitch_in_contact"]
    bound_rad: float = Field(math.pi / 12, gt=0)


class PositionRmse(_Check):
    """RMS distance (m) from the reference over the run after ``from_s``."""

    type: Literal["position_rmse"]
    bound_m: float = Field(0.05, gt=0)
    from_s: float = Field(0.0, ge=0)


class ForceRmse(_Check):
    """RMS error (N) of the pad force against the force reference, in contact, after ``settle_s`` past
    each change of the reference."""

    type: Literal["force_rmse"]
    bound_n: float = Field(0.1, gt=0)
    settle_s: float = Field(1.0, ge=0)


class ContactFraction(_Check):
    """Fraction of samples in contact after the first touch, or from ``from_s`` on when given (e.g. the
    force-tracking phase, leaving the docking transient to ``no_rebound``)."""

    type: Literal["contact_fraction"]
    min: float = Field(0.9, ge=0, le=1)
    from_s: float | None = Field(None, ge=0)


class TrackingRmse(_Check):
    """RMS error (m) of the CoG against the reference, per axis, over samples in contact after the
    contact path starts (the paper's in-contact trajectory tracking); axes among x, y, z."""

    type: Literal["tracking_rmse"]
    axes: list[Literal["x", "y", "z"]] = ["y", "z"]
    bound_m: float = Field(0.03, gt=0)


class InkRmse(_Check):
    """RMS distance (m) from every ink sample to the reference path on the surface, and the reference's
    coverage: the fraction of the path within ``cover_m`` of some ink, which must be >= ``min_coverage``."""

    type: Literal["ink_rmse"]
    bound_m: float = Field(0.02, gt=0)
    cover_m: float = Field(0.03, gt=0)
    min_coverage: float = Field(0.9, ge=0, le=1)


class NoPenetration(_Check):
    """Largest penetration depth (m) of the vehicle's bounding points (CoG, rotors, pads) into each of the
    world's real obstacles; 0 means none."""

    type: Literal["no_penetration"]
    bound_m: float = Field(0.0, ge=0)


class Rebounded(_Check):
    """The front pad left the surface by more than ``min_gap_m`` after the first touch (the rebound
    edge {FF, FF} happened), and contact was regained afterwards."""

    type: Literal["rebounded"]
    min_gap_m: float = Field(0.01, gt=0)


class Corridor(_Check):
    """Largest distance (m) of the CoG from the reference position over the run after ``from_s``."""

    type: Literal["corridor"]
    bound_m: float = Field(0.2, gt=0)
    from_s: float = Field(0.0, ge=0)


CheckCfg = Annotated[
    FinalPosition
    | MaxTilt
    | DeadlineMisses
    | LinkDrops
    | ContactEstablished
    | ContactSpeed
    | DockedFor
    | NoRebound
    | MinForceInContact
    | MaxPitchInContact
    | PositionRmse
    | ForceRmse
    | ContactFraction
    | TrackingRmse
    | InkRmse
    | NoPenetration
    | Rebounded
    | Corridor
    | FaultTookEffect
    | EstimatorError
    | DockedWithin
    | NoStaleContactClaim
    | LatencyP99
    | MaxStepLateness,
    Field(discriminator="type"),
]


class Scenario(_Model):
    """One HIL scenario: world, vehicle, start, mission, controller, clock, rates, duration, seed, checks."""

    name: Name
    description: str = Field("", max_length=MAX_STRING)
    seed: int = Field(0, ge=0, le=2**63 - 1)
    duration_s: float = Field(gt=0, le=DAY_S)
    world: WorldCfg = WorldCfg()
    vehicle: VehicleCfg = VehicleCfg()
    start: StartCfg = StartCfg()
    mission: MissionCfg
    controller: Command | list[Command] = "baseline"
    # VehicleModel overrides (YAML, e.g. from `hil identify`) passed as --model to built-in controllers;
    # a relative path is resolved against the scenario file's directory.
    controller_model: Command | None = None
    clock: ClockCfg = ClockCfg()
    rates: RatesCfg = RatesCfg()
    noise: NoiseCfg = NoiseCfg()
    checks: list[CheckCfg] = Field([], max_length=100)
    faults: list[FaultSpec] = Field([], max_length=100)  # faults.spec: target, type, trigger, end, params
    gcs: GcsCfg = GcsCfg()
    links: LinksCfg = LinksCfg()  # per-channel routing (mavlink/can) and the CAN bus (hil.links.can_route)
    excitation: ExcitationCfg | None = None  # identification chirps on the attitude references


def _fields_at(root: type[BaseModel], loc: list[Any]) -> list[str] | None:
    """The keys of the model at ``loc`` (an unknown key's parent), for :func:`hil.precheck.describe`."""
    parent = _model_at(root, loc)
    return list(parent.model_fields) if parent else None


def _model_at(root: type[BaseModel], loc: list[Any]) -> type[BaseModel] | None:
    model: Any = root
    for part in loc:
        if isinstance(part, int):
            continue
        if isinstance(model, type) and issubclass(model, BaseModel) and part in model.model_fields:
            model = _unwrap(model.model_fields[part].annotation)
        elif isinstance(part, str) and part in _CHECK_TYPES:
            model = _CHECK_TYPES[part]
        else:
            return None
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _unwrap(ann: Any) -> Any:
    for arg in getattr(ann, "__args__", ()) or ():
        inner = _unwrap(arg)
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            return inner
    return ann


_CHECK_TYPES: dict[str, type[BaseModel]] = {
    c.model_fields["type"].annotation.__args__[0]: c  # type: ignore[union-attr]
    for c in CheckCfg.__origin__.__args__  # type: ignore[attr-defined]
}


def _check_durations(model: BaseModel, key: str = "") -> str | None:
    """Every ``*_s`` number anywhere in the validated model (faults, links, excitation too) is <= a day."""
    for name, value in model:
        k = f"{key}.{name}" if key else name
        items = list(enumerate(value)) if isinstance(value, list | tuple) else [(None, value)]
        for i, v in items:
            kk = k if i is None else f"{k}.{i}"
            if isinstance(v, BaseModel):
                err = _check_durations(v, kk)
                if err:
                    return err
            elif (
                name.endswith("_s")
                and isinstance(v, float | int)
                and not isinstance(v, bool)
                and math.isfinite(v)
                and v > DAY_S
            ):
                return f"{kk}: {v:g} s is longer than a day (expected at most {DAY_S:g} s)"
    return None


def _check_mission(sc: Scenario) -> str | None:
    """The mission's path (approach, waypoints, in-contact path) must end within ``duration_s``."""
    from hil.mission import Mission  # imports the plant (MuJoCo): only once the keys have validated

    try:
        m = Mission(sc)
    except ValueError as exc:
        return f"mission: {exc}"
    end = m.end_s()
    kind = next(k for k in MISSION_KINDS if getattr(sc.mission, k) is not None)
    if end is not None and end > sc.duration_s:
        return (
            f"duration_s: {sc.duration_s:g} s ends before the {kind} mission's path, which ends at "
            f"{end:.1f} s (expected duration_s >= {math.ceil(end * 10) / 10:g})"
        )
    return None


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate already-parsed YAML ``data``; raises ScenarioError with one line on bad input."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: top level: expected a mapping of keys, got {type(data).__name__}")
    shape = check_shape(data)
    if shape:
        raise ScenarioError(f"{source}: {shape}")
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        line = first_error([dict(e) for e in exc.errors()], lambda loc: _fields_at(Scenario, loc))
        raise ScenarioError(f"{source}: {line}") from None
    err = _check_durations(sc) or _check_mission(sc)
    if err:
        raise ScenarioError(f"{source}: {err}")
    return sc


def load_scenario(path: Path | str) -> Scenario:
    """Load and validate a scenario YAML file."""
    return parse_scenario(read_yaml(path), str(Path(path)))
