"""Bring your own mesh: load OBJ/STL/PLY/GLB as found on the web, repair it into one watertight
body and move it into a category's canonical frame.

Repair (``repair_mesh``): an input that is already one closed, consistently oriented body is
kept (only decimated when too heavy). Anything else is remeshed volumetrically:

1. a voxel grid around the mesh (``resolution`` voxels along the longest side);
2. inside/outside of every grid point by ray-parity *majority voting* over many directions
   (Open3D ``compute_occupancy``), evaluated per connected body and OR-ed: parity needs no
   face orientation (flipped normals do not matter), voting over directions tolerates holes,
   and OR-ing per body makes overlapping bodies one union instead of cancelling each other out;
3. an open body (boundary edges) is either a closed shape with holes or a one-sided sheet (a
   cup modelled as a single surface): the space farther than ``hole_voxels`` from it is flooded
   from outside; if that flood reaches into its parity "inside", its openings are wide and it
   gets a wall of 2 x ``shell_voxels`` voxels instead of being filled; else each hole's rim is
   closed with a fan of triangles to its centroid before the parity test (rays through an open
   hole would otherwise claim points on both sides of it);
4. the exact unsigned distance to the input (Open3D BVH), signed by that occupancy, gives a
   signed distance field whose zero level set (marching cubes, scikit-image) lies on the input
   surface to sub-voxel accuracy and is closed by construction (the grid border is outside);
5. the largest resulting body is kept (others are reported as dropped) and decimated with
   manifold3d's ``simplify``, which keeps the mesh a closed 2-manifold.

We chose this over a generalized winding number because the winding number needs consistently
oriented faces (web meshes often have flipped ones) and an extra dependency; the voxel remesh
needs neither and its error is bounded by the voxel size, reported as ``surface_error_max_mm``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.objects.base import CATEGORIES, ObjectInstance

if TYPE_CHECKING:
    import open3d as o3d

SUPPORTED_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
UP_AXES = ("x", "-x", "y", "-y", "z", "-z")
MIN_SIZE_M, MAX_SIZE_M = 0.01, 2.0
"""Largest extent an object may have after scaling (metres) -- a sanity check on units."""
MAX_SEPARATE_BODIES = 64
"""Bodies whose inside is tested one by one; smaller ones beyond that are tested as one."""
_UNIT_GUESSES = ((1.0, "metres"), (0.001, "millimetres"), (0.01, "centimetres"), (0.0254, "inches"))


@dataclass(frozen=True)
class RepairReport:
    """What ``load_object_mesh`` did to a file."""

    source: str
    geometries: int  # meshes in the file (a scene may hold several)
    faces_in: int
    vertices_in: int
    bodies_in: int  # connected bodies before repair
    boundary_loops_in: int  # holes: closed loops of boundary edges
    watertight_in: bool
    winding_consistent_in: bool
    remeshed: bool
    voxel_size_m: float  # 0 when not remeshed
    bodies_merged: int  # bodies that ended up in the one output body
    bodies_dropped: int  # separate leftovers discarded (smaller than the kept body)
    dropped_volume_fraction: float
    holes_closed: int
    watertight_out: bool
    faces_out: int
    vertices_out: int
    surface_error_mean_mm: float  # distance of the output surface (vertices + samples) to the input
    surface_error_max_mm: float
    up_axis: str
    scale: float
    scale_reason: str
    extents_m: tuple[float, float, float]
    yaw_deg: float  # rotation about +z applied to reach the category's canonical heading
    notes: tuple[str, ...] = field(default_factory=tuple)

    def rows(self) -> list[tuple[str, str]]:
        """(field, value) pairs for printing."""
        out = []
        for k, v in self.__dict__.items():
            if isinstance(v, float):
                v = f"{v:.4g}"
            elif isinstance(v, tuple) and v and isinstance(v[0], float):
                v = "(" + ", ".join(f"{x:.4g}" for x in v) + ")"
            elif isinstance(v, tuple):
                v = "; ".join(v) or "-"
            out.append((k, str(v)))
        return out


@dataclass(frozen=True)
class RepairResult:
    mesh: trimesh.Trimesh
    remeshed: bool
    voxel_size: float
    bodies_merged: int
    bodies_dropped: int
    dropped_volume_fraction: float
    notes: tuple[str, ...]


# -- loading ----------------------------------------------------------------------------------
def read_mesh_file(path: str | Path) -> tuple[trimesh.Trimesh, int]:
    """All triangles of a mesh file (scene graph transforms applied) and the number of meshes."""
    path = Path(path)
    if not path.is_file():
        raise VilError(f"mesh file {path} does not exist")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise VilError(f"{path.name}: unsupported mesh format {path.suffix!r}; "
                       f"use one of {', '.join(SUPPORTED_SUFFIXES)}")
    if path.stat().st_size == 0:
        raise VilError(f"mesh file {path} is empty")
    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        geoms = scene.dump(concatenate=False) if isinstance(scene, trimesh.Scene) else [scene]
    except Exception as e:
        raise VilError(f"could not read mesh file {path}: {type(e).__name__}: {e}. "
                       "Check that it is a valid OBJ/STL/PLY/GLB file.") from e
    meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if not meshes:
        raise VilError(f"{path} holds no triangles (a point cloud or an empty scene?); "
                       "export the object as a triangle mesh")
    mesh = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
    return trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
                           process=False), len(meshes)


def clean_mesh(mesh: trimesh.Trimesh, source: str) -> trimesh.Trimesh:
    """Drop non-finite vertices, degenerate and duplicate faces; merge coincident vertices."""
    v, f = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise VilError(f"{source}: faces index vertices that do not exist; the file is corrupt")
    finite = np.all(np.isfinite(v), axis=1)
    f = f[np.all(finite[f], axis=1)]
    m = trimesh.Trimesh(v, f, process=False)
    m.merge_vertices(digits_vertex=9)
    m.update_faces(m.nondegenerate_faces(height=1e-12))
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if len(m.faces) == 0 or m.area <= 0:
        raise VilError(f"{source}: no usable triangles (all degenerate or non-finite)")
    ext = m.extents
    if ext.max() <= 0 or ext.min() <= 1e-6 * ext.max():
        raise VilError(f"{source}: the mesh is flat (extents {ext.tolist()}); a graspable object "
                       "needs a volume")
    return m


def boundary_loops(mesh: trimesh.Trimesh) -> int:
    """Number of closed loops of boundary edges (edges used by one face)."""
    edges = np.sort(mesh.edges, axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = uniq[counts == 1]
    if len(boundary) == 0:
        return 0
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    n = len(mesh.vertices)
    g = sp.coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    return len(np.unique(comp[np.unique(boundary)]))


def cap_boundary_loops(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` plus, for every connected set of boundary edges (a hole's rim), a fan of
    triangles from each of its edges to its centroid: a rough patch that closes the hole."""
    edges = np.sort(mesh.edges, axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = uniq[counts == 1]
    if len(boundary) == 0:
        return mesh
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    n = len(mesh.vertices)
    g = sp.coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    edge_comp = comp[boundary[:, 0]]
    loops, inverse = np.unique(edge_comp, return_inverse=True)
    centroids = np.stack([mesh.vertices[np.unique(boundary[inverse == k])].mean(0) for k in range(len(loops))])
    verts = np.concatenate([mesh.vertices, centroids])
    fans = np.stack([boundary[:, 0], boundary[:, 1], n + inverse], axis=1)
    return trimesh.Trimesh(verts, np.concatenate([mesh.faces, fans]), process=False)


def up_rotation(up_axis: str) -> np.ndarray:
    """3x3 rotation taking the file's ``up_axis`` to +z (right-handed)."""
    if up_axis not in UP_AXES:
        raise VilError(f"unknown up axis {up_axis!r}; use one of {', '.join(UP_AXES)}")
    return {
        "z": np.eye(3),
        "-z": np.diag([1.0, -1.0, -1.0]),
        "y": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
        "-y": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),
        "x": np.array([[0, 0, -1.0], [0, 1.0, 0], [1.0, 0, 0]]),
        "-x": np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]]),
    }[up_axis]


