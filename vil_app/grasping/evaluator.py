"""Task-agnostic grasp evaluation network and gradient-ascent grasp refinement.

Input of one grasp ``T_obj_hand`` on an object cloud P: the frozen MIMO point descriptors of
the hand keypoints P^k (hand.yaml) moved by the grasp, phi(T x_k | P), shape (K, D). A linear
map shared by all keypoints reduces each descriptor to ``reduce_dim`` values; an MLP over the
concatenation gives the logit of the success probability. Trained with binary cross-entropy on
sim-labelled grasps of all categories (``evaluator_data``), split by object instance.

With ``geometry`` (the default) each keypoint also carries the offset to its nearest cloud
point, in the hand frame, and its length, and the grasp the cloud's centroid in the hand frame
(where the weight hangs from the grasp): invariant to the object's pose like the descriptors.
On 1360 mug and bottle trials they lifted the held-out AUC from 0.73 to 0.81: the descriptors
alone, 769-d per keypoint, are many inputs for a few thousand labels, and contact and lever
arm are what decide a lift and a shake.

``refine``: if p(T) < xi (0.9), gradient ascent on log p(T) over a rotation vector and a
translation (Adam, lr 1e-3), differentiating through the MIMO descriptors.
"""

from __future__ import annotations

import json
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from vil_app.config import from_dict, to_dict
from vil_app.errors import VilError
from vil_app.paths import WEIGHTS_DIR

EVALUATOR_WEIGHTS = WEIGHTS_DIR / "evaluator" / "evaluator.pt"


@dataclass(frozen=True)
class EvaluatorNetConfig:
    reduce_dim: int = 24  # per-keypoint projection of the MIMO descriptor
    hidden: tuple[int, ...] = (256, 128)
    dropout: float = 0.1
    geometry: bool = True  # nearest-surface offsets of the keypoints and the centroid, hand frame


@dataclass(frozen=True)
class EvaluatorTrainConfig:
    net: EvaluatorNetConfig = field(default_factory=EvaluatorNetConfig)
    epochs: int = 40
    batch: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    holdout_every: int = 5  # instances with index % holdout_every == 0 are held out (reported),
    # index % holdout_every == 1 validate (pick the epoch) when validate, the rest train
    validate: bool = True
    n_points: int = 1500  # object cloud size for the descriptors
    seed: int = 0


def geometry_dim(n_keypoints: int) -> int:
    return 4 * n_keypoints + 3


def geometry_features_t(T: torch.Tensor, X: torch.Tensor, cloud: torch.Tensor) -> torch.Tensor:
    """(B, 4K + 3) pose-invariant geometry of grasps ``T`` (B, 4, 4) with hand keypoints ``X``
    (K, 3) on ``cloud`` (M, 3): per keypoint the offset to its nearest cloud point in the hand
    frame (3) and its length (1), then the cloud's centroid in the hand frame (3). Differentiable
    in ``T`` (the nearest point is picked without gradient)."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    Xw = X @ R.transpose(1, 2) + t[:, None]  # (B, K, 3)
    with torch.no_grad():
        j = torch.cdist(Xw, cloud[None].expand(len(T), -1, -1)).argmin(-1)  # (B, K)
    off = (cloud[j] - Xw) @ R  # world offset expressed in the hand frame: R^T v
    dist = torch.sqrt((off * off).sum(-1) + 1e-12)
    centroid = (cloud.mean(0)[None] - t)[:, None] @ R  # (B, 1, 3)
    return torch.cat([off.flatten(1), dist, centroid[:, 0]], 1)


def geometry_features(poses: np.ndarray, keypoints: np.ndarray, cloud: np.ndarray, batch: int = 256) -> np.ndarray:
    """``geometry_features_t`` of poses (N, 4, 4) on ``cloud`` in float64 -> (N, 4K + 3) float32;
    computed about the cloud's centroid so that float32 keeps sub-millimetre precision far from
    the world origin."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4).copy()
    cloud = np.asarray(cloud, dtype=np.float64)
    c = cloud.mean(0)
    poses[:, :3, 3] -= c
    P = torch.as_tensor(cloud - c, dtype=torch.float32)
    X = torch.as_tensor(keypoints, dtype=torch.float32)
    with torch.no_grad():
        out = [geometry_features_t(torch.as_tensor(poses[s : s + batch], dtype=torch.float32), X, P).numpy()
               for s in range(0, len(poses), batch)]
    return np.concatenate(out) if out else np.zeros((0, geometry_dim(len(keypoints))), np.float32)


