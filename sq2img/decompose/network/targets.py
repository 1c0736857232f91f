"""Training targets for the network: the full pipeline's best fits of procedural objects.

``python -m sq2img.decompose.network.targets --out DIR --count N`` draws procedural objects
(:mod:`sq2img.decompose.network.data`), takes one augmented view of each (rotation, tilt, noise, uneven
density, partial views), decomposes it with the library default (network and k-means starts, LM,
growing, pruning, the best L2 Chamfer proxy kept, polish) and writes shards
``DIR/targets_<index>.npz`` of

* ``points`` (S, N, 3) float32: the view in the pipeline's normalised frame (radius 0.5);
* ``scale`` (S, P, 3), ``exponents`` (S, P, 2), ``rotation`` (S, P, 3, 3), ``translation``
  (S, P, 3) float32: the fitted primitives in that frame, padded to ``P`` (8) with zeros;
* ``active`` (S, P) bool: the real (unpadded) primitives;
* ``labels`` (S, N) int16: each point's radially nearest fitted primitive;
* ``chamfer`` (S,) float32: the fit's L2 Chamfer proxy.

Shards that exist are skipped, so an interrupted run resumes where it stopped. The real objects
used for evaluation are never read here.
"""

import argparse
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sq2img.io import atomic_path

if TYPE_CHECKING:
    import torch

WIDTH = 8


def _empty_targets(count, n):
    """Zeroed target arrays (see the module docstring) for ``count`` views of ``n`` points."""
    return {
        "points": np.zeros((count, n, 3), np.float32),
        "scale": np.zeros((count, WIDTH, 3), np.float32),
        "exponents": np.zeros((count, WIDTH, 2), np.float32),
        "rotation": np.zeros((count, WIDTH, 3, 3), np.float32),
        "translation": np.zeros((count, WIDTH, 3), np.float32),
        "active": np.zeros((count, WIDTH), bool),
        "labels": np.zeros((count, n), np.int16),
        "chamfer": np.zeros(count, np.float32),
    }


def fit_views(points_list: Sequence[np.ndarray], seed: int = 0, **settings: Any) -> dict[str, np.ndarray]:
    """Target arrays (see the module docstring) of the given views, decomposed in one batch.

    Parameters
    ----------
    points_list : sequence of (N, 3) ndarray
        Views of equal point counts.
    seed : int
    **settings
        Overrides of :class:`sq2img.decompose.settings.DecomposeSettings`.

    Returns
    -------
    dict of ndarray
    """
    from sq2img.decompose import decompose_objects  # torch

    results = decompose_objects([np.asarray(p, np.float64) for p in points_list], seed=seed, **settings)
    count, n = len(points_list), len(points_list[0])
    out = _empty_targets(count, n)
    for b, (points, result) in enumerate(zip(points_list, results, strict=True)):
        out["points"][b] = (np.asarray(points) - result.centre) * result.factor
        for j, prim in enumerate(result.primitives[:WIDTH]):
            out["scale"][b, j] = np.asarray(prim.scale) * result.factor
            out["exponents"][b, j] = prim.exponents
            out["rotation"][b, j] = prim.rotation_matrix
            out["translation"][b, j] = (np.asarray(prim.translation) - result.centre) * result.factor
            out["active"][b, j] = True
        out["labels"][b] = np.minimum(result.assignment, WIDTH - 1)
        out["chamfer"][b] = result.chamfer
    return out


def make_shard(index: int, size: int, points: int, seed: int) -> dict[str, np.ndarray]:
    """Targets of ``size`` procedural views; shard ``index`` always draws the same objects."""
    from sq2img.decompose.network import data  # torch

    rng = np.random.default_rng([seed, index])
    views = []
    for _ in range(size):
        dense, normals = data.sample_object(data.random_parts(rng), 2 * points, rng)
        view, _ = data.augment(dense, normals, points, rng)
        views.append(view.astype(np.float64))
    return fit_views(views, seed=index)


def load_targets(folder: str | Path) -> dict[str, np.ndarray] | None:
    """Every shard in ``folder`` concatenated: dict of arrays as in the module docstring."""
    shards = sorted(Path(folder).glob("targets_*.npz"))
    if not shards:
        return None
    parts = [dict(np.load(path)) for path in shards]
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m sq2img.decompose.network.targets", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", required=True, help="folder of the shards")
    parser.add_argument("--count", type=int, default=2000, help="views in all")
    parser.add_argument("--shard", type=int, default=8, help="views per shard (decomposed in one batch)")
    parser.add_argument("--points", type=int, default=2048, help="points per view")
    parser.add_argument("--seed", type=int, default=2000, help="generator seed (evaluation uses 12345)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shards = -(-args.count // args.shard)
    start = time.time()
    for index in range(shards):
        path = out / f"targets_{index:05d}.npz"
        if path.exists():
            continue
        shard = make_shard(index, args.shard, args.points, args.seed)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as handle:
                np.savez(handle, allow_pickle=False, **shard)
        done = len(list(out.glob("targets_*.npz")))
        print(
            f"shard {index}: {done * args.shard} views, mean {shard['active'].sum(1).mean():.2f} primitives,"
            f" {time.time() - start:.0f} s",
            flush=True,
            file=sys.stderr,
        )


def _rotation(rng, max_tilt_deg=7.5):
    """A random rotation about z (any angle) after a small tilt, (3, 3)."""
    tilt = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg))
    c, s = np.cos(tilt), np.sin(tilt)
    tilt_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    a = rng.uniform(0.0, 2.0 * np.pi)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ tilt_x


