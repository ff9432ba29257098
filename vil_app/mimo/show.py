"""``vil-app mimo show``: one Rerun recording that shows what a MIMO model does.

Entities: ``mimo/observed/points`` (noisy partial view of a novel test instance in an arbitrary
pose), ``mimo/reconstruction`` (mesh), ``mimo/descriptors/{reference,novel}`` (point colours =
PCA of descriptors fitted on the reference, so corresponding places share a colour),
``mimo/transfer/{reference_pose,transferred_pose}``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T, random_rotation


def pca_colours(reference: np.ndarray, *others: np.ndarray) -> list[np.ndarray]:
    """RGB uint8 colours from the first three principal components of the reference descriptors
    (the same projection and range applied to the others)."""
    mu = reference.mean(axis=0)
    _, _, vt = np.linalg.svd(reference - mu, full_matrices=False)
    proj = [(d - mu) @ vt[:3].T for d in (reference, *others)]
    lo, hi = np.percentile(proj[0], 2, axis=0), np.percentile(proj[0], 98, axis=0)
    return [(np.clip((p - lo) / np.maximum(hi - lo, 1e-9), 0, 1) * 255).astype(np.uint8) for p in proj]


def show_mimo(category: str, variant: str, out_dir: Path, seed: int = 0) -> Path:
    import rerun as rr

    from vil_app.mimo.dataset import render_partial_cloud
    from vil_app.mimo.field import complete_cloud, load_mimo
    from vil_app.mimo.semantics import semantic_grasp
    from vil_app.mimo.transfer import box_queries, transfer_pose
    from vil_app.objects import get_category
    from vil_app.viz.core import close_recording, log_mesh, log_pose, open_recording

    rng = np.random.default_rng(seed)
    field = load_mimo(category, variant)
    cat = get_category(category)
    ref = cat.canonical()
    novel = cat.sample("test", seed)
    T_world_novel = make_T(random_rotation(rng), np.array([0.5, 0.0, 0.3]))
    partial = render_partial_cloud(novel.mesh, T_world_novel, rng.normal(size=3), 0.7, 200, True, rng)
    recon = field.reconstruct(partial)
    P_r, _ = trimesh.sample.sample_surface(recon, 1500, seed=seed)
    ref_pts, _ = trimesh.sample.sample_surface(ref.mesh, 1500, seed=seed)
    T_world_ref = make_T(np.eye(3), np.array([0.2, 0.0, 0.3]))
    ref_world = ref_pts @ T_world_ref[:3, :3].T + T_world_ref[:3, 3]

    lat_ref = field.encode(ref_world)
    lat_novel = field.encode(P_r)
    rv = trimesh.sample.sample_surface(ref.mesh, 4000, seed=seed + 1)[0] @ T_world_ref[:3, :3].T + T_world_ref[:3, 3]
    nv = np.asarray(recon.vertices)
    c_ref, c_novel = pca_colours(field.point_descriptors(lat_ref, rv), field.point_descriptors(lat_novel, nv))

    T_ref = T_world_ref @ semantic_grasp(ref)
    X = box_queries(np.array([0.02, 0.02, 0.03]), 100, seed)
    res = transfer_pose(field, ref_world, T_ref, X, complete_cloud(field, partial, 1500, seed), seed=seed)

    path = Path(out_dir) / f"mimo_show_{category}_{variant}.rrd"
    rec = open_recording("vil-app-mimo-show", path)
    try:
        rec.log("mimo/observed/points", rr.Points3D(partial, colors=(230, 160, 40), radii=0.0015), static=True)
        log_mesh(rec, "mimo/reconstruction", recon, color=(120, 170, 220))
        log_mesh(rec, "mimo/observed/mesh", novel.mesh.copy().apply_transform(T_world_novel),
                 color=(200, 200, 200))
        rec.log("mimo/descriptors/reference", rr.Points3D(rv, colors=c_ref, radii=0.0015), static=True)
        rec.log("mimo/descriptors/novel", rr.Points3D(nv, colors=c_novel, radii=0.0015), static=True)
        log_pose(rec, "mimo/transfer/reference_pose", T_ref, static=True)
        rec.log("mimo/transfer/reference_pose/axes", rr.Arrows3D(vectors=np.eye(3) * 0.03,
                colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)]), static=True)
        log_pose(rec, "mimo/transfer/transferred_pose", res.T, static=True)
        rec.log("mimo/transfer/transferred_pose/axes", rr.Arrows3D(vectors=np.eye(3) * 0.03,
                colors=[(255, 0, 0), (0, 255, 0), (0, 0, 255)]), static=True)
        rec.log("mimo/transfer/queries", rr.Points3D(X @ res.T[:3, :3].T + res.T[:3, 3], radii=0.001,
                colors=(90, 220, 90)), static=True)
    finally:
        close_recording(rec)
    return path
