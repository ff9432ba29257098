"""CPU ray-cast RGB-D renderer on Open3D's ``RaycastingScene`` (tensor API).

A frame is rendered by moving every mesh into the camera frame (``T_cam_world @ T_world_obj``),
building a fresh Embree scene from the cached triangle arrays (about a millisecond for tens of
thousands of triangles) and casting one ray per pixel from the camera centre. The ray directions
are ``((u - cx) / fx, (v - cy) / fy, 1)``, so the hit distance *is* the metric depth along the
optical axis. Colour is Lambert + ambient shading of a per-object colour or procedural texture;
there are no shadows or reflections.

Measured on the 2-core machine (table + mug + bowl + bottle, 640x576): rebuilding the scene each
frame took 24 ms CPU per frame, against 96 ms for the alternative of keeping one scene per
object and moving the rays into each object's frame (one full ray cast per object).
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import invert_T
from vil_app.rendering.camera import Intrinsics
from vil_app.rendering.noise import DepthNoise, apply_depth_noise
from vil_app.rendering.textures import Texture

_INVALID_ID = np.uint32(0xFFFFFFFF)


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One mesh in the scene. ``mesh`` is in the object frame; ``T_world_obj`` places it.

    ``texture`` (object-frame procedural colours) overrides ``color`` where given.
    ``instance_id`` is written into the segmentation image and must be >= 1 (0 = background).
    """

    name: str
    mesh: trimesh.Trimesh
    T_world_obj: np.ndarray
    color: tuple[int, int, int] = (180, 180, 180)
    texture: Texture | None = None
    instance_id: int = 1


@dataclass(frozen=True)
class Light:
    """A directional light plus ambient term. ``direction_world`` points from the surface towards
    the light; ``headlight`` adds a light along the viewing direction (keeps camera-facing
    surfaces readable whatever the light direction). ``shadows`` casts a second ray per lit
    pixel towards the light (hard shadows of the directional light; costs a second ray cast)."""

    direction_world: tuple[float, float, float] = (0.35, -0.25, 1.0)
    ambient: float = 0.30
    diffuse: float = 0.55
    headlight: float = 0.20
    shadows: bool = False
    shadow_bias_m: float = 0.002


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """One rendered frame. ``rgb`` uint8 (H, W, 3); ``depth`` float32 metres (H, W), 0 = invalid;
    ``seg`` int32 instance ids (H, W), 0 = background; ``normals`` float32 (H, W, 3) unit surface
    normals in the camera frame facing the camera (zeros where nothing was hit), if requested."""

    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray
    normals: np.ndarray | None = None


@dataclass
class _MeshEntry:
    mesh: trimesh.Trimesh  # keeps the mesh alive so its id() cannot be reused while cached
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) uint32
    faces_tensor: object  # open3d.core.Tensor of faces
    content_hash: int  # trimesh's (cached) content hash: an in-place edit invalidates the entry


@dataclass
class _RayEntry:
    dirs: np.ndarray  # (H, W, 3) float32, z = 1
    rays: object  # open3d.core.Tensor (H, W, 6)
    inv_norm: np.ndarray  # (H * W,) float32, 1 / |dir|
    dx: np.ndarray  # (H * W,) float32, x of dir
    dy: np.ndarray  # (H * W,) float32, y of dir


@functools.lru_cache(maxsize=8)
def _ray_bundle(K: Intrinsics) -> _RayEntry:
    """One ray per pixel centre from the camera origin, direction ``((u-cx)/fx, (v-cy)/fy, 1)``;
    cached per intrinsics (read-only arrays shared by all renderers)."""
    import open3d as o3d

    u = (np.arange(K.width, dtype=np.float32) - np.float32(K.cx)) / np.float32(K.fx)
    v = (np.arange(K.height, dtype=np.float32) - np.float32(K.cy)) / np.float32(K.fy)
    dirs = np.empty((K.height, K.width, 3), dtype=np.float32)
    dirs[..., 0] = u[None, :]
    dirs[..., 1] = v[:, None]
    dirs[..., 2] = 1.0
    rays = np.zeros((K.height, K.width, 6), dtype=np.float32)
    rays[..., 3:] = dirs
    entry = _RayEntry(
        dirs=dirs,
        rays=o3d.core.Tensor(rays),
        inv_norm=(1.0 / np.linalg.norm(dirs, axis=-1)).reshape(-1).astype(np.float32),
        dx=np.ascontiguousarray(dirs[..., 0].reshape(-1)),
        dy=np.ascontiguousarray(dirs[..., 1].reshape(-1)),
    )
    for arr in (entry.dirs, entry.inv_norm, entry.dx, entry.dy):
        arr.flags.writeable = False
    return entry


