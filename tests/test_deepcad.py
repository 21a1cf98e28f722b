"""Programs <-> official Img2CAD/DeepCAD rows (freecad_img2cad.deepcad) and cad.h5 files (img2cad.deepcad_h5)."""

import argparse
import glob
import math
import os

import h5py
import numpy as np
import pytest

from conftest import EXAMPLES
from freecad_img2cad import deepcad, frames, planar, program
from freecad_img2cad.program import (Arc, Circle, Extent, Extrusion, Line, Loop, Part, Plane, Profile, Program,
                                     ProgramError, Symmetry)
from img2cad import deepcad_h5

# ----------------------------------------------------------------------------- programs


def rect(w, h, x0=0.0, y0=0.0):
    return Loop((x0, y0), (Line((x0 + w, y0)), Line((x0 + w, y0 + h)), Line((x0, y0 + h)), Line((x0, y0))))


def circle(r, c=(0.0, 0.0)):
    return Loop(None, (Circle(c, r),))


# a CCW outline with an outward (positive) and an inward (negative sweep) arc
BULGED = Loop((-100.0, -50.0), (Line((100.0, -50.0)), Arc((100.0, 50.0), 180.0), Line((-100.0, 50.0)),
                                Arc((-100.0, -50.0), -60.0)))


def ext(loops, origin=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0), extent=("one_sided", 20.0), op="new"):
    return Extrusion(Plane(origin, rotation), Profile(loops[0], tuple(loops[1:])), Extent(*extent), op)


def chair():
    seat = Part("seat", 0, (ext([BULGED, circle(10.0, (-40.0, 0.0)), circle(8.0, (40.0, 0.0))],
                                (0.0, 0.0, 430.0)),))
    back = Part("back", 0, (
        ext([rect(300.0, 400.0, -150.0, 0.0)], (0.0, 120.0, 450.0), (0.0, 90.0, 0.0), ("two_sided", 12.0, 8.0)),
        ext([circle(30.0, (0.0, 200.0))], (0.0, 120.0, 450.0), (0.0, 90.0, 0.0), ("symmetric", 50.0), "cut"),
        ext([rect(40.0, 20.0)], (0.0, 100.0, 860.0), (0.0, 0.0, 0.0), ("one_sided", 30.0), "join"),
    ))
    legs = tuple(Part("leg", i, (ext([circle(15.0)], (x, y, 0.0), (yaw, pitch, roll), ("one_sided", 430.0)),))
                 for i, x, y, yaw, pitch, roll in
                 [(0, -120.0, -100.0, 0.0, 4.0, 0.0), (1, 120.0, -100.0, 17.3, -33.1, 71.9), (9, 0.0, 100.0, 0.0, 0.0, 0.0)])
    support = Part("arm_support", 0, (ext([rect(30.0, 200.0)], (-200.0, -80.0, 450.0), (-45.0, 90.0, 30.0),
                                          ("one_sided", 25.0)),))
    prog = Program("chair", (seat, back) + legs + (support,), Symmetry("reflection", (0.0, 10.0, 0.0), (1.0, 0.0, 0.0)))
    program.validate(prog)
    return prog


def table():
    top = Part("top", 0, (ext([circle(400.0)], (0.0, 0.0, 720.0), extent=("one_sided", 30.0)),
                          ext([rect(100.0, 100.0, -50.0, -50.0)], (0.0, 0.0, 725.0), extent=("one_sided", 5.0), op="cut")))
    leg = Part("leg", 0, (ext([rect(40.0, 720.0, -20.0, 0.0)], (0.0, 0.0, 0.0), (90.0, 0.0, 90.0), ("symmetric", 20.0)),))
    prog = Program("table", (top, leg), Symmetry("rotational", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 4))
    program.validate(prog)
    return prog


def centred(prog):
    """The program moved the way an import places it: footprint centre at the origin, floor at z = 0."""
    lo, hi = program.bounding_box(prog)
    return program.transformed(prog, translation=(-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]))


def largest_side(prog):
    lo, hi = program.bounding_box(prog)
    return max(hi[i] - lo[i] for i in range(3))


