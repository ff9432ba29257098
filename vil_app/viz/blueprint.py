"""Viewer layouts defined in code, one per kind of recording.

Each layout is built from the stage roots of DESIGN.md (``demo/``, ``mimo/``, ``grasping/``,
``sim/``, ``execute/``, ``metrics/``); views take everything below their origin, so stages can add
entities without touching the layout. ``send_blueprint(rec, "demo")`` makes it the default
layout of a recording (call it right after ``open_recording``).
"""

from __future__ import annotations

from collections.abc import Callable

import rerun as rr
import rerun.blueprint as rrb

from vil_app.errors import VilError


def _camera_views(root: str, title: str) -> rrb.Vertical:
    return rrb.Vertical(
        rrb.Spatial2DView(
            name=f"{title} rgb", origin=root, contents=["$origin/rgb", "$origin/overlay/**"]
        ),
        rrb.Spatial2DView(name=f"{title} depth", origin=root, contents=["$origin/depth"]),
        rrb.Spatial2DView(
            name=f"{title} segmentation", origin=root, contents=["$origin/rgb", "$origin/seg"]
        ),
    )


def demo_blueprint() -> rrb.Blueprint:
    """A demonstration: 3D scene (camera, hand, objects) beside the rgb / depth / seg images."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="demo 3D", origin="demo"),
            _camera_views("demo/camera", "camera"),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


def learn_blueprint() -> rrb.Blueprint:
    """``vil-app learn``: the demo, MIMO reconstruction/descriptors, grasp learning and metrics."""
    return rrb.Blueprint(
        rrb.Tabs(
            rrb.Horizontal(
                rrb.Spatial3DView(name="demo 3D", origin="demo"),
                _camera_views("demo/camera", "camera"),
                column_shares=[3, 2],
                name="demonstration",
            ),
            rrb.Spatial3DView(name="MIMO", origin="mimo"),
            rrb.Horizontal(
                rrb.Spatial3DView(name="grasping", origin="grasping"),
                rrb.Spatial3DView(name="simulation", origin="sim"),
                name="grasps",
            ),
            rrb.TimeSeriesView(name="metrics", origin="metrics"),
        ),
        rrb.TimePanel(state="expanded"),
    )


def execute_blueprint() -> rrb.Blueprint:
    """``vil-app execute``: the robot's world and head camera, grasp and placement reasoning."""
    return rrb.Blueprint(
        rrb.Tabs(
            rrb.Horizontal(
                rrb.Spatial3DView(name="world", origin="execute"),
                _camera_views("execute/head_camera", "head camera"),
                column_shares=[3, 2],
                name="execution",
            ),
            rrb.Spatial3DView(name="MIMO", origin="mimo"),
            rrb.Spatial3DView(name="grasping", origin="grasping"),
            rrb.Spatial3DView(name="simulation", origin="sim"),
            rrb.TimeSeriesView(name="metrics", origin="metrics"),
        ),
        rrb.TimePanel(state="expanded"),
    )


def mesh_blueprint() -> rrb.Blueprint:
    """A single 3D view of everything (mesh inspection, benchmarks)."""
    return rrb.Blueprint(rrb.Spatial3DView(name="3D", origin="/"))


BLUEPRINTS: dict[str, Callable[[], rrb.Blueprint]] = {
    "demo": demo_blueprint,
    "learn": learn_blueprint,
    "execute": execute_blueprint,
    "mesh": mesh_blueprint,
}


def get_blueprint(name: str) -> rrb.Blueprint:
    if name not in BLUEPRINTS:
        raise VilError(f"unknown viewer layout {name!r}; known: {', '.join(BLUEPRINTS)}")
    return BLUEPRINTS[name]()


def send_blueprint(rec: rr.RecordingStream, name: str) -> None:
    """Make layout ``name`` the recording's default (and active) blueprint."""
    rec.send_blueprint(get_blueprint(name), make_active=True, make_default=True)
