"""Whole scenes from scans without instance labels.

:mod:`.segment` (structural planes by RANSAC, objects by DBSCAN), :mod:`.shell` (floor, ceiling
and walls as thin boxes), :mod:`.boxparts` (upright box-like parts of a cluster),
:mod:`.viewcheck` (the depth disagreement between a fit and its points) and :mod:`.scan`
(:func:`~sq2img.decompose.scenes.scan.decompose_scan`, which joins them with the pipeline).
"""