def close(a, b, tol, what):
    assert len(a) == len(b), what
    assert all(abs(x - y) <= tol for x, y in zip(a, b)), "%s: %r != %r" % (what, a, b)


def assert_same(a, b, mm=1e-6, deg=1e-6):
    """Equal programs up to mm in lengths and deg in angles (plane rotations compared as matrices)."""
    assert a.category == b.category
    assert (a.symmetry.type, a.symmetry.order) == (b.symmetry.type, b.symmetry.order)
    close(a.symmetry.origin, b.symmetry.origin, mm, "symmetry origin")
    close(a.symmetry.vector, b.symmetry.vector, math.radians(deg), "symmetry vector")
    parts_a, parts_b = {p.name: p for p in a.parts}, {p.name: p for p in b.parts}
    assert sorted(parts_a) == sorted(parts_b)
    for name, pa in parts_a.items():
        pb = parts_b[name]
        assert len(pa.extrusions) == len(pb.extrusions), name
        for k, (ea, eb) in enumerate(zip(pa.extrusions, pb.extrusions)):
            where = "%s extrusion %d" % (name, k)
            assert (ea.operation, ea.extent.type) == (eb.operation, eb.extent.type), where
            close((ea.extent.distance, ea.extent.distance2), (eb.extent.distance, eb.extent.distance2), mm, where)
            close(ea.plane.origin, eb.plane.origin, mm, where + " origin")
            close(sum(ea.plane.matrix, ()), sum(eb.plane.matrix, ()), math.radians(deg), where + " rotation")
            assert len(ea.profile.loops) == len(eb.profile.loops), where
            for la, lb in zip(ea.profile.loops, eb.profile.loops):
                assert (la.start is None) == (lb.start is None), where
                if la.start is not None:
                    close(la.start, lb.start, mm, where + " start")
                assert [type(c) for c in la.curves] == [type(c) for c in lb.curves], where
                for ca, cb in zip(la.curves, lb.curves):
                    if isinstance(ca, Circle):
                        close(ca.center + (ca.radius,), cb.center + (cb.radius,), mm, where + " circle")
                    else:
                        close(ca.end, cb.end, mm, where + " end")
                    if isinstance(ca, Arc):
                        close((ca.sweep,), (cb.sweep,), deg, where + " sweep")


def exact(norm_like=1000.0):
    """A Normalisation that maps official units to mm by a plain factor, without moving anything."""
    return deepcad.Normalisation(norm_like, (0.0, 0.0, 0.0))


def row(command, values=()):
    return [float(command)] + [float(v) for v in values] + [-1.0] * (16 - len(values))


def ext_row(theta, phi, gamma, origin, e1, e2=0.0, b=0, u=0):
    return row(deepcad.EXT, (-1, -1, -1, -1, -1, theta, phi, gamma) + tuple(origin) + (1.0, e1, e2, b, u))


SQUARE_ROWS = [row(deepcad.SOL), row(deepcad.LINE, (0.3, 0.0)), row(deepcad.LINE, (0.3, 0.3)),
               row(deepcad.LINE, (0.0, 0.3)), row(deepcad.LINE, (0.0, 0.0))]


# ----------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("make", [chair, table])
def test_rows_round_trip_is_exact_with_the_normalisation(make):
    prog = make()
    rows, norm = deepcad.to_rows(prog)
    assert_same(deepcad.from_rows(rows, prog.category, normalisation=norm), prog)


@pytest.mark.parametrize("make", [chair, table])
def test_rows_round_trip_to_a_given_size_recentres_on_the_footprint(make):
    prog = make()
    rows, _ = deepcad.to_rows(prog)
    back = deepcad.from_rows(rows, prog.category, size_mm=largest_side(prog))
    assert back.symmetry == Symmetry()  # the official rows carry none
    assert_same(back, program.Program(prog.category, centred(prog).parts))


