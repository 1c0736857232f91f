"""What the decomposer does, as one validated value: :class:`DecomposeSettings` and its presets.

Library errors name the field (``max_primitives=0: ...``); the CLI maps its flags to these fields
in one place (:mod:`sq2img.decompose.command`).
"""

import re
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, NoReturn

from sq2img.errors import Sq2imgError

_STARTS = re.compile(r"^(network|network-all|box|kmeans\d*)$")


@dataclass(frozen=True)
class DecomposeSettings:
    """Settings of :func:`sq2img.decompose.decompose_objects`, checked when built.

    Attributes
    ----------
    refine : bool
        Run the Levenberg-Marquardt refinement; without it the network's prediction (or the
        first start in ``init``) is returned as it is.
    max_primitives : int or None
        Keep at most this many primitives per object (those claiming the most points).
    init : tuple of str
        Starts: ``"network"`` (primitives with existence > 0.5), ``"network-all"`` (all 16
        predicted primitives as candidates), ``"kmeans"`` (a ``kmeans_k``-way k-means split),
        ``"kmeansN"`` (an N-way split) and ``"box"`` (one principal box). With several, all are
        refined in one batch (``select="after"``) or the best unrefined one is (``"before"``);
        each object keeps the fit with the lowest L2 Chamfer proxy (raised by 1% per primitive).
    kmeans_k : int
        Clusters of ``"kmeans"``.
    kmeans_restarts : int
        k-means seedings per object and start, the best (lowest sum of squared distances) kept.
    iterations : int
        LM iterations.
    lm_tolerance : float
        Every LM run stops early once two iterations in a row lowered no object's cost by more
        than this fraction (0 runs every iteration asked for). Off by default: 1e-3 made the
        default 1.3x faster but raised the real objects' L2 x100 from 0.0445 to 0.0468 (with the
        weights shipped before 2026-12-15 13:16).
    points_per_object : int
        Points of each object used by the network and LM (subsampled or repeated).
    prune_tolerance : float or None
        After LM, greedily drop primitives whose removal raises the Chamfer proxy by less than
        this fraction (then re-refine); ``None`` keeps every primitive LM kept.
    prune_iterations : int
        LM iterations after each pruning round.
    grow_threshold : float or None
        After LM, add primitives on clusters of points farther than this (normalised units, the
        object's radius being 0.5) from the fit, up to ``grow_limit`` primitives (or
        ``max_primitives``); ``None`` disables growing.
    grow_limit : int
        Growing stops at this many primitives.
    grow_rounds : int or None
        At most this many growing rounds (each adds at most one primitive per object).
    polish_iterations : int
        LM iterations on the chosen fit when several starts were tried or the fit was grown or
        pruned (0 to skip).
    polish_points : int or None
        Points of each object used by that polish; ``None`` uses ``points_per_object``.
    select : {"after", "before"}
        With several starts: refine them all and keep each object's best fit (``"after"``), or
        keep each object's best start by the proxy of the unrefined primitives and refine only it
        (``"before"``, one refinement instead of one per start).
    network_fallback : float or None
        The network gate: first refine only the network's start (``network_fallback_iterations``
        of LM, no growing, pruning or polish) and keep it for the objects whose L2 Chamfer proxy
        (normalised frame, radius 0.5) is at most this; only the others (the fallback) get every
        start of ``init`` as without the gate. Needs ``"network"`` and another start in ``init``.
        ``None`` (default) always uses every start: the shipped network is not good enough.
    network_fallback_iterations : int
        LM iterations of the network's fit that the gate judges (0: the network's prediction as it is).
    network_views : {1, 6, 24}
        Orientations the network sees each object in (one batch): 1 as given; 6 with each axis
        turned up; 24 all axis-aligned ones. Each object keeps the orientation whose prediction
        has the lowest L2 Chamfer proxy (the network was trained on upright objects; meshes often
        come y-up or lying on a side). With session 5's weights 6 took the network alone from L2
        x100 0.40 to 0.12 on procedural objects in random axis-aligned orientations (0.10 with
        24, at 4x its cost).
    one_box : bool
        First test the one-box hypothesis (:func:`sq2img.decompose.fit.boxfit.one_box`): an object
        whose points lie on one box or slab within the noise becomes that box, without the search.
    kmeans_frame : {"cluster", "object"}
        Axes of the k-means starts' primitives: each cluster's principal axes with exponents 0.5
        (``"cluster"``), or the object's own smallest box (:func:`sq2img.decompose.fit.boxfit.principal_box`)
        for all of them with box-like exponents 0.2 (``"object"``: the parts of furniture are
        boxes aligned with the piece, and a start tilted per cluster stays tilted).
    coverage_weight : float
        The choice between starts raises each proxy by this factor times the share of points no
        primitive comes near (:mod:`sq2img.decompose.fit.coverage`), so a fit with gaps loses; 0 turns
        it off. Tuned on the procedural set only (``benchmarks/tune_coverage.py``).
    seed : int
        Seed of the subsampling and of k-means.
    independent_objects : bool
        Make each object's fit depend on its own points only, not on the other objects fitted in
        the same batch: its subsample and k-means seeding are drawn from a generator seeded by
        ``seed`` and a hash of its points, and growing and pruning refine again only the objects
        they changed. Off by default (the single-object default's figures were measured without
        it; one object is its own batch anyway); on in the scene presets, whose choices between
        fits (:func:`sq2img.decompose.scenes.scan.decompose_clusters`) must not change with what
        else is in the scene.
    """

    refine: bool = True
    max_primitives: int | None = None
    init: tuple[str, ...] = ("network", "kmeans8")
    kmeans_k: int = 8
    kmeans_restarts: int = 3
    iterations: int = 10
    lm_tolerance: float = 0.0
    points_per_object: int = 2048
    prune_tolerance: float | None = 0.02
    prune_iterations: int = 4
    grow_threshold: float | None = 0.02
    grow_limit: int = 8
    grow_rounds: int | None = None
    polish_iterations: int = 15
    polish_points: int | None = 4096
    select: str = "after"
    network_fallback: float | None = None
    network_fallback_iterations: int = 10
    network_views: int = 6
    one_box: bool = True
    kmeans_frame: str = "cluster"
    coverage_weight: float = 2.0
    seed: int = 0
    independent_objects: bool = False

    def __post_init__(self) -> None:
        init = (self.init,) if isinstance(self.init, str) else tuple(self.init)
        object.__setattr__(self, "init", init)
        if not init:
            _fail("init", init, "give at least one start, e.g. 'network'")
        for name in init:
            if not isinstance(name, str) or not _STARTS.match(name) or name == "kmeans0":
                _fail("init", name, "use network, network-all, kmeans, kmeansN (N >= 1) or box")
        if self.max_primitives is not None:
            _positive("max_primitives", self.max_primitives)
        for name in ("kmeans_k", "kmeans_restarts", "points_per_object", "grow_limit"):
            _positive(name, getattr(self, name))
        for name in ("iterations", "prune_iterations", "polish_iterations", "network_fallback_iterations"):
            _count(name, getattr(self, name))
        for name in ("grow_rounds", "polish_points"):
            if getattr(self, name) is not None:
                _positive(name, getattr(self, name))
        if not (isinstance(self.lm_tolerance, int | float) and 0 <= self.lm_tolerance < 1):
            _fail("lm_tolerance", self.lm_tolerance, "give a fraction in [0, 1) (0 runs every iteration)")
        for name in ("prune_tolerance", "grow_threshold", "network_fallback"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int | float) and value >= 0 and value == value):
                _fail(name, value, "give a non-negative number or None to disable")
        if not (isinstance(self.coverage_weight, int | float) and self.coverage_weight >= 0):
            _fail("coverage_weight", self.coverage_weight, "give a non-negative number (0 turns the term off)")
        if isinstance(self.network_views, bool) or self.network_views not in (1, 6, 24):
            _fail("network_views", self.network_views, "use 1 (as given), 6 (each axis up) or 24 (all axis-aligned)")
        if self.kmeans_frame not in ("cluster", "object"):
            _fail("kmeans_frame", self.kmeans_frame, "use 'cluster' or 'object'")
        if self.select not in ("after", "before"):
            _fail("select", self.select, "use 'after' or 'before'")

    def replace(self, **changes: Any) -> "DecomposeSettings":
        """A copy with ``changes`` applied (and validated); unknown names are a clear error."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise Sq2imgError(f"decompose: unknown setting {unknown[0]!r}: use one of {', '.join(sorted(known))}")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """The settings as a plain dict (for logs and benchmarks)."""
        return asdict(self)

    @classmethod
    def preset(cls, name: str, **changes: Any) -> "DecomposeSettings":
        """A named preset (see :data:`PRESETS`) with ``changes`` applied."""
        if name not in PRESETS:
            raise Sq2imgError(f"decompose: unknown preset {name!r}: use one of {', '.join(PRESETS)}")
        return PRESETS[name].replace(**changes)


def _fail(name: str, value: object, fix: str) -> NoReturn:
    raise Sq2imgError(f"decompose: {name}={value!r}: {fix}")


def _positive(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        _fail(name, value, "must be a whole number of at least 1")


def _count(name, value):
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        _fail(name, value, "must be a whole number of at least 0")


# One object gets the multi-start default; a scene of several objects (and a scan's clusters, however
# many) gets "large-scene" (issue 12: the default on 6-8 objects took minutes and the example scenes
# must stay within 30 s end to end): one 12-way k-means start per object refined by LM on 1024
# points, without growing, pruning or the dense polish, which cost several times more per object.
# On the real test objects this gave L2 x100 0.054 (12 primitives) against 0.076 for an 8-way start
# and 0.108 for the better of the network's and a 6-way k-means (the previous preset): the shipped
# network never won that choice, so large scenes do not run (or load) it. Flat parts are boxes by
# the one-box test whatever the preset. Starts on the object's own box axes (kmeans_frame="object")
# took the example scenes' labelled scans from 6.6 % to 5.1 % wrong depth but the real objects from
# L2 x100 0.054 to 0.065 (over the 0.06 of issue 13), and changed neither the mesh nor the segmented
# path: so they stay a setting, not the preset. Issue 13 (50 objects in 8 s): LM was 3/4 of the
# 50-object decomposition; 6 LM iterations instead of 10 gave real objects L2 x100 0.0536 -> 0.0548
# (7: 0.0550 and 5: 0.0557 with one k-means seeding), the held-out procedural set 0.0516 -> 0.0531
# and the example scenes' scans about the same depth error (eval_scene_fidelity.py: labelled 3.98 ->
# 4.08 %, segmented 5.34 -> 5.37 % wrong) and the same look. One k-means seeding instead of 3 was
# faster still and scored as well (0.0553, 4.02 %) but split the labelled coffee table into round
# blobs without legs, and 2 seedings raised the labelled scans' error to 4.33 %: so 3 stay.
PRESETS = {
    # Issue 13 (one object in 3 s): with the network's 6 views it is a start worth keeping, so two
    # of the three k-means starts went and the polish takes 15 LM iterations instead of 30. Measured
    # 2026-12-15 (L2 x100; real objects / held-out procedural upright / turned): the previous default
    # 0.0417 / 0.0273 / 0.0347 at 2.7 s per object, with 6 views 0.0403 / 0.0281 / 0.0261, this one
    # 0.0424 / 0.0303 / 0.0273 at 1.4 s per object (network + 6-way k-means: 0.0419 / 0.0300 / 0.0263),
    # all with session 5's weights; with the weights fine-tuned after (organic shapes) 0.0414 / 0.0294 / 0.0285.
    "default": DecomposeSettings(),
    "large-scene": DecomposeSettings(
        init=("kmeans12",),
        iterations=6,
        grow_threshold=None,
        prune_tolerance=None,
        points_per_object=1024,
        polish_iterations=0,
        kmeans_frame="cluster",
        independent_objects=True,
    ),
    # One part of an object (a connected surface of a mesh node: a table top, a leg, a cushion):
    # most are one superquadric, so one principal box refined by LM (20 iterations), grown only
    # where points are left far (5 % of the radius: a part that is not convex). On the example
    # scenes' GLBs this took the mesh path's wrong depth from 6.6 % to 1.1 %
    # (benchmarks/eval_scene_fidelity.py); pruning and a polish changed nothing there.
    "part": DecomposeSettings(
        init=("box",),
        iterations=20,
        points_per_object=512,
        grow_threshold=0.05,
        grow_limit=4,
        prune_tolerance=None,
        polish_iterations=0,
        independent_objects=True,
    ),
}
# One box-like part cut from a scan's cluster (sq2img.decompose.scenes.boxparts): the "part" preset with
# 5 LM iterations instead of 20. On the example scenes' segmented scans (scan seeds 2026 and 7,
# benchmarks/eval_scene_fidelity.py --scan-seed; 20 iterations: decompose_clusters(part_settings=)
# in-process) 2, 5 and 10 iterations gave the same wrong depth (3.50 / 3.98 %), 20 gave
# 3.63 / 4.09 % and cost a quarter more time (the parts start on boxes on their points).
PRESETS["scan-part"] = PRESETS["part"].replace(iterations=5, kmeans_frame="object")


def preset_for(objects: int) -> str:
    """The preset's name for a run on ``objects`` objects: ``"default"`` for one, else ``"large-scene"``."""
    return "default" if objects <= 1 else "large-scene"


def resolve_settings(
    settings: DecomposeSettings | None, overrides: dict[str, Any] | None = None, objects: int = 1
) -> DecomposeSettings:
    """``settings`` (default: the preset for ``objects`` objects) with the field ``overrides`` applied.

    Raises
    ------
    Sq2imgError
        When ``settings`` is not a :class:`DecomposeSettings` (or an override is not a field).
    """
    if settings is None:
        settings = PRESETS[preset_for(objects)]
    elif not isinstance(settings, DecomposeSettings):
        raise Sq2imgError(f"decompose: settings={settings!r}: pass a DecomposeSettings (or keyword overrides)")
    return settings.replace(**overrides) if overrides else settings
