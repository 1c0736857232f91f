"""What contact measures tolerate: the options, the label lists, and the options' lengths in scene units."""

from dataclasses import dataclass

from ..errors import Sq2imgError
from ..scene import Scene, SceneObject

SHELL_LABELS = frozenset({"floor", "wall", "ceiling"})
"""Labels of the room shell: never floating, and pairs of shell objects (walls meeting) never interpenetrate."""

WALL_LABELS = frozenset(
    {
        "painting",
        "picture",
        "picture_frame",
        "frame",
        "poster",
        "photo",
        "artwork",
        "mirror",
        "clock",
        "wall_clock",
        "tv",
        "television",
        "wall_shelf",
        "floating_shelf",
        "curtain",
        "curtains",
        "blinds",
        "window",
        "radiator",
        "wall_lamp",
        "sconce",
        "wall_cabinet",
        "whiteboard",
        "air_conditioner",
        "towel_rail",
        "coat_hook",
    }
)
"""Labels of things hung on walls, exempt from the floating check unless their ``mount`` is ``floor``."""

CEILING_LABELS = frozenset(
    {"ceiling_lamp", "ceiling_light", "pendant_lamp", "pendant_light", "chandelier", "ceiling_fan", "smoke_detector"}
)
"""Labels of things hung from the ceiling, exempt from the floating check unless their ``mount`` is ``floor``."""


def normalised_label(label: str) -> str:
    """A label as the label lists hold it: lower case, spaces and hyphens as ``_`` (``Wall Clock``: ``wall_clock``)."""
    return "_".join(label.strip().lower().replace("-", " ").split())


@dataclass(frozen=True)
class ContactOptions:
    """How contact is measured and what the checks tolerate (lengths in metres, whatever the scene's units).

    Attributes
    ----------
    contact_tolerance : float
        Interpenetration up to this depth is contact, not a problem (a rug under a bed, books on a
        shelf). Default 1 cm.
    float_tolerance : float
        A gap below an object up to this is resting, not floating. Default 1 cm.
    precision : float
        Depths, gaps and resting positions are found to within this. Default 1 mm.
    spacing : float
        Target distance between surface samples (large primitives get at most 33 per axis).
        Default 5 cm.
    wall_labels, ceiling_labels : frozenset of str
        Labels exempt from the floating check (:data:`WALL_LABELS`, :data:`CEILING_LABELS`).
    strict : bool
        Whether callers that check (``sq2img validate --physical``, edit scripts) treat problems as errors.
    """

    contact_tolerance: float = 0.01
    float_tolerance: float = 0.01
    precision: float = 0.001
    spacing: float = 0.05
    wall_labels: frozenset = WALL_LABELS
    ceiling_labels: frozenset = CEILING_LABELS
    strict: bool = False

    def __post_init__(self):
        limits = {
            "contact_tolerance": (0.0, 10.0),
            "float_tolerance": (0.0, 10.0),
            "precision": (1e-5, 0.1),
            "spacing": (1e-3, 10.0),
        }
        for name, (low, high) in limits.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
                raise Sq2imgError(f"`{name}` must be a number of metres in [{low:g}, {high:g}], got {value!r}")
        if not isinstance(self.strict, bool):
            raise Sq2imgError(f"`strict` must be True or False, got {self.strict!r}")
        if self.precision > self.spacing:
            raise Sq2imgError(f"`precision` ({self.precision:g} m) must not exceed `spacing` ({self.spacing:g} m)")
        for name in ("wall_labels", "ceiling_labels"):
            labels = getattr(self, name)
            if isinstance(labels, str) or not all(isinstance(label, str) for label in labels):
                raise Sq2imgError(f"`{name}` must be a collection of label strings, got {labels!r}")
            object.__setattr__(self, name, frozenset(normalised_label(label) for label in labels))

    def floats_checked(self, obj: SceneObject) -> bool:
        """Whether ``obj`` must rest on something: not the room shell, nor mounted on a wall or ceiling.

        Its ``mount`` decides when set (``"floor"``: checked, ``"wall"``/``"ceiling"``: exempt), else its label.
        """
        if obj.mount is not None:
            return obj.mount == "floor"
        label = normalised_label(obj.label)
        return label not in SHELL_LABELS | self.wall_labels | self.ceiling_labels


@dataclass(frozen=True)
class Lengths:
    """The options' lengths in scene units."""

    contact: float
    floating: float
    precision: float
    spacing: float

    @classmethod
    def of(cls, scene: Scene, options: ContactOptions) -> "Lengths":
        unit = scene.metres_per_unit
        values = (options.contact_tolerance, options.float_tolerance, options.precision, options.spacing)
        return cls(*(value / unit for value in values))

    @property
    def newton(self) -> float:
        """Newton steps stop below this."""
        return self.precision / 8

    @property
    def touching(self) -> float:
        """A point this close to a surface touches it."""
        return self.precision / 2
