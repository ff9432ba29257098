"""Demonstrations: the demo directory format (read lazily, validate, write) and synthetic human
demonstrations (``vil_app.demo.synth``, imported on demand: it pulls in the renderer)."""

from vil_app.demo.format import (
    CameraSpec,
    Demo,
    DemoFrame,
    DemoProblem,
    HandKeypoints,
    TaskSpec,
    load_demo,
    validate_demo,
    write_camera,
    write_frame,
    write_task,
)

__all__ = ["CameraSpec", "Demo", "DemoFrame", "DemoProblem", "HandKeypoints", "TaskSpec", "load_demo",
           "validate_demo", "write_camera", "write_frame", "write_task"]