def _view_mask(targets, index, rng, partial_prob):
    """Points kept in one view: all, or (with probability ``partial_prob``) the side facing a
    random viewpoint, when the targets carry normals (see :func:`generator_targets`)."""
    keep = np.ones(len(targets["points"][index]), bool)
    if "normals" in targets and rng.random() < partial_prob:
        view = rng.normal(size=3)
        view[2] = abs(view[2])
        facing = targets["normals"][index] @ (view / np.linalg.norm(view)) > -0.05
        if facing.sum() > len(keep) // 4:
            keep = facing
    return keep


def augmented_batch(
    targets: Mapping[str, np.ndarray],
    size: int,
    count: int,
    rng: np.random.Generator,
    partial_prob: float = 0.0,
    noise_max: float = 0.0,
) -> dict[str, "torch.Tensor"]:
    """A training batch of target views, each rotated (exactly: points and primitives alike),
    renormalised as the pipeline does (bounding-box centre, radius 0.5) and subsampled.

    Parameters
    ----------
    targets : dict of ndarray
        As :func:`load_targets` or :func:`generator_targets` returns.
    size : int
        Views in the batch.
    count : int
        Points per view.
    rng : numpy.random.Generator
    partial_prob : float
        Probability of a partial view (needs ``normals`` in ``targets``); a primitive left with
        under 2 % of the view's points is no longer a target, and its points are dropped.
    noise_max : float
        Upper bound of the Gaussian noise sigma added to the points (normalised units).

    Returns
    -------
    dict of torch.Tensor
        ``points`` (size, count, 3), ``labels`` (size, count) long, and the primitives
        ``scale``, ``exponents``, ``rotation``, ``translation``, ``active`` (size, P, ...).
    """
    import torch

    keys = ("points", "labels", "scale", "exponents", "rotation", "translation", "active")
    out: dict[str, list[np.ndarray]] = {key: [] for key in keys}
    for index in rng.integers(0, len(targets["points"]), size=size):
        keep = _view_mask(targets, index, rng, partial_prob)
        labels = targets["labels"][index].astype(np.int64)
        share = np.bincount(labels[keep], minlength=WIDTH) / keep.sum()
        active = targets["active"][index] & (share >= 0.02)
        keep &= active[labels]
        rot = _rotation(rng)
        points = targets["points"][index][keep].astype(np.float64) @ rot.T
        centre = 0.5 * (points.min(0) + points.max(0))
        factor = 0.5 / max(float(np.linalg.norm(points - centre, axis=1).max()), 1e-9)
        pick = rng.choice(len(points), size=count, replace=len(points) < count)
        noise = rng.normal(scale=rng.uniform(0.0, noise_max), size=(count, 3)) if noise_max else 0.0
        out["points"].append((points[pick] - centre) * factor + noise)
        out["labels"].append(labels[keep][pick])
        out["scale"].append(targets["scale"][index] * factor)
        out["exponents"].append(targets["exponents"][index])
        out["rotation"].append(rot @ targets["rotation"][index])
        out["translation"].append((targets["translation"][index] @ rot.T - centre) * factor)
        out["active"].append(active)
    tensors = {key: torch.as_tensor(np.stack(values)) for key, values in out.items()}
    for key in ("points", "scale", "exponents", "rotation", "translation"):
        tensors[key] = tensors[key].float()
    return tensors


def generator_targets(count: int, points: int, seed: int) -> dict[str, np.ndarray]:
    """Targets (as :func:`load_targets`) of procedural objects whose primitives are the generator's own.

    A procedural object is a union of superquadrics (:func:`sq2img.decompose.network.data.random_parts`),
    so its parts are an exact decomposition of its points, better than any fit and free to
    compute. Each object is sampled area-uniformly on its outer surface with every point's part,
    normalised as the pipeline does; parts with under 1 % of the points (buried) are dropped with
    their points. The arrays also hold ``normals`` (S, N, 3), for partial views.

    Parameters
    ----------
    count : int
        Objects.
    points : int
        Points per object.
    seed : int
        Generator seed (the real evaluation objects are never read).
    """
    from sq2img.decompose.network import data  # torch

    rng = np.random.default_rng(seed)
    out = {**_empty_targets(count, points), "normals": np.zeros((count, points, 3), np.float32)}
    for b in range(count):
        parts = data.random_parts(rng)[:WIDTH]
        dense, normals, part = data.sample_labelled(parts, 2 * points, rng)
        visible = np.bincount(part, minlength=len(parts)) >= 0.01 * len(part)
        keep = np.nonzero(visible[part])[0]
        pick = rng.choice(keep, size=points, replace=keep.size < points)
        _, centre, factor = data.normalise(dense[keep].astype(np.float64))
        out["points"][b] = (dense[pick] - centre) * factor
        out["normals"][b] = normals[pick]
        out["labels"][b] = part[pick]
        for j, prim in enumerate(parts):
            out["scale"][b, j] = prim["scale"] * factor
            out["exponents"][b, j] = prim["exponents"]
            out["rotation"][b, j] = prim["rotation"]
            out["translation"][b, j] = (prim["translation"] - centre) * factor
            out["active"][b, j] = visible[j]
    return out


if __name__ == "__main__":
    main()
