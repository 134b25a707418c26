"""The Foxglove layout of one vehicle's topics (``config/foxglove/fplir-layout.json``).

Built from the topic names of ``telemetry.scene``, so that the shipped file and the topics
cannot drift apart (a unit test compares them). The file is in the format Foxglove's
"Import from file…" of the layout menu reads and its "Export" writes (``configById`` with
one config per panel, ``layout`` the tree of splits); Lichtblick, its open-source fork, reads
it too. Regenerate it after changing a topic::

    python -m fplir_companion.telemetry.layout > config/foxglove/fplir-layout.json

Panels: the 3-D scene (left, large), rendered in ``world`` (z up); on the right the
cross-track and vertical error, speed and clearance, the segment (plots over the receive
time, the last 60 s), phase and mode (state transitions) and the events (log).
"""

from __future__ import annotations

import json
from typing import Any

from fplir_companion.telemetry import scene

#: The vehicle the shipped layout shows: the ``vehicle_id`` of ``config/companion.toml``.
DEFAULT_VEHICLE = "fplir1"

#: Panel ids (``<type>!<name>``: Foxglove takes the panel type from the part before ``!``).
THREE_D = "3D!fplir-scene"
ERRORS = "Plot!fplir-errors"
MOTION = "Plot!fplir-motion"
SEGMENT = "Plot!fplir-segment"
PHASE = "StateTransitions!fplir-phase"
EVENTS = "RosOut!fplir-events"


def _plot(title: str, series: list[tuple[str, str]]) -> dict[str, Any]:
    return {
        "foxglovePanelTitle": title,
        "paths": [
            {"value": value, "label": label, "enabled": True, "timestampMethod": "receiveTime"}
            for value, label in series
        ],
        "showLegend": True,
        "legendDisplay": "top",
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "followingViewWidth": 60,
    }


def layout(vehicle_id: str = DEFAULT_VEHICLE) -> dict[str, Any]:
    """The layout showing ``vehicle_id``'s topics."""

    def t(name: str) -> str:
        return scene.topic(vehicle_id, name)

    g, s = t(scene.GUIDANCE), t(scene.STATE)
    topics: dict[str, Any] = {
        t(name): {"visible": True} for name in (scene.SCENE, scene.LIVE, scene.TRACE)
    }
    topics[t(scene.POSE)] = {"visible": True, "type": "arrow", "color": "#e6194bff"}
    config_by_id: dict[str, Any] = {
        THREE_D: {
            "foxglovePanelTitle": f"{vehicle_id}: path, conductors, robot (z up)",
            "followTf": scene.WORLD_FRAME,
            "followMode": "follow-none",
            "scene": {},
            "transforms": {},
            "topics": topics,
            "layers": {"grid": {"visible": True, "layerId": "foxglove.Grid", "size": 100}},
            "cameraState": {
                "distance": 40,
                "perspective": True,
                "phi": 55,
                "thetaOffset": 45,
                "target": [0, 0, 0],
                "targetOffset": [0, 0, 0],
                "targetOrientation": [0, 0, 0, 1],
                "fovy": 45,
                "near": 0.5,
                "far": 5000,
            },
        },
        ERRORS: _plot(
            "following error (m)",
            [(f"{g}.d_e_m", "cross-track d_e"), (f"{g}.h_e_m", "vertical h_e")],
        ),
        MOTION: _plot(
            "speed (m/s), clearance (m)",
            [(f"{s}.speed_m_s", "speed"), (f"{s}.clearance_m", "clearance")],
        ),
        SEGMENT: _plot("segment (from 1)", [(f"{g}.segment", "segment")]),
        PHASE: {
            "foxglovePanelTitle": "phase and mode",
            "paths": [
                {"value": f"{s}.phase", "label": "phase", "timestampMethod": "receiveTime"},
                {"value": f"{s}.mode", "label": "mode", "timestampMethod": "receiveTime"},
            ],
            "isSynced": True,
        },
        EVENTS: {
            "foxglovePanelTitle": "events",
            "searchTerms": [],
            "minLogLevel": 1,
            "topicToRender": t(scene.LOG),
        },
    }
    right = {
        "direction": "column",
        "first": ERRORS,
        "second": {
            "direction": "column",
            "first": MOTION,
            "second": {
                "direction": "column",
                "first": SEGMENT,
                "second": {
                    "direction": "column",
                    "first": PHASE,
                    "second": EVENTS,
                    "splitPercentage": 50,
                },
                "splitPercentage": 33,
            },
            "splitPercentage": 40,
        },
        "splitPercentage": 30,
    }
    return {
        "configById": config_by_id,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {"direction": "row", "first": THREE_D, "second": right, "splitPercentage": 60},
    }


def layout_topics(data: Any) -> set[str]:
    """Every topic a layout refers to: the 3-D panel's topics and the topic part of every
    message path (``/fplir/<id>/guidance.d_e_m`` → ``/fplir/<id>/guidance``)."""
    found: set[str] = set()

    def walk(x: Any, key: str = "") -> None:
        if isinstance(x, dict):
            for k, v in x.items():
                if k == "topics" and isinstance(v, dict):
                    found.update(v)
                walk(v, k)
        elif isinstance(x, list):
            for v in x:
                walk(v, key)
        elif isinstance(x, str) and key in ("value", "topicToRender") and x.startswith("/"):
            found.add(x.split(".", 1)[0])

    walk(data)
    return found


def layout_json(vehicle_id: str = DEFAULT_VEHICLE) -> str:
    """The layout as the shipped file holds it: JSON, indented, with a final newline."""
    return json.dumps(layout(vehicle_id), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