@dataclass
class Renderer:
    """Renders RGB-D frames; caches triangle arrays per mesh and ray bundles per intrinsics.

    ``nthreads`` = 0 lets Open3D pick. ``background`` is the colour of pixels that hit nothing.
    ``smooth_normals`` shades with interpolated vertex normals instead of face normals (slower).
    """

    background: tuple[int, int, int] = (48, 52, 58)
    nthreads: int = 0
    smooth_normals: bool = False
    max_cached_meshes: int = 256
    _meshes: OrderedDict[int, _MeshEntry] = field(default_factory=OrderedDict, repr=False)

    def _mesh_entry(self, mesh: trimesh.Trimesh) -> _MeshEntry:
        import open3d as o3d

        key = id(mesh)
        entry = self._meshes.get(key)
        content = hash(mesh)
        if entry is not None and entry.mesh is mesh and entry.content_hash == content:
            self._meshes.move_to_end(key)
            return entry
        faces = np.ascontiguousarray(mesh.faces, dtype=np.uint32)
        if len(faces) == 0:
            raise VilError("cannot render an empty mesh (no triangles); check the object's mesh")
        entry = _MeshEntry(
            mesh=mesh,
            vertices=np.ascontiguousarray(mesh.vertices, dtype=np.float32),
            faces=faces,
            faces_tensor=o3d.core.Tensor(faces),
            content_hash=content,
        )
        self._meshes[key] = entry
        while len(self._meshes) > self.max_cached_meshes:
            self._meshes.popitem(last=False)
        return entry

    def render(
        self,
        objects: list[SceneObject] | tuple[SceneObject, ...],
        intrinsics: Intrinsics,
        T_world_cam: np.ndarray,
        noise: DepthNoise | None = None,
        rng: np.random.Generator | None = None,
        light: Light = Light(),
        with_normals: bool = False,
    ) -> RGBDFrame:
        """Render ``objects`` seen by a camera at ``T_world_cam`` (OpenCV frame).

        With ``noise`` the depth image is corrupted by the sensor model (needs ``rng``);
        colours and segmentation stay noise-free. ``with_normals`` adds camera-frame normals.
        """
        import open3d as o3d

        if noise is not None and rng is None:
            raise VilError("render_rgbd: a depth noise model needs a numpy Generator (rng=...)")
        T_cam_world = invert_T(np.asarray(T_world_cam, dtype=np.float64))
        ray = _ray_bundle(intrinsics)
        H, W = intrinsics.height, intrinsics.width

        scene = o3d.t.geometry.RaycastingScene(nthreads=self.nthreads)
        entries: list[_MeshEntry] = []
        poses_cam: list[np.ndarray] = []
        for obj in objects:
            if obj.instance_id < 1:
                raise VilError(
                    f"scene object {obj.name!r}: instance_id must be >= 1 (0 is background)"
                )
            e = self._mesh_entry(obj.mesh)
            T_cam_obj = T_cam_world @ np.asarray(obj.T_world_obj, dtype=np.float64)
            scene.add_triangles(o3d.core.Tensor(_transform(e.vertices, T_cam_obj)), e.faces_tensor)
            entries.append(e)
            poses_cam.append(T_cam_obj)

        ans = scene.cast_rays(ray.rays, nthreads=self.nthreads)
        n_px = H * W
        t_hit = ans["t_hit"].numpy().reshape(n_px)
        hit = np.isfinite(t_hit)
        depth = np.where(hit, t_hit, np.float32(0.0))

        n_obj = len(objects)
        # Per-geometry lookup tables; slot n_obj is "nothing hit" (Open3D's invalid id is 2^32-1).
        gidx = np.minimum(ans["geometry_ids"].numpy().reshape(n_px), n_obj).astype(np.intp)
        ids = np.zeros(n_obj + 1, dtype=np.int32)
        base = np.empty((n_obj + 1, 3), dtype=np.float32)
        for i, obj in enumerate(objects):
            ids[i] = obj.instance_id
            base[i] = np.asarray(obj.color, dtype=np.float32) / 255.0
        base[n_obj] = np.asarray(self.background, dtype=np.float32) / 255.0
        seg = ids.take(gidx)

        normals = ans["primitive_normals"].numpy().reshape(n_px, 3)
        if self.smooth_normals:
            normals = self._smooth(normals, ans, gidx, entries, poses_cam)
        dirs = ray.dirs.reshape(n_px, 3)
        # A ray hitting a back face sees the flipped normal: sign = -sign(n . d).
        facing = normals[:, 0] * ray.dx
        facing += normals[:, 1] * ray.dy
        facing += normals[:, 2]  # the ray direction's z is 1
        sign = np.where(facing > 0, np.float32(-1.0), np.float32(1.0))
        cos_inc = np.abs(facing) * ray.inv_norm  # cosine between the normal and the viewing ray

        albedo = base.take(gidx, axis=0)
        for i, obj in enumerate(objects):
            if obj.texture is None:
                continue
            idx = np.flatnonzero(gidx == i)
            if len(idx) == 0:
                continue
            p_cam = dirs.take(idx, axis=0)
            p_cam *= depth.take(idx)[:, None]
            T_obj_cam = invert_T(poses_cam[i])
            albedo[idx] = obj.texture.colors(_transform(p_cam, T_obj_cam))

        l_cam = T_cam_world[:3, :3] @ np.asarray(light.direction_world, dtype=np.float64)
        l_cam = (l_cam / np.linalg.norm(l_cam)).astype(np.float32)
        lambert = normals[:, 0] * l_cam[0]
        lambert += normals[:, 1] * l_cam[1]
        lambert += normals[:, 2] * l_cam[2]
        lambert *= sign
        np.maximum(lambert, 0.0, out=lambert)
        if light.shadows:
            self._shadow(scene, lambert, normals, sign, dirs, depth, l_cam, light.shadow_bias_m)
        shade = np.float32(light.ambient) + np.float32(light.diffuse) * lambert
        if light.headlight > 0:
            shade += np.float32(light.headlight) * cos_inc
        shade = np.where(hit, shade * np.float32(255.0), np.float32(255.0))
        albedo *= shade[:, None]
        albedo += np.float32(0.5)
        np.minimum(albedo, np.float32(255.0), out=albedo)
        rgb = albedo.astype(np.uint8).reshape(H, W, 3)
        depth = depth.reshape(H, W)

        normals_out = None
        if with_normals:
            normals_out = (normals * sign[:, None]).reshape(H, W, 3)
            normals_out[~hit.reshape(H, W)] = 0.0
        if noise is not None:
            assert rng is not None
            depth = apply_depth_noise(
                depth,
                None,
                intrinsics,
                noise,
                rng,
                cos_incidence=np.where(hit, cos_inc, 1.0).reshape(H, W),
            )
        return RGBDFrame(rgb=rgb, depth=depth, seg=seg.reshape(H, W), normals=normals_out)

    def _shadow(
        self,
        scene: object,
        lambert: np.ndarray,
        normals: np.ndarray,
        sign: np.ndarray,
        dirs: np.ndarray,
        depth: np.ndarray,
        l_cam: np.ndarray,
        bias: float,
    ) -> None:
        """Zero ``lambert`` (in place) where the way to the light is blocked."""
        import open3d as o3d

        lit = np.flatnonzero(lambert > 0)
        if len(lit) == 0:
            return
        rays = np.empty((len(lit), 6), dtype=np.float32)
        p = dirs.take(lit, axis=0)
        p *= depth.take(lit)[:, None]
        # Start just off the surface (along the camera-facing normal) to avoid self-shadowing.
        p += normals.take(lit, axis=0) * (sign.take(lit) * np.float32(bias))[:, None]
        rays[:, :3] = p
        rays[:, 3:] = l_cam
        blocked = scene.test_occlusions(o3d.core.Tensor(rays), nthreads=self.nthreads).numpy()
        lambert[lit[blocked.astype(bool)]] = 0.0

    @staticmethod
    def _smooth(
        face_normals: np.ndarray,
        ans: dict,
        gidx: np.ndarray,
        entries: list[_MeshEntry],
        poses_cam: list[np.ndarray],
    ) -> np.ndarray:
        prim = ans["primitive_ids"].numpy().reshape(-1)
        uv = ans["primitive_uvs"].numpy().reshape(-1, 2)
        out = face_normals.copy()
        for i, e in enumerate(entries):
            m = np.flatnonzero(gidx == i)
            if len(m) == 0:
                continue
            R = np.eye(4)
            R[:3, :3] = poses_cam[i][:3, :3]
            vn = _transform(np.asarray(e.mesh.vertex_normals, dtype=np.float32), R)
            tri = e.faces[prim[m]]
            a, b = uv[m][:, 0:1], uv[m][:, 1:2]
            n = (1.0 - a - b) * vn[tri[:, 0]] + a * vn[tri[:, 1]] + b * vn[tri[:, 2]]
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
            out[m] = n
        return out


def _transform(p: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``(N, 3)`` float32 points moved by ``T``, by columns: a BLAS call for a 3x3 product costs
    more than the arithmetic (thread wake-up) on a busy machine."""
    R = T[:3, :3].astype(np.float32)
    out = p[:, 0:1] * R[:, 0]
    out += p[:, 1:2] * R[:, 1]
    out += p[:, 2:3] * R[:, 2]
    out += T[:3, 3].astype(np.float32)
    return out


def render_rgbd(
    objects: list[SceneObject] | tuple[SceneObject, ...],
    intrinsics: Intrinsics,
    T_world_cam: np.ndarray,
    noise: DepthNoise | None = None,
    rng: np.random.Generator | None = None,
    light: Light = Light(),
    renderer: Renderer | None = None,
    with_normals: bool = False,
) -> RGBDFrame:
    """Render one RGB-D frame (see ``Renderer.render``). Pass a long-lived ``renderer`` when
    rendering many frames so meshes and rays are cached between frames."""
    return (renderer or Renderer()).render(
        objects,
        intrinsics,
        T_world_cam,
        noise=noise,
        rng=rng,
        light=light,
        with_normals=with_normals,
    )