def test_without_a_size_the_category_default_applies():
    rows, _ = deepcad.to_rows(chair())
    back = deepcad.from_rows(rows, "chair")
    lo, hi = program.bounding_box(back)
    assert max(hi[i] - lo[i] for i in range(3)) == pytest.approx(900.0)
    assert (lo[0] + hi[0], lo[1] + hi[1], lo[2]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


@pytest.mark.parametrize("make", [chair, table])
def test_cad_h5_round_trip(make, tmp_path):
    prog = make()
    path = str(tmp_path / "cad.h5")
    deepcad_h5.write(prog, path)
    assert_same(deepcad_h5.read(path, prog.category), prog)
    resized = deepcad_h5.read(path, prog.category, size_mm=2 * largest_side(prog))
    assert_same(resized, program.scaled(centred(prog), 2.0))


EXAMPLE_FILES = sorted(glob.glob(os.path.join(EXAMPLES, "*.img2cad.json")))


@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=[os.path.basename(p) for p in EXAMPLE_FILES])
def test_examples_round_trip_through_rows_and_cad_h5(path, tmp_path):
    prog = program.load(path)
    rows, norm = deepcad.to_rows(prog)
    assert_same(deepcad.from_rows(rows, prog.category, normalisation=norm), prog)
    h5 = str(tmp_path / "cad.h5")
    deepcad_h5.write(prog, h5)
    assert_same(deepcad_h5.read(h5, prog.category), prog)


# ----------------------------------------------------------------------------- the row format


def test_keys_are_official_names_in_natural_order():
    rows, _ = deepcad.to_rows(chair())
    assert list(rows) == ["arm support 1", "back 1", "leg 1", "leg 2", "leg 10", "seat 1"]


def test_row_columns_follow_the_official_layout():
    prog = chair()
    rows, norm = deepcad.to_rows(prog)
    s = norm.mm_per_unit
    assert s == pytest.approx(largest_side(prog) / 0.75)
    seat = rows["seat 1"]
    assert [int(r[0]) for r in seat] == [deepcad.SOL, 0, 1, 0, 1, deepcad.SOL, 2, deepcad.SOL, 2, deepcad.EXT]
    assert seat[0] == [4.0] + [-1.0] * 16
    assert seat[1] == row(0, (100.0 / s, -50.0 / s))
    assert seat[2] == row(1, (100.0 / s, 50.0 / s, 180.0, 1.0))  # counter-clockwise: f = 1
    assert seat[4] == row(1, (-100.0 / s, -50.0 / s, 60.0, 0.0))  # clockwise: f = 0, alpha = |sweep|
    assert seat[6] == row(2, (-40.0 / s, 0.0, -1.0, -1.0, 10.0 / s))
    assert seat[9][12:] == [1.0, 20.0 / s, 0.0, 0.0, 0.0]  # s = 1, e1, e2, NewBody, OneSide
    back = [r for r in rows["back 1"] if r[0] == deepcad.EXT]
    assert [r[13:] for r in back] == [[12.0 / s, 8.0 / s, 0.0, 2.0], [50.0 / s, 0.0, 2.0, 1.0], [30.0 / s, 0.0, 1.0, 0.0]]


def test_exported_plane_angles_by_hand():
    # our seat plane: normal +Z, x +X -> theirs: normal +y, x +x; so theta = phi = 90 deg and
    # x = x_ref cos(gamma) + y_ref sin(gamma) with x_ref = (0, 0, -1), y_ref = (-1, 0, 0): gamma = -90 deg
    rows, _ = deepcad.to_rows(chair())
    close(rows["seat 1"][-1][6:9], (math.pi / 2, math.pi / 2, -math.pi / 2), 1e-12, "seat plane")


def test_imported_plane_frame_origin_and_box_by_hand():
    # theta = phi = 90 deg, gamma = 0: normal their +y = our +Z, x their (0, 0, -1) = our +Y.
    # Origin (0.1, 0.2, 0.3) is our (0.1, -0.3, 0.2); the 0.3 x 0.3 x 0.15 box spans
    # X [-0.2, 0.1], Y [-0.3, 0], Z [0.2, 0.35]; at 600 mm for the largest side that is 2000 mm a unit.
    rows = {"seat 1": SQUARE_ROWS + [ext_row(math.pi / 2, math.pi / 2, 0.0, (0.1, 0.2, 0.3), 0.15)]}
    prog = deepcad.from_rows(rows, "chair", size_mm=600.0)
    plane = prog.parts[0].extrusions[0].plane
    close(plane.normal, (0.0, 0.0, 1.0), 1e-12, "normal")
    close(plane.x_axis, (0.0, 1.0, 0.0), 1e-12, "x axis")
    close(plane.origin, (300.0, -300.0, 0.0), 1e-9, "origin")
    close(sum(program.bounding_box(prog), ()), (-300.0, -300.0, 0.0, 300.0, 300.0, 300.0), 1e-9, "box")
    assert prog.parts[0].extrusions[0].extent == Extent("one_sided", 300.0)


