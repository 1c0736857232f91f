"""Fitting superquadrics to normalised points, in torch.

:mod:`.geometry` (the superquadric's inside-outside function, surface samples, rotations),
:mod:`.primitives` (:class:`~sq2img.decompose.fit.primitives.PrimitiveBatch`, a typed batch of
primitives, and :class:`~sq2img.decompose.fit.primitives.Fit`), :mod:`.kmeans` (batched k-means
starts), :mod:`.refine` (Levenberg-Marquardt), :mod:`.structure` (growing and pruning
primitives), :mod:`.boxfit` (the one-box test), :mod:`.coverage` (the share of points a fit leaves
uncovered) and :mod:`.metrics` (the L2 Chamfer proxy and the evaluation Chamfer distances).
"""
