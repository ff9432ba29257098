"""Rerun plumbing shared by every stage: one recording stream per command run, passed explicitly.

Entity paths by stage (DESIGN.md): ``demo/...``, ``mimo/...``, ``grasping/...``, ``sim/...``,
``execute/...``. Timelines: ``frame`` (demo frames), ``sim_time`` (seconds), ``stage``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import trimesh

TIMELINE_FRAME = "frame"
TIMELINE_SIM = "sim_time"
TIMELINE_STAGE = "stage"


def open_recording(application_id: str, path: str | Path) -> rr.RecordingStream:
    """A new recording stream that writes to ``path`` (an ``.rrd`` file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id)
    rec.save(str(path))
    return rec


def close_recording(rec: rr.RecordingStream) -> None:
    """Flush and finish the file (writes the footer that readers need)."""
    rec.flush()
    rec.disconnect()


def log_mesh(
    rec: rr.RecordingStream,
    entity: str,
    mesh: trimesh.Trimesh,
    color: tuple[int, int, int] | np.ndarray = (180, 180, 180),
    static: bool = True,
) -> None:
    """Log a triangle mesh (in its entity's frame) with vertex normals and one colour."""
    rec.log(
        entity,
        rr.Mesh3D(
            vertex_positions=np.asarray(mesh.vertices, dtype=np.float32),
            triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
            vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float32),
            albedo_factor=np.asarray(color, dtype=np.uint8),
        ),
        static=static,
    )


def log_pose(
    rec: rr.RecordingStream, entity: str, T_parent_child: np.ndarray, static: bool = False
) -> None:
    """Log a rigid transform from the entity's frame to its parent's."""
    T = np.asarray(T_parent_child, dtype=np.float64)
    rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=static)


def log_points(
    rec: rr.RecordingStream,
    entity: str,
    points: np.ndarray,
    colors: np.ndarray | tuple[int, int, int] | None = None,
    radii: float = 0.002,
    static: bool = False,
) -> None:
    rec.log(
        entity,
        rr.Points3D(np.asarray(points, dtype=np.float32), colors=colors, radii=radii),
        static=static,
    )


def read_entity_paths(path: str | Path) -> set[str]:
    """All entity paths stored in an ``.rrd`` file (used by tests to check what was logged)."""
    import rerun.chunk as rc

    return {str(c.entity_path) for c in rc.RrdReader(str(path)).stream()}


def read_points(path: str | Path, entity: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each ``Points3D`` row logged at ``entity`` in an ``.rrd`` file, in file order, as
    ((N, 3) positions, (N, 3) uint8 RGB colours); for tests that check what a recording shows."""
    import rerun.chunk as rc

    rows: list[tuple[np.ndarray, np.ndarray]] = []
    for c in rc.RrdReader(str(path)).stream():
        if str(c.entity_path) != entity:
            continue
        batch = c.to_record_batch()
        if "Points3D:positions" not in batch.schema.names:
            continue
        colours = batch.column("Points3D:colors").to_pylist() if "Points3D:colors" in batch.schema.names else None
        for i, pos in enumerate(batch.column("Points3D:positions").to_pylist()):
            packed = np.asarray(colours[i] if colours and colours[i] else [], dtype=np.uint32)
            rgb = np.stack([(packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255], axis=-1).astype(np.uint8)
            rows.append((np.asarray(pos, dtype=np.float64).reshape(-1, 3), rgb.reshape(-1, 3)))
    return rows


def read_texts(path: str | Path, entity: str) -> list[str]:
    """Each ``TextLog`` text logged at ``entity`` in an ``.rrd`` file, in file order (for tests)."""
    import rerun.chunk as rc

    texts: list[str] = []
    for c in rc.RrdReader(str(path)).stream():
        if str(c.entity_path) != entity:
            continue
        batch = c.to_record_batch()
        if "TextLog:text" in batch.schema.names:
            texts += [str(t[0]) if isinstance(t, list) else str(t) for t in batch.column("TextLog:text").to_pylist()]
    return texts


def set_frame(rec: rr.RecordingStream, index: int) -> None:
    """Set the ``frame`` timeline (demo frame index) for what is logged next."""
    rec.set_time(TIMELINE_FRAME, sequence=int(index))


def set_sim_time(rec: rr.RecordingStream, seconds: float) -> None:
    """Set the ``sim_time`` timeline (seconds) for what is logged next."""
    rec.set_time(TIMELINE_SIM, duration=float(seconds))


def set_stage(rec: rr.RecordingStream, index: int) -> None:
    """Set the ``stage`` timeline (pipeline stage number) for what is logged next."""
    rec.set_time(TIMELINE_STAGE, sequence=int(index))


def log_scalar(rec: rr.RecordingStream, entity: str, value: float) -> None:
    """Log one scalar sample (e.g. a loss under ``metrics/...``) at the current time."""
    rec.log(entity, rr.Scalars(float(value)))