def test_a_front_facing_official_plane():
    # theta = 0: normal their +z = our -Y (their front faces +z); gamma = 90 deg turns x onto their +y = our +Z
    rows = {"back 1": SQUARE_ROWS + [ext_row(0.0, 0.0, math.pi / 2, (0.0, 0.0, 0.0), 0.02)]}
    plane = deepcad.from_rows(rows, "chair", normalisation=exact()).parts[0].extrusions[0].plane
    close(plane.normal, (0.0, -1.0, 0.0), 1e-12, "normal")
    close(plane.x_axis, (0.0, 0.0, 1.0), 1e-12, "x axis")


def official_arc_centre(start, end, alpha_deg, f):
    """method.md 2.3: centre = chord midpoint - p r cos(alpha/2), p = (c_y, -c_x)/|c|, negated when f = 0."""
    cx, cy = end[0] - start[0], end[1] - start[1]
    chord = math.hypot(cx, cy)
    half = math.radians(alpha_deg) / 2
    r = chord / (2 * math.sin(half))
    sign = 1.0 if f == 1 else -1.0
    px, py = sign * cy / chord, -sign * cx / chord
    return ((start[0] + end[0]) / 2 - px * r * math.cos(half), (start[1] + end[1]) / 2 - py * r * math.cos(half))


def official_arc_mid(start, end, alpha_deg, f):
    """method.md 2.3: rotate (start - centre) when f = 1, (end - centre) when f = 0, by alpha/2."""
    c = official_arc_centre(start, end, alpha_deg, f)
    p = start if f == 1 else end
    a = math.radians(alpha_deg) / 2
    dx, dy = p[0] - c[0], p[1] - c[1]
    return (c[0] + dx * math.cos(a) - dy * math.sin(a), c[1] + dx * math.sin(a) + dy * math.cos(a))


def test_arc_flag_and_centre_match_the_official_formula():
    # a D shape: its last arc closes the loop at (0, 0), where the first line starts
    arcs = [((0.2, 0.0), (0.2, 0.2), 180.0, 1), ((0.0, 0.2), (0.0, 0.0), 60.0, 0)]
    rows = [row(deepcad.SOL), row(0, (0.2, 0.0)), row(1, (0.2, 0.2, 180.0, 1)), row(0, (0.0, 0.2)),
            row(1, (0.0, 0.0, 60.0, 0)), ext_row(0.0, 0.0, 0.0, (0.0, 0.0, 0.0), 0.05)]
    loop = deepcad.from_rows({"seat 1": rows}, "chair", normalisation=exact()).parts[0].extrusions[0].profile.outer
    assert loop.start == (0.0, 0.0)
    imported = [(start, c) for start, c in loop.segments() if isinstance(c, Arc)]
    assert [c.sweep for _, c in imported] == [180.0, -60.0]  # f = 1 counter-clockwise, f = 0 clockwise
    for (start, c), (s0, e0, alpha, f) in zip(imported, arcs):
        expected = official_arc_centre(s0, e0, alpha, f)
        close(planar.arc_center(start, c.end, c.sweep), (expected[0] * 1000, expected[1] * 1000), 1e-9, "centre")
        mid = official_arc_mid(s0, e0, alpha, f)
        close(planar.arc_mid(start, c.end, c.sweep), (mid[0] * 1000, mid[1] * 1000), 1e-9, "mid point")
    close(official_arc_centre((0.0, 0.2), (0.0, 0.0), 60.0, 0), (-0.1 * math.sqrt(3), 0.1), 1e-12, "hand centre")


