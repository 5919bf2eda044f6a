"""What Foxglove needs to draw a run with no set-up: the static scene, the reference path, a layout.

:func:`record_scene` is called by the runner at t = 0. It writes

- ``/scene/static`` (foxglove.SceneUpdate): the wall box exactly as :mod:`hil.plant` builds it into
  the MJCF (surface plane x = x_m, 0.1 m thick behind it), and a vehicle body locked to ``base_link``
  (so the 3D panel shows the vehicle moving with ``/tf``);
- ``/scene/reference_path`` (foxglove.SceneUpdate): the mission's CoG reference over the whole run as
  a line strip, with the final reference as a sphere;
- the attachment ``foxglove-layout.json``: a Foxglove layout with a 3D panel (``/tf``, the scenes and
  ``/sim/truth/pose``) and plots of position, pad force and pitch with their bounds' topics.

Foxglove does not apply a layout stored inside an MCAP by itself: import the attachment once
(``hil export RUN.mcap --layout F`` extracts it; Foxglove: Layouts -> Import from file); it then
applies to every recording, since all of them carry the same topics.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from hil.mission import Mission
from hil.record import topics
from hil.record.writer import Recorder
from hil.scenario import Scenario

SCENE_STATIC = "/scene/static"
SCENE_PATH = "/scene/reference_path"
LAYOUT_ATTACHMENT = "foxglove-layout.json"
WALL_THICKNESS_M = 0.1  # hil.plant's wall geom: half-size 0.05 along x, centred 0.05 behind the surface
FORCE_BOUND_N = 0.2  # the paper's rule (11)
PITCH_BOUND_RAD = math.pi / 12  # the paper's rule (12)
PATH_STEP_S = 0.05


def scene_static(sc: Scenario) -> SceneUpdate:
    """The wall (when the world has one) and the vehicle body, in ``world`` and ``base_link``."""
    upd = SceneUpdate()
    w = sc.world.wall
    if w is not None:
        ent = upd.entities.add()
        ent.frame_id = "world"
        ent.id = "wall"
        ent.frame_locked = True
        ent.metadata.add(key="surface_x_m", value=f"{w.x_m:g}")
        cube = ent.cubes.add()
        cube.pose.position.x = w.x_m + WALL_THICKNESS_M / 2
        cube.pose.position.y = 0.0
        cube.pose.position.z = w.height_m / 2
        cube.pose.orientation.w = 1.0
        cube.size.x, cube.size.y, cube.size.z = WALL_THICKNESS_M, w.width_m, w.height_m
        cube.color.r, cube.color.g, cube.color.b, cube.color.a = 0.75, 0.7, 0.6, 0.8
    body = upd.entities.add()
    body.frame_id = "base_link"
    body.id = "vehicle"
    body.frame_locked = True
    hub = body.cubes.add()
    hub.pose.orientation.w = 1.0
    hub.size.x, hub.size.y, hub.size.z = 0.12, 0.12, 0.05
    hub.color.r, hub.color.g, hub.color.b, hub.color.a = 0.3, 0.3, 0.35, 1.0
    arms = body.lines.add()
    arms.type = arms.LINE_LIST
    arms.thickness = 0.016
    arms.pose.orientation.w = 1.0
    for x, y in ((-0.212, -0.212), (0.212, 0.212), (-0.212, 0.212), (0.212, -0.212)):
        p = arms.points.add()
        p.x, p.y = x, y
    for x in (-0.282, 0.282):  # the boom that carries the docking pads
        p = arms.points.add()
        p.x, p.z = x, -0.042
    arms.color.r, arms.color.g, arms.color.b, arms.color.a = 0.2, 0.2, 0.25, 1.0
    return upd


def reference_points(sc: Scenario, mission: Mission, step_s: float = PATH_STEP_S) -> np.ndarray:
    """The mission's CoG reference sampled every ``step_s`` over the run (N x 3, world)."""
    n = max(2, int(math.ceil(sc.duration_s / step_s)) + 1)
    ts = np.linspace(0.0, sc.duration_s, n)
    return np.array([mission.reference(float(t)).pos for t in ts], dtype=float)


