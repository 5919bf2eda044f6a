"""The recording's topics and the JSON schemas of the harness's own types (``hil.*``).

Named here once so that the runner, the checks, ``hil review`` and the tests agree on them.
"""

from __future__ import annotations

from typing import Any


def bytes_schema(description: str = "") -> dict[str, str]:
    """JSON Schema of a bytes field as :func:`hil.record.writer.json_default` encodes it (Foxglove
    decodes base64)."""
    s = {"type": "string", "contentEncoding": "base64"}
    if description:
        s["description"] = description
    return s


def _obj(props: dict[str, Any], title: str) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props}


_NUM = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_STR = {"type": "string"}
_INT = {"type": "integer"}
_BOOL = {"type": "boolean"}

MAVLINK_RAW = "/bus/mavlink/raw"
CAN_RAW = "/bus/can/raw"
TRUTH_POSE = "/sim/truth/pose"
TRUTH_STATE = "/sim/truth/state"
TF = "/tf"
CONTACT_WRENCH = "/sim/contact/wrench"
ACTUATOR = "/sim/actuator_applied"
MODE = "/sim/mode"
REFERENCE = "/sim/reference"
SETPOINT = "/ctrl/setpoint"
INTERNAL = "/ctrl/internal"
INK = "/sim/ink"
LOG = "/log"
ASSERTIONS = "/test/assertions"
VERDICT = "/test/verdict"
FAULT_STATE = "/fault/state"  # faults.engine: every fault's start, end and effect counters
EXCITATION = "/sim/excitation"  # identification chirp (hil.excitation), registered when a run has one

# topic -> (schema name, JSON schema)
JSON_TOPICS: dict[str, tuple[str, dict[str, Any]]] = {
    CAN_RAW: (
        "hil.CanRaw",
        _obj(
            {
                "direction": {"type": "string", "enum": ["plant->ctrl", "fault->bus", "bus->plant"]},
                "id": _INT,
                "is_extended_id": _BOOL,
                "is_error_frame": _BOOL,
                "dlc": _INT,
                "data": bytes_schema("the frame's payload bytes"),
                "ok": _BOOL,
                "msg": _STR,
                "error": _STR,
            },
            "A CAN frame as it crossed the bus (hil.can_bridge); msg = DBC name, error = why it was rejected",
        ),
    ),
    MAVLINK_RAW: (
        "hil.MavlinkRaw",
        _obj(
            {
                "direction": {
                    "type": "string",
                    "enum": ["plant->ctrl", "ctrl->plant", "gcs->plant", "plant->gcs"],
                },
                "ok": _BOOL,
                "msg": _STR,
                "error": _STR,
                "len": _INT,
                "data": bytes_schema("the frame's bytes as sent or received"),
            },
            "A MAVLink frame as it crossed the wire",
        ),
    ),
    TRUTH_STATE: (
        "hil.TruthState",
        _obj(
            {
                "pos": _VEC3,
                "vel": _VEC3,
                "quat_wxyz": {"type": "array", "items": _NUM},
                "rpy_ned": _VEC3,
                "angvel_flu": _VEC3,
                "touch_n": {"type": "array", "items": _NUM},
                "x_surface": _NUM,
                "contact": _BOOL,
            },
            "Plant truth: world frame (z up), FLU body; rpy in NED/FRD; SI",
        ),
    ),
    CONTACT_WRENCH: (
        "hil.Wrench",
        _obj({"force": _VEC3, "torque": _VEC3}, "Contact force (N, world) and torque about the CoG (N m)"),
    ),
    ACTUATOR: (
        "hil.ActuatorApplied",
        _obj(
            {
                "rotor_thrust_n": {"type": "array", "items": _NUM},
                "roll_ref": _NUM,
                "pitch_ref": _NUM,
                "yaw_ref": _NUM,
                "thrust_ref_n": _NUM,
            },
            "What the plant applied: rotor thrusts and the attitude/thrust references in force",
        ),
    ),
    INK: (
        "hil.Ink",
        _obj(
            {"pos": _VEC3, "force_n": _NUM},
            "Where the pen touches the surface (world, m) and the pad force (N)",
        ),
    ),
    MODE: ("hil.Mode", _obj({"mode": _STR, "x_surface": _NUM}, "True contact mode: FF or PI")),
    REFERENCE: (
        "hil.Reference",
        _obj(
            {"pos": _VEC3, "vel": _VEC3, "yaw": _NUM, "force_n": {"type": ["number", "null"]}},
            "Mission reference (world frame, SI)",
        ),
    ),
    SETPOINT: (
        "hil.AttitudeSetpoint",
        _obj(
            {"tick_ms": _INT, "apply_us": _INT, "roll": _NUM, "pitch": _NUM, "yaw": _NUM, "thrust_n": _NUM},
            "Controller setpoint (rad NED/FRD, N) and when it takes effect",
        ),
    ),
    INTERNAL: ("hil.ControllerInternal", _obj({}, "Controller internals (DEBUG_FLOAT_ARRAY CTRL, by field)")),
    ASSERTIONS: (
        "hil.CheckResult",
        _obj(
            {"name": _STR, "measured": {}, "bound": {}, "passed": _BOOL, "unit": _STR, "detail": _STR},
            "One check: measured value, bound, pass/fail",
        ),
    ),
    FAULT_STATE: (
        "hil.FaultState",
        _obj(
            {
                "event": {"type": "string", "enum": ["start", "end", "summary"]},
                "t_s": _NUM,
                "fault": _STR,
                "target": _STR,
                "type": _STR,
                "trigger": _STR,
                "end": _STR,
                "started_s": {"type": ["number", "null"]},
                "ended_s": {"type": ["number", "null"]},
                "end_reason": _STR,
                "counters": {"type": "object", "additionalProperties": _NUM},
                "took_effect": _BOOL,
            },
            "A fault's start/end (sim s) and its effect counters (frames suppressed, bytes altered, ...)",
        ),
    ),
    VERDICT: (
        "hil.Verdict",
        _obj(
            # only when not 0: link_drops (datagrams the kernel dropped on the link, hil.runner),
            # gcs_unrecorded (ground-station frames past its recording bound, hil.gcs)
            {"passed": _BOOL, "reason": _STR, "exit_code": _INT, "link_drops": _INT, "gcs_unrecorded": _INT},
            "Run verdict",
        ),
    ),
}