def test_clockwise_official_loops_become_counter_clockwise():
    clockwise = [row(deepcad.SOL), row(0, (0.0, 0.3)), row(0, (0.3, 0.3)), row(1, (0.3, 0.0, 90.0, 0)), row(0, (0.0, 0.0))]
    loop = deepcad.from_rows({"seat 1": clockwise + [ext_row(0, 0, 0, (0, 0, 0), 0.02)]}, "chair",
                             normalisation=exact()).parts[0].extrusions[0].profile.outer
    assert planar.signed_area(loop.polygon()) > 0
    points = [loop.start] + [c.end for c in loop.curves]
    assert sorted((round(x, 9), round(y, 9)) for x, y in points[1:]) == [(0, 0), (0, 300), (300, 0), (300, 300)]
    arc = [c for c in loop.curves if isinstance(c, Arc)][0]
    close(arc.end + (arc.sweep,), (300.0, 300.0, 90.0), 1e-9, "the same arc, walked the other way")


def test_operations_keep_cuts_and_follow_the_first_is_new_rule():
    part = (SQUARE_ROWS + [ext_row(0, 0, 0, (0, 0, 0), 0.02, b=1)]  # a first Join starts the part
            + SQUARE_ROWS + [ext_row(0, 0, 0, (0, 0, 0.02), 0.02, b=0)]  # a later NewBody joins it
            + [row(deepcad.SOL), row(2, (0.15, 0.15, -1, -1, 0.05)), ext_row(0, 0, 0, (0, 0, 0), 0.1, 0.1, b=2, u=2)])
    exts = deepcad.from_rows({"seat 1": part}, "chair", normalisation=exact()).parts[0].extrusions
    assert [(e.operation, e.extent.type) for e in exts] == [("new", "one_sided"), ("join", "one_sided"), ("cut", "two_sided")]
    assert exts[2].extent == Extent("two_sided", 100.0, 100.0)


def test_negative_official_extents_cover_the_same_span():
    rows = {"seat 1": SQUARE_ROWS + [ext_row(0.0, 0.0, 0.0, (0.0, 0.0, 0.5), -0.1)],
            "leg 1": SQUARE_ROWS + [ext_row(0.0, 0.0, 0.0, (0.0, 0.0, 0.5), -0.05, u=1)]}
    prog = deepcad.from_rows(rows, "chair", normalisation=exact())
    seat, leg = prog.part("seat").extrusions[0], prog.part("leg").extrusions[0]
    assert seat.extent == Extent("one_sided", 100.0)
    close(seat.plane.origin, (0.0, -400.0, 0.0), 1e-9, "moved to the far end")  # their z 0.5 - 0.1, our -Y
    assert leg.extent == Extent("symmetric", 50.0)