class EvaluatorNet(nn.Module):
    """(B, K, D) keypoint descriptors [and (B, 4K + 3) geometry] -> (B,) success logits."""

    def __init__(self, n_keypoints: int, descriptor_dim: int, cfg: EvaluatorNetConfig = EvaluatorNetConfig()) -> None:
        super().__init__()
        self.n_keypoints = n_keypoints
        self.descriptor_dim = descriptor_dim
        self.cfg = cfg
        self.proj = nn.Linear(descriptor_dim, cfg.reduce_dim)
        layers: list[nn.Module] = []
        d = n_keypoints * cfg.reduce_dim
        if cfg.geometry:
            d += geometry_dim(n_keypoints)
            # the training set's mean and spread of the geometry (set by ``train_on_features``)
            self.register_buffer("geo_mean", torch.zeros(geometry_dim(n_keypoints)))
            self.register_buffer("geo_std", torch.ones(geometry_dim(n_keypoints)))
        for h in cfg.hidden:
            layers += [nn.Linear(d, h), nn.ReLU(), nn.Dropout(cfg.dropout)]
            d = h
        layers.append(nn.Linear(d, 1))
        self.mlp = nn.Sequential(*layers)

    def forward(self, desc: torch.Tensor, geo: torch.Tensor | None = None) -> torch.Tensor:
        z = torch.relu(self.proj(desc)).flatten(1)
        if self.cfg.geometry:
            if geo is None:
                raise VilError("this grasp evaluator needs the object cloud (geometry features)")
            z = torch.cat([z, (geo - self.geo_mean) / self.geo_std], 1)
        return self.mlp(z)[:, 0]


@dataclass(frozen=True, eq=False)
class RefineResult:
    """The refined pose, success probability before and after, and the iterations run
    (0 when the initial probability already reached ``xi``)."""

    T: np.ndarray
    p_initial: float
    p_final: float
    iters: int


def _rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    theta = torch.sqrt((w * w).sum(-1, keepdim=True) + 1e-12)
    k = w / theta
    K = torch.zeros(w.shape[0], 3, 3, dtype=w.dtype)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(1, 2)
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    return torch.eye(3, dtype=w.dtype).expand_as(K) + s * K + (1 - c) * (K @ K)


