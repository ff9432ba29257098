"""A tiny MIMO training run (loss decreases, resume continues, deterministic) and DDP with 2
CPU processes (gloo) whose replicas end identical."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

TINY = [
    "data.n_instances=4", "data.n_val=1", "data.n_views=1", "data.cloud_points=256",
    "data.n_surface_queries=200", "data.n_box_queries=100", "data.n_rays=32",
    "optim.batch=2", "optim.n_points=128", "optim.n_queries=128", "optim.val_every=15",
    "optim.ckpt_every=15", "optim.val_batches=2", "optim.lr=0.003", "workers=1",
    "model.hidden_enc=8", "model.latent=8", "model.hidden_dec=32", "model.enc_blocks=1",
]


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("xdg_cache")
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(d)
    yield d
    if old is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = old


@pytest.mark.slow
def test_tiny_training_loss_decreases_and_resumes(cache: Path, tmp_path: Path) -> None:
    from vil_app.mimo.train import resolve_config, train

    cfg = resolve_config("mug", "mimo4", None, tuple(TINY + ["optim.steps=45"]))
    out = tmp_path / "run"
    train(cfg, out, progress=False)
    hist = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert [h["step"] for h in hist] == [15, 30, 45]
    assert hist[-1]["val_total"] < hist[0]["val_total"]
    assert hist[-1]["val_occ"] < 0.69  # better than chance on the held-out instance
    # an interrupted run (stopped after 20 steps) resumed to the end gives the same weights
    import torch

    from vil_app.errors import VilError

    out2 = tmp_path / "run2"
    train(cfg, out2, progress=False, stop_after=20)
    assert torch.load(out2 / "ckpt.pt", weights_only=False)["step"] == 20
    with pytest.raises(VilError):
        train(cfg, out2, progress=False)  # exists and no --resume
    train(cfg, out2, resume=True, progress=False)
    a = torch.load(out / "ckpt.pt", weights_only=False)["model"]
    b = torch.load(out2 / "ckpt.pt", weights_only=False)["model"]
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a), "resume must continue the same run"


@pytest.mark.slow
def test_ddp_two_processes_agree(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "ddp"
    # --standalone: a free local port for the rendezvous, not a fixed one another job may hold
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "vil_app.mimo.train", "--category", "mug", "--variant", "ndf", "--out", str(out), "--no-progress"]
    for s in TINY + ["optim.steps=6", "optim.val_every=6", "optim.ckpt_every=6"]:
        cmd += ["--set", s]
    env = dict(os.environ, XDG_CACHE_HOME=str(cache), OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, check=False)
    # the ranks' own tracebacks come first, torchrun's summary last: show both
    assert r.returncode == 0, r.stderr[:4000] + "\n[...]\n" + r.stderr[-2000:]
    rep = json.loads((out / "ddp_replicas.json").read_text())
    assert rep["world_size"] == 2
    assert rep["max_abs_diff"] == 0.0


def test_latent_consistency_loss() -> None:
    """Zero for equal latents, unchanged by scaling both, positive for different ones."""
    import torch

    from vil_app.mimo.train import latent_consistency

    z = torch.randn(3, 8, 3)
    assert float(latent_consistency(z, z)) == 0.0
    w = z + 0.1 * torch.randn_like(z)
    assert float(latent_consistency(z, w)) > 0.0
    assert float(latent_consistency(5 * z, 5 * w)) == pytest.approx(float(latent_consistency(z, w)), rel=1e-5)


@pytest.mark.slow
def test_consistency_training_lowers_latent_disagreement(cache: Path, tmp_path: Path) -> None:
    """With the consistency loss on, two subsamples of one cloud end closer in latent space than
    without it (same seed, same steps)."""
    from vil_app.mimo.train import resolve_config, train

    res = {}
    for w in (0.0, 20.0):
        cfg = resolve_config("mug", "mimo4", None, tuple(TINY + ["optim.steps=30", f"optim.consistency={w}"]))
        res[w] = train(cfg, tmp_path / f"run_{w}", progress=False)
    assert res[20.0]["val_consistency"] < res[0.0]["val_consistency"]