BAD_ROWS = [
    ({"seat 1": [[4.0] * 16]}, "part 'seat 1' row 0: expected 17 columns, got 16"),
    ({"seat 1": [row(7)]}, "part 'seat 1' row 0: unknown command id 7"),
    ({"seat 1": SQUARE_ROWS[:1] + [row(0, (float("nan"), 0.0))]}, "part 'seat 1' row 1: column 1 is nan"),
    ({"seat 1": [row(0, (1.0, 0.0))]}, "part 'seat 1' row 0: Line before a SOL"),
    ({"seat 1": [ext_row(0, 0, 0, (0, 0, 0), 0.1)]}, "part 'seat 1' row 0: Ext without a SOL"),
    ({"seat 1": [row(deepcad.SOL)] + SQUARE_ROWS}, "part 'seat 1' row 0: SOL starts a loop with no curves"),
    ({"seat 1": SQUARE_ROWS}, "part 'seat 1' row 0: the loops from here on have no Ext row"),
    ({"seat 1": SQUARE_ROWS + [ext_row(0, 0, 0, (0, 0, 0), 0.1)] + SQUARE_ROWS + SQUARE_ROWS},
     "part 'seat 1' row 6: the loops from here on have no Ext row"),
    ({"seat 1": SQUARE_ROWS + [ext_row(0, 0, 0, (0, 0, 0), 0.1, b=3)]}, "part 'seat 1' row 5: Intersect"),
    ({"seat 1": SQUARE_ROWS + [ext_row(0, 0, 0, (0, 0, 0), 0.1, b=2)]}, "row 5: a part cannot start with a Cut"),
    ({"seat 1": SQUARE_ROWS + [ext_row(0, 0, 0, (0, 0, 0), 0.1, u=4)]}, "row 5: unknown extent type u = 4"),
    ({"seat 1": SQUARE_ROWS + [row(2, (0, 0, -1, -1, 0.1))]}, "row 5: a circle must be the only curve"),
    ({"seat 1": [row(deepcad.SOL), row(1, (0.3, 0.0, 90.0, 0.5))]}, "row 1: arc flag f must be 0"),
    ({"seat 1": SQUARE_ROWS + [ext_row(0, 0, 0, (0, 0, 0), 0.1), row(deepcad.EOS), row(deepcad.SOL)]},
     "part 'seat 1' row 7: rows after EOS"),
    ({"seat 1": []}, "part 'seat 1': has no rows"),
    ({"seat 1": "rows"}, "part 'seat 1': rows must be a list of rows"),
    ({"wing 1": SQUARE_ROWS}, "part 'wing 1': unknown label 'wing' for category chair"),
    ({"leg": SQUARE_ROWS}, "part 'leg': expected a key '<label> <number>'"),
    ({"leg 0": SQUARE_ROWS}, "part 'leg 0': part number must be from 1"),
    ({"leg 1": SQUARE_ROWS, "Leg  1": SQUARE_ROWS}, "the same part as 'leg 1'"),
    ({}, "rows: expected a non-empty mapping"),
    ({"seat 1": [row(deepcad.SOL), row(0, (0.3, 0.0)), row(0, (0.3, 0.3)), row(0, (0.15, -0.06)), row(0, (0.0, 0.0)),
                 ext_row(0, 0, 0, (0, 0, 0), 0.1)]}, "part 'seat 1' extrusions[0].profile.outer: loop intersects itself"),
]


@pytest.mark.parametrize("rows,message", BAD_ROWS)
def test_bad_rows_are_rejected_naming_the_part_and_row(rows, message):
    with pytest.raises(ProgramError) as info:
        deepcad.from_rows(rows, "chair")
    assert message in str(info.value)


def test_polar_angles_invert_the_official_frame():
    for yaw, pitch, roll in [(0, 0, 0), (0, 90, 0), (0, -90, 0), (180, 0, 0), (17.3, -33.1, 71.9), (0, 180, 0),
                             (-120, 45, -170), (90, 90, 90)]:
        m = frames.ypr_matrix(yaw, pitch, roll)
        theta, phi, gamma = deepcad.polar_angles(m)
        assert 0.0 <= theta <= math.pi
        close(sum(deepcad.polar_frame(theta, phi, gamma), ()), sum(m, ()), 1e-12, str((yaw, pitch, roll)))


# ----------------------------------------------------------------------------- cad.h5 layout and command


