"""A piece of an object split off by the depth noise (a mug's inner far wall beside its outer
front wall) joins that object; pieces far from both objects, or as near one as the other, stay
out."""

from __future__ import annotations

import numpy as np

from vil_app.perception.single_view import attach_fragments


def _blob(rng: np.random.Generator, centre: tuple[float, float, float], n: int, size: float = 0.02) -> np.ndarray:
    return np.asarray(centre) + rng.uniform(-size, size, (n, 3))


def test_a_near_piece_joins_its_object_and_others_stay_out() -> None:
    rng = np.random.default_rng(3)
    parts = [
        _blob(rng, (0.60, -0.30, 0.80), 300),  # 0: the mug's front wall
        _blob(rng, (0.72, -0.30, 0.80), 900, 0.05),  # 1: the container, 5 cm beyond the mug
        _blob(rng, (0.60, -0.245, 0.80), 150),  # 2: the mug's far wall, 1.5 cm from the front wall
        _blob(rng, (0.60, -0.40, 0.80), 80),  # 3: 6 cm from the mug: something else
        _blob(rng, (0.645, -0.30, 0.80), 60, 0.005),  # 4: between them, 2 cm from each
    ]
    points = np.concatenate(parts)
    labels = np.concatenate([np.full(len(p), k) for k, p in enumerate(parts)])
    labels[:5] = -1  # noise points stay noise
    out = attach_fragments(points, labels, kept=[1, 0], attach_m=0.03)
    assert np.all(out[labels == 2] == 0)
    assert np.all(out[labels == 3] == 3) and np.all(out[labels == 4] == 4)
    assert np.all(out[labels == 1] == 1) and np.all(out[labels == -1] == -1)
    # a tighter threshold leaves the far wall out as well
    assert np.all(attach_fragments(points, labels, kept=[1, 0], attach_m=0.01)[labels == 2] == 2)