def scene_reference_path(sc: Scenario, mission: Mission) -> SceneUpdate:
    """The reference path as a line strip, and its end point as a sphere."""
    pts = reference_points(sc, mission)
    upd = SceneUpdate()
    ent = upd.entities.add()
    ent.frame_id = "world"
    ent.id = "reference_path"
    ent.frame_locked = True
    line = ent.lines.add()
    line.type = line.LINE_STRIP
    line.thickness = 3.0
    line.scale_invariant = True
    line.pose.orientation.w = 1.0
    for x, y, z in pts:
        p = line.points.add()
        p.x, p.y, p.z = float(x), float(y), float(z)
    line.color.r, line.color.g, line.color.b, line.color.a = 0.1, 0.5, 1.0, 1.0
    end = ent.spheres.add()
    end.pose.position.x, end.pose.position.y, end.pose.position.z = (float(v) for v in pts[-1])
    end.pose.orientation.w = 1.0
    end.size.x = end.size.y = end.size.z = 0.04
    end.color.r, end.color.g, end.color.b, end.color.a = 0.1, 0.5, 1.0, 1.0
    return upd


def _plot(title: str, paths: list[tuple[str, str]]) -> dict[str, Any]:
    return {
        "title": title,
        "paths": [
            {"value": v, "enabled": True, "timestampMethod": "receiveTime", "label": label}
            for v, label in paths
        ],
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "floating",
        "isSynced": True,
        "xAxisVal": "timestamp",
    }


def foxglove_layout() -> dict[str, Any]:
    """A Foxglove layout: 3D scene on the left; position, force and pitch plots and the log on the right."""
    st = topics.TRUTH_STATE
    three_d = {
        "followTf": "world",
        "followMode": "follow-none",
        "cameraState": {
            "perspective": True,
            "distance": 7.0,
            "phi": 65.0,
            "thetaOffset": -60.0,
            "target": [1.2, 0.0, 1.0],
            "targetOffset": [0.0, 0.0, 0.0],
            "targetOrientation": [0.0, 0.0, 0.0, 1.0],
            "fovy": 45.0,
            "near": 0.01,
            "far": 5000.0,
        },
        "transforms": {"frame:base_link": {"visible": True}, "frame:world": {"visible": True}},
        "topics": {
            SCENE_STATIC: {"visible": True},
            SCENE_PATH: {"visible": True},
            topics.TRUTH_POSE: {"visible": True, "type": "axis", "axisScale": 0.3},
            topics.TF: {"visible": True},
        },
        "layers": {
            "grid": {
                "visible": True,
                "layerId": "foxglove.Grid",
                "frameId": "world",
                "size": 10,
                "divisions": 20,
            }
        },
    }
    config = {
        "3D!hil": three_d,
        "Plot!position": _plot(
            "position (m, world) vs reference",
            [
                (f"{st}.pos[0]", "x"),
                (f"{st}.pos[1]", "y"),
                (f"{st}.pos[2]", "z"),
                (f"{topics.REFERENCE}.pos[0]", "x ref"),
                (f"{topics.REFERENCE}.pos[2]", "z ref"),
            ],
        ),
        "Plot!force": _plot(
            f"pad normal force (N); rule (11): >= {FORCE_BOUND_N} N in contact",
            [
                (f"{st}.touch_n[0]", "front pad"),
                (f"{st}.touch_n[1]", "back pad"),
                (f"{topics.REFERENCE}.force_n", "force ref"),
            ],
        ),
        "Plot!pitch": _plot(
            f"pitch (rad, NED); rule (12): |pitch| <= pi/12 = {PITCH_BOUND_RAD:.3f}",
            [(f"{st}.rpy_ned[1]", "pitch"), (f"{topics.SETPOINT}.pitch", "pitch setpoint")],
        ),
        "RosOut!log": {"topicToRender": topics.LOG},
    }
    layout = {
        "direction": "row",
        "first": "3D!hil",
        "second": {
            "direction": "column",
            "first": "Plot!position",
            "second": {
                "direction": "column",
                "first": "Plot!force",
                "second": {
                    "direction": "column",
                    "first": "Plot!pitch",
                    "second": "RosOut!log",
                    "splitPercentage": 70,
                },
                "splitPercentage": 45,
            },
            "splitPercentage": 33,
        },
        "splitPercentage": 55,
    }
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": layout,
    }


def record_scene(rec: Recorder, sc: Scenario, mission: Mission, t_us: int = 0) -> None:
    """Register and write ``/scene/static`` and ``/scene/reference_path`` at ``t_us``; attach the layout."""
    rec.register_proto(SCENE_STATIC, SceneUpdate)
    rec.register_proto(SCENE_PATH, SceneUpdate)
    for upd in (static := scene_static(sc), path := scene_reference_path(sc, mission)):
        for ent in upd.entities:
            ent.timestamp.FromNanoseconds(t_us * 1000)
    rec.write_proto(SCENE_STATIC, t_us, static)
    rec.write_proto(SCENE_PATH, t_us, path)
    rec.add_attachment(
        LAYOUT_ATTACHMENT, "application/json", json.dumps(foxglove_layout(), indent=1).encode(), t_us
    )