def test_cad_h5_layout_and_boxes_by_hand(tmp_path):
    # a 400 x 300 x 30 mm board: largest side 400 mm = 0.75 units, centred at their origin
    seat = Part("seat", 0, (ext([rect(400.0, 300.0, -200.0, -150.0)], (0.0, 0.0, 420.0), extent=("one_sided", 30.0)),))
    leg = Part("leg", 0, (ext([circle(10.0)], (0.0, 0.0, 0.0), extent=("one_sided", 420.0)),))
    prog = Program("chair", (seat, leg))
    path = str(tmp_path / "cad.h5")
    deepcad_h5.write(prog, path)
    with h5py.File(path, "r") as f:
        assert sorted(f) == ["leg 1", "leg 1_axis_aligned_bbox", "leg 1_bbox", "seat 1", "seat 1_axis_aligned_bbox",
                             "seat 1_bbox", "vec"]
        assert f["seat 1"].shape == (6, 17) and f["seat 1"].dtype == np.float64
        np.testing.assert_array_equal(f["vec"][()], np.concatenate([f["leg 1"][()], f["seat 1"][()]]))
        s = 450.0 / 0.75  # the whole chair is 450 mm tall
        # centre (0, 435 - 225, 0) / s; x axis their +x, y axis our +Y = their -z, size along x, y, normal
        np.testing.assert_allclose(f["seat 1_bbox"][()], [0, 210 / s, 0, 400 / s, 300 / s, 30 / s, 1, 0, 0, 0, 0, -1],
                                   atol=1e-12)
        np.testing.assert_allclose(f["seat 1_axis_aligned_bbox"][()], [0, 210 / s, 0, 400 / s, 30 / s, 300 / s],
                                   atol=1e-12)
        assert f.attrs["img2cad_mm_per_unit"] == pytest.approx(s)
    mask = os.umask(0o022)
    os.umask(mask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~mask  # an ordinary file, not mkstemp's private one


def test_reading_hostile_or_foreign_files_fails_clearly(tmp_path):
    not_h5 = tmp_path / "cad.h5"
    not_h5.write_text("hello")
    with pytest.raises(ProgramError, match="cannot read as HDF5"):
        deepcad_h5.read(str(not_h5), "chair")
    wrong = str(tmp_path / "wrong.h5")
    with h5py.File(wrong, "w") as f:
        f.create_dataset("seat 1", data=np.zeros((3, 16)))
    with pytest.raises(ProgramError, match=r"dataset 'seat 1'.*shape N x 17"):
        deepcad_h5.read(wrong, "chair")
    empty = str(tmp_path / "empty.h5")
    with h5py.File(empty, "w") as f:
        f.create_dataset("vec", data=np.zeros((3, 17)))
    with pytest.raises(ProgramError, match="no part datasets"):
        deepcad_h5.read(empty, "chair")
    official = str(tmp_path / "official.h5")  # no img2cad attributes: default size, re-centred
    with h5py.File(official, "w") as f:
        f.create_dataset("seat 1", data=np.asarray(SQUARE_ROWS + [ext_row(0, 0, 0, (5, 5, 5), 0.02)]))
        f.create_dataset("seat 1_bbox", data=np.zeros(12))
    prog = deepcad_h5.read(official, "chair")
    assert largest_side(prog) == pytest.approx(900.0) and program.bounding_box(prog)[0][2] == pytest.approx(0.0)


def test_deepcad_command_exports_and_imports(tmp_path, capsys):
    good = str(tmp_path / "my_chair.img2cad.json")
    program.save(chair(), good)
    broken = str(tmp_path / "broken.img2cad.json")
    with open(broken, "w") as f:
        f.write('{"format": "img2cad-program"}')
    out = str(tmp_path / "h5")
    code = deepcad_h5.main(argparse.Namespace(direction="export", programs=[good, broken], out=out))
    assert code == 1
    err = capsys.readouterr().err
    assert broken in err and err.count("error:") == 1
    assert sorted(os.listdir(out)) == ["my_chair"]  # nothing for the broken one
    assert os.listdir(os.path.join(out, "my_chair")) == ["cad.h5"]

    h5 = os.path.join(out, "my_chair", "cad.h5")
    json_dir = str(tmp_path / "json")
    code = deepcad_h5.main(argparse.Namespace(direction="import", h5=[h5, broken, h5], category="chair", size=None,
                                              out=json_dir))
    assert code == 1
    err = capsys.readouterr().err
    assert "cannot read as HDF5" in err and "would overwrite" in err
    assert os.listdir(json_dir) == ["my_chair.img2cad.json"]  # named after the folder holding cad.h5
    assert_same(program.load(os.path.join(json_dir, "my_chair.img2cad.json")), chair())

    code = deepcad_h5.main(argparse.Namespace(direction="import", h5=[h5], category="table", size=None, out=json_dir))
    assert code == 1 and "unknown label 'arm_support' for category table" in capsys.readouterr().err
    code = deepcad_h5.main(argparse.Namespace(direction="import", h5=[h5], category="chair", size=-5.0, out=json_dir))
    assert code == 2 and "--size" in capsys.readouterr().err
