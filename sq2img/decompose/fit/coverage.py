"""Coverage of a cloud by a fit: the share of points no primitive comes near (the gaps of a fit).

The Chamfer proxy (:func:`sq2img.decompose.fit.metrics.chamfer_proxy`) averages squared distances, so a
fit of six tiles with thin gaps between them can score as well as one slab. The gaps are what a
depth image shows (holes), so the choice between fits also counts the points left uncovered.
"""

import torch

from sq2img.decompose.fit import geometry
from sq2img.decompose.fit.primitives import PrimitiveBatch


def coverage_tolerance(points: torch.Tensor, factor: float = 2.0, floor: float = 0.01) -> torch.Tensor:
    """Per-object tolerance (B,): ``factor`` x the median nearest-neighbour spacing, at least ``floor``.

    Parameters
    ----------
    points : (B, N, 3) torch.Tensor
        Normalised points (object radius 0.5): ``floor`` 0.01 is 1 % of the object's diameter.
    """
    spacings = []
    with torch.no_grad():
        for cloud in points.float():  # one (N, N) distance matrix at a time
            d = torch.cdist(cloud, cloud)
            d[d < 1e-9] = float("inf")  # itself, and the repeats of a cloud smaller than the batch
            spacings.append(d.amin(-1).median())  # symmetric: the last axis reduces fastest
    spacing = torch.stack(spacings)
    spacing = torch.where(torch.isfinite(spacing), spacing, torch.zeros_like(spacing))  # all points identical
    return (factor * spacing).clamp_min(floor).to(points.dtype)


def uncovered_share(points: torch.Tensor, primitives: PrimitiveBatch, tolerance: torch.Tensor) -> torch.Tensor:
    """Share (B,) of each object's points outside every active primitive grown by ``tolerance``.

    A point counts as covered when it lies inside some primitive whose semi-axes are lengthened
    by the tolerance (a dilation that is exact on the flat faces of box-like primitives).

    Parameters
    ----------
    points : (B, N, 3) torch.Tensor
    primitives : sq2img.decompose.fit.primitives.PrimitiveBatch
    tolerance : (B,) torch.Tensor

    Returns
    -------
    (B,) torch.Tensor
    """
    with torch.no_grad():
        p = primitives.to(dtype=points.dtype)
        local = geometry.to_local(points, p.rotation, p.translation)  # (B, P, N, 3)
        grown = (p.scale + tolerance[:, None, None].to(points.dtype))[:, :, None, :]
        log_f = geometry.log_inside_outside(local, grown, p.exponents[:, :, None, :])
        inside = (log_f <= 0) & p.active[:, :, None]
        return (~inside.any(1)).to(points.dtype).mean(1)
