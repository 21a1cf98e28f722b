"""Repairs of sampled profiles: crossed, clockwise and misplaced loops become legal, curve
types stay, and legal loops are left exactly as they were."""

from freecad_img2cad import planar, program
from img2cad.stage2 import repair


def _lines(points):
    return program.Loop(points[-1], tuple(program.Line(p) for p in points))


def _legal(loop):
    poly = loop.polygon()
    return not planar.polygon_self_intersects(poly) and planar.signed_area(poly) > 0


def test_a_legal_loop_is_untouched():
    loop = _lines([(0.0, 0.0), (10.0, 0.0), (10.0, 2.0), (0.0, 2.0)])
    assert repair.repair_loop(loop) == (loop, False)


def test_a_thin_slat_with_swapped_corners_becomes_simple_and_counter_clockwise():
    crossed = _lines([(0.0, 0.0), (200.0, 14.0), (200.0, 0.0), (0.0, 14.0)])  # a bow tie
    fixed, changed = repair.repair_loop(crossed)
    assert changed and _legal(fixed)
    assert sorted(c.end for c in fixed.curves) == sorted(c.end for c in crossed.curves)
    clockwise = _lines([(0.0, 0.0), (0.0, 14.0), (200.0, 14.0), (200.0, 0.0)])
    fixed, changed = repair.repair_loop(clockwise)
    assert changed and _legal(fixed)


def test_arcs_keep_their_place_and_get_flatter_only_when_needed():
    # a rounded rectangle whose end arcs bulge the wrong way far enough to cross the sides
    loop = program.Loop((0.0, 0.0), (program.Line((100.0, 0.0)), program.Arc((100.0, 20.0), -300.0),
                                     program.Line((0.0, 20.0)), program.Arc((0.0, 0.0), 180.0)))
    fixed, changed = repair.repair_loop(loop)
    assert changed and _legal(fixed)
    assert [type(c) for c in fixed.curves] == [type(c) for c in loop.curves]


def test_a_hole_outside_its_outer_loop_is_pulled_inside():
    outer = _lines([(0.0, 0.0), (100.0, 0.0), (100.0, 50.0), (0.0, 50.0)])
    hole = program.Loop(None, (program.Circle((98.0, 25.0), 10.0),))
    part = program.Part("top", 0, (program.Extrusion(program.Plane(), program.Profile(outer, (hole,)),
                                                     program.Extent("one_sided", 10.0)),))
    prog = program.Program("table", (part,))
    fixed, count = repair.repair(prog)
    assert count == 1
    program.validate(fixed)
    assert fixed.parts[0].extrusions[0].profile.outer == outer