def choose_scale(extent: float, scale: float | str, source: str) -> tuple[float, str]:
    """The scale to metres and why. ``"auto"`` keeps metres when the size is plausible, else
    tries millimetres, centimetres, inches; a number is used as given. Either way the result
    must be a plausible object size."""
    if isinstance(scale, str):
        if scale != "auto":
            raise VilError(f"scale must be a number or 'auto', got {scale!r}")
        if MIN_SIZE_M <= extent <= MAX_SIZE_M:
            return 1.0, f"auto: largest extent {extent:.4g} read as metres"
        for s, unit in _UNIT_GUESSES[1:]:
            if 0.02 <= extent * s <= 1.0:
                return s, f"auto: largest extent {extent:.4g} read as {unit}"
        raise VilError(f"{source}: largest extent {extent:.4g} is no plausible object size in metres, "
                       "millimetres, centimetres or inches; pass an explicit --scale")
    s = float(scale)
    if not np.isfinite(s) or s <= 0:
        raise VilError(f"scale must be positive, got {scale}")
    size = extent * s
    if not MIN_SIZE_M <= size <= MAX_SIZE_M:
        raise VilError(f"{source}: after scale {s:g} the object is {size:.4g} m large; objects must be "
                       f"{MIN_SIZE_M}-{MAX_SIZE_M} m. Pass the right --scale (e.g. 0.001 for mm) or 'auto'")
    return s, "given"


