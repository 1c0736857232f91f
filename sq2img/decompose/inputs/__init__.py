"""Reading the decomposer's inputs (files are only read, never modified).

:mod:`.read` (point clouds, meshes, instance labels and mesh scenes into
:class:`~sq2img.decompose.inputs.read.ObjectCloud` values), :mod:`.ply` (a numpy-only reader of
point-only PLY files) and :mod:`.label_names` (instance names from string properties or a file).
"""
