"""``vil-app mesh inspect FILE`` (import + repair a mesh, show the result) and ``vil-app mesh
sample`` (export a procedural instance)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from vil_app.objects.mesh_import import MeshImport

PART_COLOURS: dict[str, tuple[int, int, int]] = {
    "handle": (230, 80, 40), "rim": (40, 160, 230), "body": (170, 170, 170), "base": (120, 90, 60),
    "wall": (170, 170, 170), "floor": (120, 90, 60), "cap": (220, 40, 160), "neck": (240, 200, 30),
    "shoulder": (60, 200, 90), "object": (170, 170, 170), "none": (0, 0, 0),
}


def write_inspection(imp: MeshImport, out_dir: Path) -> dict[str, Path]:
    """Write ``mesh_inspect.rrd`` (the input beside the repaired mesh, the canonical frame axes,
    keypoints, surface points coloured by part), the repaired mesh as PLY and the report as
    ``mesh_report.json`` into ``out_dir``; return their paths."""
    import dataclasses
    import json

    import numpy as np
    import rerun as rr

    from vil_app.io import atomic_write_bytes, atomic_write_text
    from vil_app.viz.blueprint import send_blueprint
    from vil_app.viz.core import close_recording, log_mesh, log_pose, open_recording
    from vil_app.viz.rgbd import log_frames

    out_dir.mkdir(parents=True, exist_ok=True)
    inst = imp.instance
    rrd = out_dir / "mesh_inspect.rrd"
    ply = out_dir / f"{inst.name}_repaired.ply"
    atomic_write_bytes(ply, inst.mesh.export(file_type="ply"))
    report = out_dir / "mesh_report.json"
    data = dataclasses.asdict(imp.report) | {
        "keypoints": {k: [float(x) for x in v] for k, v in inst.keypoints.items()}}
    atomic_write_text(report, json.dumps(data, indent=2))

    rec = open_recording("vil-app mesh inspect", rrd)
    try:
        send_blueprint(rec, "mesh")
        # the input beside the result (shifted along -x by 1.3 object widths), same orientation
        shift = np.eye(4)
        shift[0, 3] = -1.3 * float(max(inst.mesh.extents[0], imp.raw.extents[0]))
        log_pose(rec, "mesh/raw", shift, static=True)
        log_mesh(rec, "mesh/raw", imp.raw, color=(230, 120, 60))
        log_mesh(rec, "mesh/repaired", inst.mesh, color=(120, 170, 230))
        log_frames(rec, "mesh/canonical_frame", np.eye(4)[None], length=0.05, radius=0.0015, static=True)
        names = sorted(inst.keypoints)
        rec.log("mesh/keypoints", rr.Points3D(np.stack([inst.keypoints[n] for n in names]).astype(np.float32),
                                              labels=names, radii=0.003, colors=(250, 30, 30)), static=True)
        pts = np.asarray(inst.mesh.sample(3000, seed=0))
        labels = inst.part_labels(pts)
        colours = np.array([PART_COLOURS.get(str(lab), (255, 255, 255)) for lab in labels], dtype=np.uint8)
        rec.log("mesh/parts", rr.Points3D(pts.astype(np.float32), colors=colours, radii=0.001), static=True)
    finally:
        close_recording(rec)
    return {"rrd": rrd, "ply": ply, "report": report}


def register(app: typer.Typer) -> None:
    mesh_app = typer.Typer(help="Import, repair and inspect meshes; export procedural objects.",
                           no_args_is_help=True)
    app.add_typer(mesh_app, name="mesh")

    @mesh_app.command("inspect")
    def inspect(
        file: Path = typer.Argument(..., help="Mesh file (OBJ, STL, PLY, GLB/glTF, OFF)."),
        category: str = typer.Option(None, help="Object category (mug, bowl, bottle, container) for "
                                     "canonical heading, keypoints and part labels."),
        up_axis: str = typer.Option(None, "--up-axis", help="The file's up axis: x, -x, y, -y, z, -z "
                                    "(default: y for glTF/GLB, z otherwise)."),
        scale: str = typer.Option("auto", help="File units to metres (number), or 'auto' to guess."),
        resolution: int = typer.Option(64, help="Voxels along the longest side for the repair remesh."),
        out: Path = typer.Option(Path("mesh_inspect"), help="Output directory for the recording and mesh."),
    ) -> None:
        """Repair a mesh into one watertight body in its canonical frame.

        Prints what was done and writes OUT/mesh_inspect.rrd (input beside the repaired mesh,
        canonical frame, keypoints, parts) and the repaired mesh as PLY.
        """
        from rich.console import Console
        from rich.table import Table

        from vil_app.errors import VilError
        from vil_app.objects.mesh_import import import_mesh

        try:
            scale_value: float | str = float(scale)
        except ValueError:
            scale_value = scale
        if resolution < 16 or resolution > 256:
            raise VilError(f"--resolution must be within 16..256, got {resolution}")
        imp = import_mesh(file, category=category, up_axis=up_axis, scale=scale_value, resolution=resolution)
        paths = write_inspection(imp, out)
        table = Table(title=f"mesh repair: {file.name}")
        table.add_column("what")
        table.add_column("value")
        for k, v in imp.report.rows():
            table.add_row(k, v)
        for k, v in sorted(imp.instance.keypoints.items()):
            table.add_row(f"keypoint {k}", "(" + ", ".join(f"{x:.4f}" for x in v) + ")")
        console = Console()
        console.print(table)
        console.print(f"repaired mesh: {paths['ply']}  report: {paths['report']}")
        console.print(f"recording: {paths['rrd']}  (open with: vil-app view {paths['rrd']})")

    @mesh_app.command("sample")
    def sample(
        category: str = typer.Option(..., help="Object category (mug, bowl, bottle, container)."),
        split: str = typer.Option("train", help="train, test or ood."),
        index: int = typer.Option(0, help="Instance number within the split."),
        canonical: bool = typer.Option(False, help="Export the canonical (mean-parameter) instance."),
        out: Path = typer.Option(..., help="Output mesh file (.ply, .obj, .stl, .glb)."),
    ) -> None:
        """Export one procedural object instance as a mesh file."""
        from rich.console import Console
        from rich.table import Table

        from vil_app.errors import VilError
        from vil_app.io import atomic_write_bytes
        from vil_app.objects import get_category

        cat = get_category(category)
        inst = cat.canonical() if canonical else cat.sample(split, index)
        fmt = out.suffix.lower().lstrip(".")
        if fmt not in ("ply", "obj", "stl", "glb", "off"):
            raise VilError(f"--out must end in .ply, .obj, .stl, .glb or .off, got {out.name!r}")
        data = inst.mesh.export(file_type=fmt)
        atomic_write_bytes(out, data if isinstance(data, bytes) else data.encode())
        table = Table(title=f"{inst.name}: {len(inst.mesh.faces)} faces, "
                      f"extents {tuple(round(float(x), 4) for x in inst.mesh.extents)} m")
        table.add_column("name")
        table.add_column("value")
        for k, v in inst.params.items():
            table.add_row(k, f"{v:.4g}")
        for k, v in sorted(inst.keypoints.items()):
            table.add_row(f"keypoint {k}", "(" + ", ".join(f"{x:.4f}" for x in v) + ")")
        Console().print(table)
        Console().print(f"written: {out}")