# -- repair -----------------------------------------------------------------------------------
def _o3d_scene(mesh: trimesh.Trimesh) -> o3d.t.geometry.RaycastingScene:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene


def narrow_band_distance(scene: o3d.t.geometry.RaycastingScene, grid: np.ndarray, pitch: float,
                         band: float = 3.0) -> np.ndarray:
    """Unsigned distance on a regular grid (X, Y, Z, 3), exact within ``band`` voxels of the
    surface and a lower bound (> ``band`` voxels) beyond: the exact query is slow far from the
    surface, and only the band matters for the zero level set and the flood fill."""
    import open3d as o3d

    step = 4
    coarse = np.ascontiguousarray(grid[::step, ::step, ::step])
    d_coarse = scene.compute_distance(o3d.core.Tensor(coarse)).numpy()
    near_idx = [np.minimum(np.rint(np.arange(n) / step).astype(int), m - 1)
                for n, m in zip(grid.shape[:3], d_coarse.shape, strict=True)]
    lower = d_coarse[np.ix_(*near_idx)] - np.sqrt(3.0) * 0.5 * step * pitch  # 1-Lipschitz bound
    out = lower.astype(np.float32)
    need = lower <= band * pitch
    if np.any(need):
        out[need] = scene.compute_distance(o3d.core.Tensor(np.ascontiguousarray(grid[need]))).numpy()
    return out


def _is_clean_body(mesh: trimesh.Trimesh) -> bool:
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.body_count == 1)


def _decimate(mesh: trimesh.Trimesh, max_faces: int, tolerance: float) -> trimesh.Trimesh:
    """Fewer faces while staying a closed 2-manifold (manifold3d ``simplify``)."""
    from vil_app.objects.procedural import manifold_to_trimesh, trimesh_to_manifold

    if len(mesh.faces) <= max_faces:
        return mesh
    man = trimesh_to_manifold(mesh)
    tol = tolerance
    for _ in range(40):  # the tolerance grows geometrically, so the face budget is always met
        simp = man.simplify(tol)
        if simp.num_tri() <= max_faces:
            return manifold_to_trimesh(simp)
        tol *= 1.6
    return manifold_to_trimesh(simp)


