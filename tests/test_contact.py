"""Contact between objects: penetration depths, gaps below, drop / place / move until contact, the checks.

Lengths are compared within the documented precision (1 mm by default); references for rotated and
extreme-exponent primitives come from dense surface sampling.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from sq2img import contact
from sq2img import superquadric as sq
from sq2img.contact import ContactOptions, NothingBelowError
from sq2img.errors import Sq2imgError
from sq2img.rotation import axis_angle_quaternion
from sq2img.scene import Primitive, Scene, SceneObject, load_scene

EXAMPLES = sorted(Path(__file__).parent.parent.joinpath("examples").glob("*.sq.json"))
MM = 1e-3
BOX, ROUND, CYLINDER = (0.1, 0.1), (1.0, 1.0), (0.1, 1.0)


def thing(object_id, *parts, label=None, mount=None):
    """An object of ``(scale, exponents, centre[, quaternion])`` parts."""
    primitives = tuple(
        Primitive(tuple(s), tuple(e), tuple(q[0]) if q else (1.0, 0, 0, 0), tuple(c)) for s, e, c, *q in parts
    )
    return SceneObject(object_id, label or object_id, primitives, mount=mount)


def floor(top=0.0, half=3.0):
    return thing("floor", ((half, half, 0.05), BOX, (0, 0, top - 0.05)))


def table(x=0.0, y=0.0, top=0.76):
    legs = [
        ((0.02, 0.02, (top - 0.04) / 2), CYLINDER, (x + sx, y + sy, (top - 0.04) / 2))
        for sx in (-0.5, 0.5)
        for sy in (-0.3, 0.3)
    ]
    return thing("table", ((0.6, 0.4, 0.02), BOX, (x, y, top - 0.02)), *legs)


def ball(object_id="ball", centre=(0.0, 0.0, 0.5), radius=0.3, **kwargs):
    return thing(object_id, ((radius,) * 3, ROUND, centre), **kwargs)


def lowest(scene, object_id):
    return scene.object(object_id).bounds()[0]


# -- penetration depth ----------------------------------------------------------------------------------
@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 1, 1), (-2, 1, 3)])
def test_two_spheres_half_a_metre_wide_and_0_8_apart_interpenetrate_by_0_2(direction):
    offset = 0.8 * np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    scene = Scene(objects=(ball("a", (0, 0, 0), 0.5), ball("b", tuple(offset), 0.5)))
    assert contact.penetration_depth(scene, "a", "b") == pytest.approx(0.2, abs=MM)
    assert contact.penetration_depth(scene, "b", "a") == pytest.approx(0.2, abs=MM)


def test_depth_is_in_scene_units():
    scene = Scene(objects=(ball("a", (0, 0, 0), 50), ball("b", (80, 0, 0), 50)), units="cm")
    assert contact.penetration_depth(scene, "a", "b") == pytest.approx(20, abs=0.1)


@pytest.mark.parametrize("gap", [0.0, 0.2])
def test_touching_and_apart_objects_do_not_interpenetrate(gap):
    scene = Scene(objects=(ball("a", (0, 0, 0), 0.5), ball("b", (1.0 + gap, 0, 0), 0.5)))
    assert contact.penetration_depth(scene, "a", "b") <= MM


def _dense(primitive, count, resolution):
    """Random surface points and mesh vertices (which include every corner and pole), in the world."""
    local = sq.sample_surface(primitive.scale, primitive.exponents, count, seed=3, resolution=128)
    local = np.concatenate([local, sq.surface_grid(primitive.scale, primitive.exponents, resolution)])
    return local @ primitive.rotation_matrix.T + np.asarray(primitive.translation)


def _inside(primitive, points):
    local = (points - np.asarray(primitive.translation)) @ primitive.rotation_matrix
    return sq.inside_outside(local, primitive.scale, primitive.exponents) < 1


def dense_depth(first, second):
    """Deepest point of either surface inside the other, distances to dense samples of the other's surface.

    The deepest of 20 000 points, then of 200 000 more within 3 cm of it.
    """
    deepest = 0.0
    for source, other in ((first, second), (second, first)):
        surface = cKDTree(_dense(other, 60_000, 200))
        points = _dense(source, 20_000, 120)
        inner = points[_inside(other, points)]
        if not len(inner):
            continue
        depths = surface.query(inner)[0]
        near = _dense(source, 200_000, 8)
        near = near[np.linalg.norm(near - inner[np.argmax(depths)], axis=1) < 0.03]
        near = near[_inside(other, near)]
        deepest = max(deepest, depths.max(), surface.query(near)[0].max(initial=0.0))
    return deepest


def turned(axis, degrees):
    return tuple(axis_angle_quaternion(axis, degrees))


@pytest.mark.parametrize(
    "first, second",
    [
        (
            ((0.4, 0.3, 0.2), (0.1, 0.1), (0, 0, 0)),
            ((0.3, 0.3, 0.3), (1.9, 1.9), (0.55, 0.1, 0.05), turned((1, 1, 0), 30)),
        ),
        (
            ((0.4, 0.3, 0.2), (0.1, 1.9), (0, 0, 0), turned((0, 1, 1), 40)),
            ((0.5, 0.2, 0.3), (1.9, 0.1), (0.4, 0.3, 0.1), turned((1, 0, 2), 70)),
        ),
        (
            ((0.4, 0.3, 0.2), (1.0, 1.0), (0, 0, 0), turned((0, 1, 1), 40)),
            ((0.5, 0.2, 0.3), (0.1, 0.1), (0.5, 0.3, 0.1), turned((1, 0, 2), 70)),
        ),
    ],
    ids=["box-in-diamond", "rotated-extremes", "ellipsoid-in-rotated-box"],
)
def test_depth_agrees_with_dense_sampling_for_extreme_exponents_and_rotations(first, second):
    scene = Scene(objects=(thing("a", first), thing("b", second)))
    reference = dense_depth(scene.object("a").primitives[0], scene.object("b").primitives[0])
    assert reference > 0.05  # a real overlap
    assert contact.penetration_depth(scene, "a", "b") == pytest.approx(reference, abs=1.5 * MM)


# -- gaps and drops ----------------------------------------------------------------------------------------
def test_a_ball_dropped_onto_a_floor_slab_rests_on_its_top():
    scene = Scene(objects=(floor(), ball(centre=(0.4, -0.2, 0.5), radius=0.3)))
    assert contact.gap_below(scene, "ball") == (pytest.approx(0.2, abs=MM), "floor")
    dropped = contact.drop(scene, ["ball"])
    assert lowest(dropped, "ball")[2] == pytest.approx(0.0, abs=MM)
    assert lowest(dropped, "ball")[:2] == pytest.approx(lowest(scene, "ball")[:2])


def test_the_gap_is_measured_from_the_footprint_not_the_centre():
    # an L: a high arm far from the floor and a foot 5 cm above it; a rotated box's lowest corner
    ell = thing("ell", ((0.5, 0.1, 0.05), BOX, (0, 0, 1.0)), ((0.05, 0.1, 0.5), BOX, (0.45, 0, 0.55)))
    cube = thing("cube", ((0.2, 0.2, 0.2), BOX, (1.5, 1.5, 0.6), turned((1, 1, 0), 35)))
    scene = Scene(objects=(floor(), ell, cube))
    assert contact.gap_below(scene, "ell")[0] == pytest.approx(0.05, abs=MM)
    assert contact.gap_below(scene, "cube")[0] == pytest.approx(lowest(scene, "cube")[2], abs=MM)
    dropped = contact.drop(scene, ["cube"])
    assert lowest(dropped, "cube")[2] == pytest.approx(0.0, abs=MM)


def test_drop_lands_on_the_first_surface_below_and_stacks_bottom_up():
    scene = Scene(
        objects=(
            floor(),
            table().__class__("table", "table", table().primitives),
            ball(centre=(0.1, 0.1, 1.5), radius=0.1),
        )
    )
    lifted = scene.translate(["table"], (0, 0, 0.3))
    dropped = contact.drop(lifted, ["ball", "table"])  # the table first (it is lower), then the ball on it
    assert lowest(dropped, "table")[2] == pytest.approx(0.0, abs=MM)
    assert lowest(dropped, "ball")[2] == pytest.approx(0.76, abs=MM)


def test_drop_in_a_y_up_scene_in_centimetres():
    slab = thing("floor", ((300, 5, 300), BOX, (0, -5, 0)))
    scene = Scene(objects=(slab, ball(centre=(10, 50, 20), radius=30)), up="y", units="cm")
    assert lowest(contact.drop(scene, ["ball"]), "ball")[1] == pytest.approx(0.0, abs=0.1)


def test_beyond_the_floor_objects_rest_on_its_plane_and_without_a_floor_drop_refuses():
    scene = Scene(objects=(floor(half=1.0), ball(centre=(3.0, 0.0, 0.9), radius=0.2)))
    assert contact.gap_below(scene, "ball") == (pytest.approx(0.7, abs=MM), None)
    assert lowest(contact.drop(scene, ["ball"]), "ball")[2] == pytest.approx(0.0, abs=MM)
    alone = Scene(objects=(ball(),))
    assert contact.gap_below(alone, "ball") == (None, None)
    with pytest.raises(NothingBelowError, match="nothing below 'ball' to rest on and no floor"):
        contact.drop(alone, ["ball"])


def test_an_object_resting_on_another_stays_put():
    scene = Scene(objects=(floor(), table(), thing("box", ((0.1, 0.1, 0.1), BOX, (0.2, 0.1, 0.86)))))
    assert contact.drop(scene, ["box"]).object("box") == scene.object("box")


# -- place and move until contact --------------------------------------------------------------------------
def test_a_box_placed_on_a_table_rests_on_its_top_and_keeps_its_x_and_y():
    box = thing("box", ((0.1, 0.1, 0.1), BOX, (0.2, 0.1, 0.1)))
    scene = Scene(objects=(floor(), table(), box))
    placed = contact.place_on(scene, ["box"], ["table"])
    assert lowest(placed, "box")[2] == pytest.approx(0.76, abs=MM)
    assert placed.object("box").primitives[0].translation[:2] == box.primitives[0].translation[:2]  # exactly


def test_place_centres_what_is_not_over_the_target_or_goes_at_the_point():
    scene = Scene(objects=(floor(), table(x=1.0), thing("box", ((0.1, 0.1, 0.1), BOX, (-2.0, 0.5, 0.1)))))
    centred = contact.place_on(scene, ["box"], ["table"])
    assert centred.object("box").bounds().mean(axis=0)[:2] == pytest.approx([1.0, 0.0])
    assert lowest(centred, "box")[2] == pytest.approx(0.76, abs=MM)
    there = contact.place_on(scene, ["box"], ["table"], at=(1.3, -0.2))
    assert there.object("box").bounds().mean(axis=0) == pytest.approx([1.3, -0.2, 0.86], abs=MM)
    with pytest.raises(Sq2imgError, match=r"table is not below \(3, 3\)"):
        contact.place_on(scene, ["box"], ["table"], at=(3, 3))
    with pytest.raises(Sq2imgError, match="'table' cannot be placed on itself"):
        contact.place_on(scene, ["box", "table"], ["table"])


def test_move_until_contact_stops_at_the_wall_and_slides_along_the_floor():
    wall = thing("wall", ((0.05, 3, 1.5), BOX, (2.05, 0, 1.5)), label="wall")
    chair = thing(
        "chair",
        ((0.2, 0.2, 0.02), BOX, (0, 0, 0.45)),
        *[((0.02, 0.02, 0.215), CYLINDER, (sx, sy, 0.215)) for sx in (-0.18, 0.18) for sy in (-0.18, 0.18)],
    )
    scene = Scene(objects=(floor(), wall, chair))
    moved = contact.move_until_contact(scene, ["chair"], (5, 0, 0))
    assert moved.object("chair").bounds()[1][0] == pytest.approx(2.0, abs=MM)
    assert lowest(moved, "chair")[1:] == pytest.approx(lowest(scene, "chair")[1:])
    short = contact.move_until_contact(scene, ["chair"], (0.5, 0, 0))  # nothing on the way: the whole move
    assert lowest(short, "chair")[0] == pytest.approx(lowest(scene, "chair")[0] + 0.5)
    away = contact.move_until_contact(moved, ["chair"], (-1, 0, 0))  # touching the wall does not hold it back
    assert lowest(away, "chair")[0] == pytest.approx(lowest(moved, "chair")[0] - 1)
    assert contact.move_until_contact(moved, ["chair"], (1, 0, 0)).object("chair") == moved.object("chair")
    with pytest.raises(Sq2imgError, match="non-zero vector"):
        contact.move_until_contact(scene, ["chair"], (0, 0, 0))


# -- the checks --------------------------------------------------------------------------------------------
def bedroom():
    rug = thing("rug", ((1.2, 1.0, 0.004), BOX, (0, 0, 0.004)))
    bed = thing("bed", ((1.0, 0.8, 0.2), (0.2, 0.2), (0, 0, 0.2 + 0.008 - 0.006)))  # 6 mm into the rug
    shelf = thing("shelf", ((0.4, 0.15, 0.01), BOX, (2, 2.85, 1.2)), label="wall shelf")
    books = thing("books", ((0.1, 0.1, 0.1), BOX, (2, 2.85, 1.31 - 0.004)))  # 4 mm into the shelf
    walls = [
        thing("wall", ((3, 0.05, 1.5), BOX, (0, 3.05, 1.5)), label="wall"),
        thing("wall_2", ((0.05, 3, 1.5), BOX, (3.05, 0, 1.5)), label="wall"),
    ]
    return Scene(objects=(floor(), *walls, rug, bed, shelf, books))


def test_what_rests_within_tolerance_is_no_problem():
    assert contact.check_physics(bedroom()).problems == []


def test_interpenetration_and_floating_are_reported_once_each():
    scene = bedroom().add(thing("chair", ((0.2, 0.2, 0.4), BOX, (2.83, -1, 0.4))))  # 3 cm into wall_2
    scene = scene.add(ball("lamp", (-2.0, 0.0, 0.4), 0.2))  # floats 20 cm above the floor
    report = contact.check_physics(scene)
    assert [(p.first, p.second) for p in report.interpenetrations] == [("wall_2", "chair")]
    assert report.interpenetrations[0].depth == pytest.approx(0.03, abs=MM)
    assert [(f.object, f.below) for f in report.floating] == [("lamp", "floor")]
    assert report.floating[0].gap == pytest.approx(0.2, abs=MM)
    assert report.lines() == [
        "wall_2 and chair interpenetrate by 3.0 cm (more than the 1.0 cm tolerance); move one out of the other",
        'lamp floats 20.0 cm above \'floor\' (more than the 1.0 cm tolerance); drop it, or give it "mount": "wall"'
        ' or "ceiling" if it hangs',
    ]
    assert report.objects == {"wall_2", "chair", "lamp"}
    assert report.summary() == (
        "2 objects interpenetrate (by more than 1.0 cm), 1 float (more than 1.0 cm above what is below them)"
    )
    loose = contact.check_physics(scene, ContactOptions(contact_tolerance=0.05, float_tolerance=0.25))
    assert loose.problems == []


def test_mounted_things_and_the_shell_do_not_float_unless_mounted_on_the_floor():
    hung = [
        ball("painting", (0, 2.9, 1.5), 0.05),
        ball("clock", (1, 2.9, 1.5), 0.05, label="Wall Clock"),
        ball("lantern", (-1, 0, 2.0), 0.1, mount="ceiling"),
        ball("picture", (-2, 2.9, 1.5), 0.05, mount="floor"),  # the label says wall; the field says floor
    ]
    scene = bedroom()
    for obj in hung:
        scene = scene.add(obj)
    assert [f.object for f in contact.check_physics(scene).floating] == ["picture"]
    assert ContactOptions(wall_labels=("Picture",)).floats_checked(scene.object("painting"))
    assert not ContactOptions().floats_checked(scene.object("wall"))


def test_an_object_sunk_into_the_floor_interpenetrates_rather_than_floats():
    scene = Scene(
        objects=(
            floor(),
            thing("pot", ((0.1, 0.1, 0.1), CYLINDER, (0, 0, 0.05)), ((0.2, 0.2, 0.2), ROUND, (0, 0, 0.5))),
        )
    )
    report = contact.check_physics(scene)
    assert [p.second for p in report.interpenetrations] == ["pot"] and report.floating == ()


def test_settle_drops_what_floats_and_leaves_what_hangs():
    scene = Scene(
        objects=(
            floor(),
            table().__class__("table", "table", table().primitives),
            ball("vase", (0.1, 0.1, 1.2), 0.1),
            ball("tv", (2, 2, 1.5), 0.2, label="tv"),
        )
    ).translate(["table"], (0, 0, 0.05))
    settled = contact.settle(scene)
    assert lowest(settled, "table")[2] == pytest.approx(0, abs=MM)
    assert lowest(settled, "vase")[2] == pytest.approx(0.76, abs=MM)
    assert settled.object("tv") == scene.object("tv")
    assert contact.check_physics(settled).problems == []


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_the_example_scenes_are_physical(path):
    assert contact.check_physics(load_scene(path)).lines() == []


@pytest.mark.parametrize(
    "options, parameter",
    [
        ({"contact_tolerance": -0.01}, "`contact_tolerance`"),
        ({"float_tolerance": float("nan")}, "`float_tolerance`"),
        ({"precision": 0}, "`precision`"),
        ({"spacing": 0.01, "precision": 0.02}, "`precision`"),
        ({"wall_labels": "painting"}, "`wall_labels`"),
    ],
)
def test_options_are_checked_and_errors_name_the_parameter(options, parameter):
    with pytest.raises(Sq2imgError, match=parameter):
        ContactOptions(**options)


def test_labels_are_matched_however_they_are_written():
    assert contact.normalised_label("  Wall-Clock ") == "wall_clock"
    assert {"painting", "mirror", "tv", "curtains", "wall_shelf"} <= contact.WALL_LABELS
    assert {"chandelier", "ceiling_lamp"} <= contact.CEILING_LABELS and contact.SHELL_LABELS == {
        "floor",
        "wall",
        "ceiling",
    }