def mavlink_topic(msg_type: str) -> str:
    """The decoded topic of a MAVLink message type, e.g. ``/bus/mavlink/HEARTBEAT``."""
    return f"/bus/mavlink/{msg_type}"


def mavlink_schema(msg_type: str) -> tuple[str, dict[str, Any]]:
    """Schema of a decoded MAVLink message (pymavlink's field names and units)."""
    return f"hil.mavlink.{msg_type}", _obj({"direction": _STR}, f"MAVLink {msg_type}, decoded by pymavlink")


def can_topic(msg_name: str) -> str:
    """The decoded topic of a DBC message, e.g. ``/bus/can/TACTILE_FRONT``."""
    return f"/bus/can/{msg_name}"


def can_schema(msg_name: str) -> tuple[str, dict[str, Any]]:
    """Schema of a decoded CAN frame: the DBC signals (SI units, NED/FRD; see aerial_hil.dbc) and direction."""
    return f"hil.can.{msg_name}", _obj({"direction": _STR}, f"CAN {msg_name}, decoded with aerial_hil.dbc")


# Link timing and load (hil.runner): registered only by runs that write them (real time, serial links).
LINK_TIMING = "/link/timing"
LINK_HISTOGRAM = "/link/histogram"
_HIST = _obj(
    {"unit": _STR, "edges": {"type": "array", "items": _NUM}, "counts": {"type": "array", "items": _INT}},
    "histogram",
)
LINK_TOPICS: dict[str, tuple[str, dict[str, Any]]] = {
    LINK_TIMING: (
        "hil.LinkTiming",
        _obj(
            {
                "tick_ms": _INT,
                "step_lateness_us": {"type": ["number", "null"]},
                "answer_latency_us": {"type": ["number", "null"]},
                "tx_bytes": _INT,
                "budget_bytes": {"type": ["integer", "null"]},
                "utilisation": {"type": ["number", "null"]},
                "rx_bad": _INT,
                "rx_refused": _INT,
                "tx_over_budget": _INT,
            },
            "One control tick of the plant's link, written at the next tick: step_lateness_us = the plant "
            "step's lateness against the wall clock (real time), answer_latency_us = wall time from the tick "
            "marker to the setpoint answering it, tx_bytes / budget_bytes = the plant's bytes this tick "
            "against the baud rate's budget (serial), counters cumulative",
        ),
    ),
    LINK_HISTOGRAM: (
        "hil.LinkHistogram",
        _obj(
            {"answer_latency": _HIST, "step_lateness": _HIST, "utilisation": _HIST, "link": _STR},
            "Histograms of the run's /link/timing, written once at its end",
        ),
    ),
}