def repair_mesh(mesh: trimesh.Trimesh, *, resolution: int = 64, shell_voxels: float = 1.0,
                max_faces: int = 5000, occupancy_rays: int = 5,
                hole_voxels: float = 2.0) -> RepairResult:
    """One closed, outward-oriented body from ``mesh`` (see the module doc for the method)."""
    notes: list[str] = []
    if _is_clean_body(mesh):
        m = mesh.copy()
        if m.volume < 0:
            m.invert()
        try:
            out = _decimate(m, max_faces, 1e-4 * float(m.extents.max()))
            return RepairResult(out, False, 0.0, 1, 0, 0.0, ("input was one closed body: kept",))
        except ValueError:  # closed by its edges but not a 2-manifold (e.g. pinched vertices)
            notes.append("input closed but not a 2-manifold: remeshed")

    from scipy import ndimage
    from skimage.measure import marching_cubes

    ext = float(mesh.extents.max())
    pitch = ext / resolution
    pad = 4
    lo = mesh.bounds[0] - pad * pitch
    dims = np.ceil((mesh.bounds[1] - mesh.bounds[0]) / pitch).astype(int) + 2 * pad + 1
    axes = [lo[i] + pitch * np.arange(dims[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).astype(np.float32)

    import open3d as o3d

    udf = narrow_band_distance(_o3d_scene(mesh), grid, pitch)
    inside = np.zeros(dims, dtype=bool)
    shell = np.full(dims, np.inf, dtype=np.float32)  # union of the shells: min of their SDFs
    bodies = sorted(mesh.split(only_watertight=False), key=lambda b: -b.area)
    if len(bodies) > MAX_SEPARATE_BODIES:  # e.g. hundreds of small bits: test the small ones together
        bodies = bodies[:MAX_SEPARATE_BODIES - 1] + [trimesh.util.concatenate(bodies[MAX_SEPARATE_BODIES - 1:])]
    shelled = 0
    for body in bodies:
        # Only grid points inside this body's box (plus a margin) can be inside it.
        i0 = np.clip(np.floor((body.bounds[0] - lo) / pitch).astype(int) - 3, 0, dims - 1)
        i1 = np.clip(np.ceil((body.bounds[1] - lo) / pitch).astype(int) + 4, 1, dims)
        box = (slice(i0[0], i1[0]), slice(i0[1], i1[1]), slice(i0[2], i1[2]))
        sub = o3d.core.Tensor(np.ascontiguousarray(grid[box]))
        scene = _o3d_scene(body)
        occ = scene.compute_occupancy(sub, nsamples=occupancy_rays).numpy().astype(bool)
        if body.is_watertight:
            inside[box] |= occ
            continue
        # An open body: are its openings small holes (fill them: keep the parity inside) or is
        # it a one-sided sheet such as a cup modelled as one surface (give it a wall)? Flood the
        # space farther than ``hole_voxels`` from it in from the box border: if that reaches a
        # good part of the parity "inside", the openings are wide and the inside is not solid.
        d_body = udf[box] if len(bodies) == 1 else narrow_band_distance(scene, grid[box], pitch)
        lab, _ = ndimage.label(d_body >= hole_voxels * pitch)
        faces = [lab[0], lab[-1], lab[:, 0], lab[:, -1], lab[:, :, 0], lab[:, :, -1]]
        border = np.unique(np.concatenate([f.ravel() for f in faces]))
        reached = np.isin(lab, border[border > 0])
        if occ.sum() > 0 and (occ & reached).sum() <= 0.25 * occ.sum():
            # Small holes: close every loop of boundary edges with a fan to its centroid first,
            # else rays through a hole make parity claim points on both sides of it.
            capped = cap_boundary_loops(body)
            inside[box] |= _o3d_scene(capped).compute_occupancy(sub, nsamples=occupancy_rays).numpy().astype(bool)
        else:
            shelled += 1
            shell[box] = np.minimum(shell[box], d_body - shell_voxels * pitch)
    if shelled:
        notes.append(f"{shelled} one-sided open bodies (wide openings) given a wall of "
                     f"{2e3 * shell_voxels * pitch:.2g} mm")
    sdf = np.minimum(np.where(inside, -udf, udf), shell)
    # exact zeros (grid points on a face) would put several marching-cubes vertices on one spot
    tiny = np.abs(sdf) < 1e-3 * pitch
    sdf[tiny] = np.where(inside[tiny], -1e-3, 1e-3) * pitch
    if not np.any(sdf < 0):
        raise VilError("the mesh encloses no volume even after repair; it may be a single flat or "
                       "open surface far larger than its thickness -- export a solid model")
    verts, faces, _, _ = marching_cubes(sdf, level=0.0, spacing=(pitch, pitch, pitch))
    rm = trimesh.Trimesh(verts + lo, faces, process=True)
    if rm.volume < 0:
        rm.invert()
    parts = rm.split(only_watertight=False)
    vols = np.array([abs(p.volume) for p in parts])
    keep = int(np.argmax(vols))
    out = parts[keep]
    dropped = len(parts) - 1
    frac = float(vols.sum() - vols[keep]) / float(vols.sum()) if vols.sum() > 0 else 0.0
    if dropped and frac > 1e-6:
        notes.append(f"dropped {dropped} separate pieces or inner voids ({100 * frac:.2g} % of the volume)")
    # input bodies that touch the kept body (their surface is within 2 voxels of it)
    kept_scene = _o3d_scene(out)
    merged = 0
    for body in bodies:
        probe = body.vertices if len(body.vertices) <= 2000 else body.vertices[
            np.random.default_rng(0).choice(len(body.vertices), 2000, replace=False)]
        d = kept_scene.compute_distance(o3d.core.Tensor(np.asarray(probe, np.float32))).numpy()
        merged += int(np.median(d) < 2 * pitch)
    try:
        out = _decimate(out, max_faces, 0.25 * pitch)
    except ValueError as e:
        raise VilError(f"repair failed: the remeshed surface is not a 2-manifold ({e}); try another "
                       "--resolution or clean the mesh in a mesh editor") from e
    if not _is_clean_body(out):
        raise VilError("repair failed to produce one closed body (the input may be badly broken); "
                       "try a higher resolution or clean the mesh in a mesh editor")
    return RepairResult(out, True, pitch, max(merged, 1), dropped, frac, tuple(notes))


# -- canonical frame --------------------------------------------------------------------------
def _base_centre_xy(mesh: trimesh.Trimesh) -> np.ndarray:
    v = mesh.vertices
    z0, h = v[:, 2].min(), float(mesh.extents[2])
    slab = v[v[:, 2] <= z0 + max(0.002, 0.03 * h)]
    return 0.5 * (slab[:, :2].min(0) + slab[:, :2].max(0))


def _heading_yaw(mesh: trimesh.Trimesh, category: str | None) -> float:
    """Yaw (rad) that brings the category's heading to canonical: a mug's handle (the part that
    sticks out farthest from the axis at mid height) to +x; a container's long side to x."""
    v = mesh.vertices
    if category == "mug":
        h = float(mesh.extents[2])
        mid = v[(v[:, 2] > 0.2 * h) & (v[:, 2] < 0.8 * h)]
        far = mid[np.argmax(np.linalg.norm(mid[:, :2], axis=1))]
        return -float(np.arctan2(far[1], far[0]))
    if category == "container":
        xy = v[:, :2] - v[:, :2].mean(0)
        w, vec = np.linalg.eigh(xy.T @ xy)
        major = vec[:, np.argmax(w)]
        return -float(np.arctan2(major[1], major[0]))
    return 0.0


def geometric_keypoints(mesh: trimesh.Trimesh, category: str | None) -> dict[str, np.ndarray]:
    """Keypoints computable from geometry alone: base centre, top, and rim points at +/-x."""
    import open3d as o3d

    scene = _o3d_scene(mesh)
    zmax = float(mesh.bounds[1, 2])
    rays = np.array([[0, 0, -0.05, 0, 0, 1], [0, 0, zmax + 0.05, 0, 0, -1]], np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    base = np.array([0.0, 0.0, -0.05 + t[0]]) if np.isfinite(t[0]) else np.zeros(3)
    top = np.array([0.0, 0.0, zmax + 0.05 - t[1]]) if np.isfinite(t[1]) else mesh.vertices[np.argmax(mesh.vertices[:, 2])]
    kp = {"base_centre": base}
    if top[2] > 0.9 * zmax:  # the axis meets a top surface (not e.g. the inside floor of a cup)
        kp["top"] = top
    if category in ("mug", "bowl", "container"):
        v = mesh.vertices
        top_v = v[v[:, 2] > zmax - max(0.002, 0.01 * zmax)]
        px = top_v[np.argmax(top_v[:, 0] - np.abs(top_v[:, 1]))]
        nx = top_v[np.argmax(-top_v[:, 0] - np.abs(top_v[:, 1]))]
        names = ("rim_near_handle", "rim_opposite_handle") if category == "mug" else ("rim_px", "rim_nx")
        kp[names[0]], kp[names[1]] = px, nx
    if category == "bottle":
        kp["cap_top"] = top
    return kp


@dataclass(frozen=True)
class MeshImport:
    """An imported object, what was done to it, and the unrepaired input in the same frame."""

    instance: ObjectInstance
    report: RepairReport
    raw: trimesh.Trimesh


def load_object_mesh(path: str | Path, category: str | None = None, up_axis: str | None = None,
                     scale: float | str = "auto", *, resolution: int = 64, max_faces: int = 5000,
                     name: str | None = None) -> tuple[ObjectInstance, RepairReport]:
    """Load a user's mesh file, repair it into one watertight body, put it in the canonical frame.
    (See ``import_mesh`` for the arguments.)"""
    imp = import_mesh(path, category, up_axis, scale, resolution=resolution, max_faces=max_faces, name=name)
    return imp.instance, imp.report


def import_mesh(path: str | Path, category: str | None = None, up_axis: str | None = None,
                scale: float | str = "auto", *, resolution: int = 64, max_faces: int = 5000,
                name: str | None = None) -> MeshImport:
    """Load a user's mesh file, repair it into one watertight body, put it in the canonical frame.

    ``up_axis`` is the file's up direction (``x``/``-x``/``y``/``-y``/``z``/``-z``; default ``y``
    for glTF/GLB, whose convention is +y up, else ``z``). ``scale`` multiplies the file's units
    into metres (``"auto"``: guess metres/mm/cm/inches from the size). The result sits upright
    along +z with its origin at the centre of its base; a mug is turned so that its handle
    points to +x and a container so that its long side lies along x.
    """
    path = Path(path)
    if category is not None and category not in CATEGORIES:
        raise VilError(f"unknown object category {category!r}; known: {', '.join(CATEGORIES.names())}")
    if up_axis is None:
        up_axis = "y" if path.suffix.lower() in (".glb", ".gltf") else "z"
    raw, n_geoms = read_mesh_file(path)
    src = path.name
    faces_in, verts_in = len(raw.faces), len(raw.vertices)
    mesh = clean_mesh(raw, src)
    bodies_in = int(mesh.body_count)
    loops_in = boundary_loops(mesh)
    wt_in, wc_in = bool(mesh.is_watertight), bool(mesh.is_winding_consistent)

    mesh.apply_transform(_rot4(up_rotation(up_axis)))
    s, why = choose_scale(float(mesh.extents.max()), scale, src)
    mesh.apply_scale(s)
    original = mesh.copy()

    res = repair_mesh(mesh, resolution=resolution, max_faces=max_faces)
    out = res.mesh
    c = _base_centre_xy(out)
    shift = np.array([-c[0], -c[1], -out.bounds[0, 2]])
    out.apply_translation(shift)
    original.apply_translation(shift)
    yaw = _heading_yaw(out, category)
    if yaw:
        rz = _rot4(np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]]))
        out.apply_transform(rz)
        original.apply_transform(rz)
        c = _base_centre_xy(out)
        out.apply_translation([-c[0], -c[1], 0.0])
        original.apply_translation([-c[0], -c[1], 0.0])

    import open3d as o3d

    # how far the result strays from the input: its vertices and surface samples (faces too, so
    # decimation's chords count); removed inner or dropped geometry is not counted
    probe = np.concatenate([out.vertices, out.sample(4000, seed=0)]).astype(np.float32)
    err = _o3d_scene(original).compute_distance(o3d.core.Tensor(probe)).numpy()
    kp = geometric_keypoints(out, category)
    part_names = CATEGORIES.get(category).PART_NAMES if category else ("object",)
    inst = ObjectInstance(category=category or "object", name=name or path.stem, mesh=out, keypoints=kp,
                          params={}, split="imported", seed=0, part_names=tuple(part_names))
    report = RepairReport(
        source=str(path), geometries=n_geoms, faces_in=faces_in, vertices_in=verts_in,
        bodies_in=bodies_in, boundary_loops_in=loops_in, watertight_in=wt_in,
        winding_consistent_in=wc_in, remeshed=res.remeshed, voxel_size_m=res.voxel_size,
        bodies_merged=res.bodies_merged, bodies_dropped=res.bodies_dropped,
        dropped_volume_fraction=res.dropped_volume_fraction,
        holes_closed=loops_in if out.is_watertight else 0, watertight_out=bool(out.is_watertight),
        faces_out=len(out.faces), vertices_out=len(out.vertices),
        surface_error_mean_mm=float(err.mean() * 1e3), surface_error_max_mm=float(err.max() * 1e3),
        up_axis=up_axis, scale=s, scale_reason=why,
        extents_m=tuple(float(x) for x in out.extents), yaw_deg=float(np.degrees(yaw)), notes=res.notes,
    )
    return MeshImport(inst, report, original)


def _rot4(r: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = r
    return t
