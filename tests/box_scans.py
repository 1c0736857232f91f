"""Scan-like samples of axis-aligned boxes standing in a room, for the segmentation tests."""

from collections.abc import Callable, Sequence

import numpy as np
import trimesh


def box_scan(
    boxes: Sequence,
    density: float,
    noise: float,
    margin: float,
    unseen: Callable[[np.ndarray], np.ndarray],
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Surface samples (N, 3) of axis-aligned ``boxes`` ((lo, hi) pairs, metres), ``density`` per
    square metre, with none where ``unseen(samples)`` (a floor, a wall) or within ``margin`` of the
    inside of another box, and Gaussian ``noise`` (metres); and each sample's box (N,)."""
    rng = np.random.default_rng(seed)
    points, owner = [], []
    for k, (lo, hi) in enumerate(boxes):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        box = trimesh.creation.box(hi - lo)
        box.apply_translation((lo + hi) / 2)
        samples = trimesh.sample.sample_surface(box, int(density * box.area), seed=int(rng.integers(2**31)))[0]
        hidden = unseen(samples)
        for j, (olo, ohi) in enumerate(boxes):
            if j != k:
                hidden |= np.all((samples > np.asarray(olo) - margin) & (samples < np.asarray(ohi) + margin), axis=1)
        points.append(samples[~hidden])
        owner.append(np.full((~hidden).sum(), k))
    points = np.concatenate(points)
    return points + rng.normal(scale=noise, size=points.shape), np.concatenate(owner)