class GraspEvaluator:
    """A trained evaluator bound to the hand keypoints it was trained with."""

    def __init__(self, net: EvaluatorNet, keypoints: np.ndarray, meta: dict | None = None) -> None:
        self.net = net.eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.keypoints = np.asarray(keypoints, dtype=np.float64)
        self.meta = meta or {}
        if self.keypoints.shape != (net.n_keypoints, 3):
            raise VilError(f"evaluator expects {net.n_keypoints} keypoints, got {self.keypoints.shape}")

    def _check_field(self, mimo) -> None:  # type: ignore[no-untyped-def]
        if mimo.descriptor_dim != self.net.descriptor_dim:
            raise VilError(f"the evaluator was trained on {self.net.descriptor_dim}-d MIMO descriptors, "
                           f"this MIMO model gives {mimo.descriptor_dim}-d; retrain it (vil-app train-evaluator)")
        known = self.meta.get("field_fingerprints", {})
        cat = getattr(mimo, "category", "")
        if known and cat not in known:
            raise VilError(f"the grasp evaluator was not trained with a MIMO model of category {cat!r} "
                           f"(trained: {', '.join(sorted(known))}); retrain it: vil-app train-evaluator --ship")
        if known and field_fingerprint(mimo) != known[cat]:
            raise VilError(f"the grasp evaluator was trained on another {cat} MIMO model than the one loaded; "
                           "retrain it: vil-app train-evaluator --ship")

    def features(self, mimo, latent, poses: np.ndarray, batch: int = 128) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(N, K, D) descriptors of the keypoints moved by each pose ``(N, 4, 4)``."""
        self._check_field(mimo)
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        out = [mimo.pose_descriptor(latent, poses[s : s + batch], self.keypoints) for s in range(0, len(poses), batch)]
        return np.concatenate(out) if out else np.zeros((0, self.net.n_keypoints, self.net.descriptor_dim))

    def geometry(self, poses: np.ndarray, cloud: np.ndarray | None) -> np.ndarray | None:
        """(N, 4K + 3) geometry features of each pose on ``cloud`` (None if the net has none)."""
        if not self.net.cfg.geometry:
            return None
        if cloud is None:
            raise VilError("this grasp evaluator needs the object cloud (geometry features)")
        return geometry_features(poses, self.keypoints, cloud)

    @torch.no_grad()
    def predict(self, mimo, latent, poses: np.ndarray, cloud: np.ndarray | None) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(N,) success probability of each grasp ``T_obj_hand`` on ``cloud``, whose MIMO
        encoding is ``latent`` (the cloud itself feeds the geometry features)."""
        f = torch.as_tensor(self.features(mimo, latent, poses), dtype=torch.float32)
        g = self.geometry(poses, cloud)
        return torch.sigmoid(self.net(f, None if g is None else torch.as_tensor(g, dtype=torch.float32))).double().numpy()

    def refine(self, T: np.ndarray, mimo, latent, cloud: np.ndarray | None, lr: float = 1e-3,  # type: ignore[no-untyped-def]
               xi: float = 0.9, max_iters: int = 100) -> RefineResult:
        """Gradient ascent on log p(T) (rotation vector about the palm centre + translation in
        metres, Adam) until p >= ``xi`` or ``max_iters``; returns the best pose seen."""
        self._check_field(mimo)
        T = np.asarray(T, dtype=np.float64)
        p0 = float(self.predict(mimo, latent, T[None], cloud)[0])
        if p0 >= xi:
            return RefineResult(T.copy(), p0, p0, 0)
        # the geometry relative to the latent's centre in float32, as the descriptors are
        c = torch.as_tensor(latent.centre, dtype=torch.float32)
        P = torch.as_tensor(np.asarray(cloud) - latent.centre, dtype=torch.float32) if self.net.cfg.geometry else None
        R0 = torch.as_tensor(T[None, :3, :3], dtype=torch.float32)
        t0 = torch.as_tensor(T[None, :3, 3], dtype=torch.float32)
        X = torch.as_tensor(self.keypoints, dtype=torch.float32)
        w = torch.zeros(1, 3, requires_grad=True)
        dt = torch.zeros(1, 3, requires_grad=True)
        opt = torch.optim.Adam([w, dt], lr=lr)
        best_T, best_p, it = T.copy(), p0, 0
        with torch.enable_grad():
            for it in range(1, max_iters + 1):
                Tt = torch.zeros(1, 4, 4)
                Tt[:, :3, :3] = R0 @ _rotvec_to_matrix(w)
                Tt[:, :3, 3] = t0 + dt
                Tt[:, 3, 3] = 1.0
                geo = None
                if P is not None:
                    Tc = Tt.clone()
                    Tc[:, :3, 3] = Tt[:, :3, 3] - c
                    geo = geometry_features_t(Tc, X, P)
                logit = self.net(mimo.pose_descriptor_t(latent, Tt, X), geo)
                p = float(torch.sigmoid(logit).item())
                if p > best_p:
                    best_p, best_T = p, Tt[0].detach().double().numpy()
                if p >= xi:
                    break
                loss = -torch.nn.functional.logsigmoid(logit).sum()
                opt.zero_grad()
                loss.backward()
                opt.step()
        best_T[:3, :3] = _orthonormal(best_T[:3, :3])
        return RefineResult(best_T, p0, float(best_p), it)

    def save(self, path: Path) -> None:
        from vil_app.io import atomic_path

        payload = {
            "state": self.net.state_dict(),
            "n_keypoints": self.net.n_keypoints,
            "descriptor_dim": self.net.descriptor_dim,
            "net": to_dict(self.net.cfg),
            "keypoints": self.keypoints,
            "meta": self.meta,
        }
        with atomic_path(Path(path)) as tmp:
            torch.save(payload, tmp)


_FINGERPRINTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def field_fingerprint(mimo) -> str:  # type: ignore[no-untyped-def]
    """Short hash of a MIMO network's parameters (the evaluator checks it was trained on it)."""
    import hashlib

    key = mimo.net
    if key not in _FINGERPRINTS:
        h = hashlib.sha1()
        for name, t in sorted(mimo.net.state_dict().items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
        _FINGERPRINTS[key] = h.hexdigest()[:16]
    return _FINGERPRINTS[key]


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def load_evaluator(path: Path = EVALUATOR_WEIGHTS) -> GraspEvaluator:
    """The shipped (or a given) grasp evaluator."""
    path = Path(path)
    if not path.is_file():
        raise VilError(f"no grasp evaluator weights at {path}; train them with: vil-app train-evaluator --ship")
    ck = torch.load(path, map_location="cpu", weights_only=False)
    net_cfg = {"geometry": False, **ck["net"]}  # checkpoints from before the geometry features have none
    net = EvaluatorNet(int(ck["n_keypoints"]), int(ck["descriptor_dim"]), from_dict(EvaluatorNetConfig, net_cfg))
    net.load_state_dict(ck["state"])
    return GraspEvaluator(net, np.asarray(ck["keypoints"]), ck.get("meta", {}))


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------
def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney U with tied ranks averaged); NaN if one class."""
    from scipy.stats import rankdata

    labels = np.asarray(labels, dtype=bool)
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    r = rankdata(scores)
    return float((r[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


@dataclass(frozen=True, eq=False)
class EvaluatorTraining:
    """The trained evaluator and its held-out metrics."""

    evaluator: GraspEvaluator
    metrics: dict[str, float]
    history: list[dict[str, float]]


def train_on_features(
    feats: np.ndarray, labels: np.ndarray, holdout: np.ndarray, keypoints: np.ndarray,
    cfg: EvaluatorTrainConfig = EvaluatorTrainConfig(), log: bool = False,
    val: np.ndarray | None = None,
    geometry: np.ndarray | None = None,
    groups: np.ndarray | None = None,
) -> EvaluatorTraining:
    """BCE training on precomputed features (N, K, D) and, where ``cfg.net.geometry``, geometry
    features (N, 4K + 3) (``geometry_features``). ``holdout`` (bool mask) is only evaluated
    at the end; ``val`` (bool mask, disjoint) picks the epoch with the best validation AUC
    (without it the last epoch is kept). The rest is trained on. ``groups`` (a label per grasp,
    e.g. its category) adds a held-out AUC per group."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    labels = np.asarray(labels, dtype=bool)
    val = np.zeros_like(holdout) if val is None else (np.asarray(val, dtype=bool) & ~holdout)
    tr = np.nonzero(~holdout & ~val)[0]
    va = np.nonzero(val)[0]
    te = np.nonzero(holdout)[0]
    if len(tr) == 0 or labels[tr].all() or not labels[tr].any():
        raise VilError("the evaluator needs successful and failed training grasps; generate more data")
    net = EvaluatorNet(feats.shape[1], feats.shape[2], cfg.net)
    G = None
    if cfg.net.geometry:
        if geometry is None or len(geometry) != len(labels):
            raise VilError("an evaluator with geometry features needs them for every grasp")
        G = torch.as_tensor(geometry, dtype=torch.float32)
        net.geo_mean.copy_(G[tr].mean(0))
        net.geo_std.copy_(G[tr].std(0) + 1e-6)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    pos = float(labels[tr].mean())
    loss_fn = nn.BCEWithLogitsLoss(pos_weight=torch.tensor((1 - pos) / pos))
    X = torch.as_tensor(feats, dtype=torch.float32)

    def logits(idx: np.ndarray) -> torch.Tensor:
        return net(X[idx], None if G is None else G[idx])

    y = torch.as_tensor(labels, dtype=torch.float32)
    best_state, best_auc, history = None, -1.0, []
    t0 = time.perf_counter()
    for ep in range(cfg.epochs):
        net.train()
        perm = tr[rng.permutation(len(tr))]
        tot = 0.0
        for s in range(0, len(perm), cfg.batch):
            b = perm[s : s + cfg.batch]
            loss = loss_fn(logits(b), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(b)
        net.eval()
        with torch.no_grad():
            p_va = torch.sigmoid(logits(va)).numpy() if len(va) else np.zeros(0)
        auc = roc_auc(p_va, labels[va]) if len(va) else float("nan")
        history.append({"epoch": ep, "train_loss": tot / len(tr), "val_auc": auc})
        if log:
            print(f"epoch {ep:3d} loss {tot / len(tr):.4f} validation AUC {auc:.3f}", flush=True)
        score = auc if np.isfinite(auc) else float(ep)
        if best_state is None or score > best_auc:
            best_auc = score
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
    assert best_state is not None
    net.load_state_dict(best_state)
    net.eval()
    with torch.no_grad():
        p_te = torch.sigmoid(logits(te)).numpy() if len(te) else np.zeros(0)
        p_tr = torch.sigmoid(logits(tr)).numpy()
    metrics = {
        "holdout_auc": roc_auc(p_te, labels[te]) if len(te) else float("nan"),
        "holdout_accuracy": float(((p_te >= 0.5) == labels[te]).mean()) if len(te) else float("nan"),
        "holdout_success_rate": float(labels[te].mean()) if len(te) else float("nan"),
        "train_auc": roc_auc(p_tr, labels[tr]),
        "val_auc": float(max((h["val_auc"] for h in history), default=float("nan"))) if len(va) else float("nan"),
        "n_train": len(tr),
        "n_val": len(va),
        "n_holdout": len(te),
        "train_seconds": time.perf_counter() - t0,
    }
    if groups is not None:
        g_te = np.asarray(groups)[te]
        for g in dict.fromkeys(g_te.tolist()):
            m = g_te == g
            metrics[f"holdout_auc_{g}"] = roc_auc(p_te[m], labels[te][m])
    meta = {"metrics": metrics, "config": to_dict(cfg)}
    return EvaluatorTraining(GraspEvaluator(net, keypoints, meta), metrics, history)


def instance_cloud(category: str, index: int, n: int, seed: int) -> np.ndarray:
    """The full object cloud the evaluator sees for a training instance (surface samples)."""
    import trimesh

    from vil_app.objects import get_category

    obj = get_category(category).sample("train", index)
    pts, _ = trimesh.sample.sample_surface(obj.mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def build_features(data, fields: dict, keypoints: np.ndarray, n_points: int, seed: int,  # type: ignore[no-untyped-def]
                   cache: Path | None = None) -> np.ndarray:
    """(N, K, D) float16 features for every labelled grasp (``evaluator_data.LabelledGrasps``),
    with each category's MIMO field; per-instance results cached as npz in ``cache``."""
    out = None
    keys = sorted(set(zip(data.categories.tolist(), data.indices.tolist())))
    # the cache key names the weights, so features of other (e.g. earlier) weights are never reused
    tags = {c: f"{f.variant}_{field_fingerprint(f)[:12]}" for c, f in fields.items()}
    for cat, idx in keys:
        m = np.nonzero((data.categories == cat) & (data.indices == idx))[0]
        f = None
        path = cache / f"{cat}_{idx:04d}_{tags[cat]}.npz" if cache is not None else None
        if path is not None and path.exists():
            with np.load(path) as z:
                if z["feats"].shape[0] == len(m):
                    f = z["feats"]
        if f is None:
            field_ = fields[cat]
            lat = field_.encode(instance_cloud(cat, idx, n_points, seed))
            X = keypoints
            f = np.concatenate([field_.pose_descriptor(lat, data.poses[m[s : s + 64]], X)
                                for s in range(0, len(m), 64)]).astype(np.float16)
            if path is not None:
                from vil_app.io import atomic_save_npz

                atomic_save_npz(path, feats=f)
        if out is None:
            out = np.zeros((len(data.labels), f.shape[1], f.shape[2]), dtype=np.float16)
        out[m] = f
    if out is None:
        raise VilError("no labelled grasps to build evaluator features from; run the data generation first")
    return out


def build_geometry(data, keypoints: np.ndarray, n_points: int, seed: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    """(N, 4K + 3) geometry features of every labelled grasp on its instance's cloud (the same
    cloud ``build_features`` encodes; cheap, so not cached)."""
    out = np.zeros((len(data.labels), geometry_dim(len(keypoints))), np.float32)
    for cat, idx in sorted(set(zip(data.categories.tolist(), data.indices.tolist()))):
        m = np.nonzero((data.categories == cat) & (data.indices == idx))[0]
        out[m] = geometry_features(data.poses[m], keypoints, instance_cloud(cat, idx, n_points, seed))
    return out


def train_evaluator(
    data_cfg,  # type: ignore[no-untyped-def]
    train_cfg: EvaluatorTrainConfig,
    fields: dict,
    keypoints: np.ndarray,
    generate: bool = True,
    workers: int = 1,
    log: bool = False,
) -> EvaluatorTraining:
    """The whole ``train-evaluator`` job: run the missing grasp trials (cached, resumable),
    compute (cached) MIMO features with each category's field, train, report held-out metrics.
    ``fields`` maps every category of ``data_cfg`` to its (frozen) MIMO field."""
    from vil_app.grasping.evaluator_data import (
        data_dir,
        generate_evaluator_data,
        load_evaluator_data,
    )

    missing = [c for c in data_cfg.categories if c not in fields]
    if missing:
        raise VilError(f"no MIMO field given for categories {missing}")
    if generate:
        generate_evaluator_data(data_cfg, workers=workers, log=log)
    data = load_evaluator_data(data_cfg)
    if len(data.labels) == 0:
        raise VilError(f"no cached grasp trials in {data_dir(data_cfg)}; generate them first")
    cache = data_dir(data_cfg) / "features"
    cache.mkdir(parents=True, exist_ok=True)
    feats = build_features(data, fields, keypoints, train_cfg.n_points, train_cfg.seed, cache=cache)
    geometry = build_geometry(data, keypoints, train_cfg.n_points, train_cfg.seed) if train_cfg.net.geometry else None
    holdout = data.indices % train_cfg.holdout_every == 0
    val = (data.indices % train_cfg.holdout_every == 1) if train_cfg.validate else None
    result = train_on_features(feats, data.labels, holdout, keypoints, train_cfg, log=log, val=val,
                               geometry=geometry, groups=data.categories)
    n_by_cat = {c: int((data.categories == c).sum()) for c in data_cfg.categories}
    held = {c: int((holdout & (data.categories == c)).sum()) for c in data_cfg.categories}
    variants = sorted({getattr(f, "variant", "") for f in fields.values()})
    result.evaluator.meta.update({"variant": ",".join(variants), "categories": list(data_cfg.categories),
                                  "n_by_category": n_by_cat, "holdout_by_category": held,
                                  "field_fingerprints": {c: field_fingerprint(f) for c, f in fields.items()}})
    return result


def model_card(metrics: dict, train_cfg: EvaluatorTrainConfig, data_cfg, n_by_category: dict, variant: str,  # type: ignore[no-untyped-def]
               seconds: float, command: str = "vil-app train-evaluator --ship") -> str:
    """Markdown model card of a trained evaluator; ``command`` reproduces it."""
    lines = [
        "# Grasp evaluation network (task-agnostic)",
        "",
        "Frozen MIMO encoder/decoder descriptors of the ARMAR-DE hand keypoints P^k (hand.yaml) moved",
        "by the grasp pose -> shared linear reduction per keypoint -> MLP -> success probability.",
        *(["With geometry features: per keypoint the offset to the nearest point of the object cloud and",
           "its length, and the cloud's centroid, all in the hand frame, beside the reduced descriptors."]
          if train_cfg.net.geometry else []),
        "",
        f"- MIMO variant: `{variant}` (per-category shipped weights)",
        "- data: sim grasp trials (`vil_app/grasping/evaluator_data.py`) on train instances: "
        + ", ".join(f"{k}: {v} grasps" for k, v in n_by_category.items()),
        f"- data config: `{json.dumps(to_dict(data_cfg))}`",
        f"- training config: `{json.dumps(to_dict(train_cfg))}`",
        f"- wall time (features + training, 2-core CPU shared with other jobs): {seconds:.0f} s",
        "",
        "## Held-out instances (index % holdout_every == 0; the epoch was picked on index % holdout_every == 1)",
        "",
        "| metric | value |",
        "|---|---|",
    ]
    for k, v in metrics.items():
        lines.append(f"| {k} | {v:.4f} |" if isinstance(v, float) else f"| {k} | {v} |")
    rate = float(metrics.get("holdout_success_rate", float("nan")))
    auc = float(metrics.get("holdout_auc", float("nan")))
    lines += [
        "",
        f"Target held-out AUC >= 0.85: {'met' if auc >= 0.85 else 'NOT met'} ({auc:.3f}). "
        f"Accuracy of always predicting the majority class on the held-out grasps: {max(rate, 1 - rate):.3f} "
        "(the network's threshold 0.5 is set for balanced classes: BCE with pos_weight).",
        "",
        f"Reproduce: `{command}` (runs the missing grasp trials first; cached and resumable).",
        "",
    ]
    return "\n".join(lines)
