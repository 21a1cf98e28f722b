"""The procedural furniture generators, programs only (no CAD kernel, no renders): validity,
vocabulary coverage, symmetry that really holds, cuts, diversity, real-world frame and size."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from freecad_img2cad import planar, program, structure
from img2cad.data import sample, sketch

N = 120  # programs per category: about a second each
CATEGORIES = program.CATEGORIES


@pytest.fixture(scope="module")
def drawn():
    return {c: [sample.draw_program(c, sample.object_seed(c, 7, i)) for i in range(N)] for c in CATEGORIES}


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_program_is_valid_and_survives_its_json_form(drawn, category):
    for style, prog in drawn[category]:
        assert prog.category == category
        again = program.loads(program.dumps(prog))
        assert program.to_dict(again) == program.to_dict(prog)


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_vocabulary_label_occurs(drawn, category):
    seen = {p.label for _, prog in drawn[category] for p in prog.parts}
    assert seen == set(program.VOCABULARY[category])


@pytest.mark.parametrize("category", CATEGORIES)
def test_all_symmetry_kinds_cuts_and_diverse_structures(drawn, category):
    programs = [prog for _, prog in drawn[category]]
    assert {p.symmetry.type for p in programs} == {"none", "reflection", "rotational"}
    with_cut = sum(any(e.operation == "cut" for part in p.parts for e in part.extrusions) for p in programs)
    assert with_cut >= 0.2 * N
    texts = {structure.to_text(structure.structure_of(p)) for p in programs}
    assert len(texts) >= 0.6 * N
    curves = {type(c).__name__ for p in programs for part in p.parts for e in part.extrusions
              for loop in e.profile.loops for c in loop.curves}
    assert curves == {"Line", "Arc", "Circle"}


def test_the_same_seed_gives_the_same_program_and_another_seed_another():
    a = program.dumps(sample.draw_program("chair", 12345)[1])
    assert a == program.dumps(sample.draw_program("chair", 12345)[1])
    assert a != program.dumps(sample.draw_program("chair", 12346)[1])


def _features(prog):
    """Exact points of every extrusion: loop vertices and arc mid points at both ends of the
    extent (4th coordinate 0), circle centres (4th coordinate = radius)."""
    out = []
    for part in prog.parts:
        for e in part.extrusions:
            normal = np.array(e.plane.normal)
            for loop in e.profile.loops:
                for start, c in loop.segments():
                    if isinstance(c, program.Circle):
                        marks = [(c.center, c.radius)]
                    else:
                        marks = [(start, 0.0)]
                        if isinstance(c, program.Arc):
                            marks.append((planar.arc_mid(start, c.end, c.sweep), 0.0))
                    for uv, r in marks:
                        for h in e.extent.span():
                            out.append(list(np.array(e.plane.to_world(uv)) + normal * h) + [r])
    return np.array(out)


def _symmetric_images(sym, f):
    xyz, r = f[:, :3] - sym.origin, f[:, 3:]
    if sym.type == "reflection":
        n = np.array(sym.vector)
        return [np.hstack([xyz - 2 * np.outer(xyz @ n, n) + sym.origin, r])]
    out = []
    for k in range(1, sym.order):
        a = 2 * math.pi * k / sym.order
        turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
        out.append(np.hstack([xyz @ turn.T + sym.origin, r]))
    return out


@pytest.mark.parametrize("category", CATEGORIES)
def test_the_declared_symmetry_holds_exactly(drawn, category):
    """Mirroring or turning the object maps every sketch point onto a sketch point."""
    for style, prog in drawn[category]:
        if prog.symmetry.type == "none":
            continue
        f = _features(prog)
        tree = cKDTree(f)
        for image in _symmetric_images(prog.symmetry, f):
            assert tree.query(image)[0].max() < 1e-3, (style, prog.symmetry)


@pytest.mark.parametrize("category,height", [("chair", (400, 1350)), ("table", (380, 800)), ("storagefurniture", (400, 2300))])
def test_objects_stand_on_the_floor_centred_in_real_sizes(drawn, category, height):
    for style, prog in drawn[category]:
        lo, hi = program.bounding_box(prog)
        assert lo[2] == pytest.approx(0.0, abs=1e-6), style
        assert height[0] <= hi[2] <= height[1], (style, hi[2])
        assert lo[0] + hi[0] == pytest.approx(0.0, abs=1e-6) and lo[1] + hi[1] == pytest.approx(0.0, abs=1e-6)


def _centre(part):
    lo, hi = program.bounding_box(program.Program("chair", (part,)))
    return [(lo[i] + hi[i]) / 2 for i in range(3)]


@pytest.mark.parametrize("category,behind,front", [("chair", {"back", "headrest"}, set()),
                                                   ("storagefurniture", {"back_panel"}, {"door", "drawer_front"})])
def test_the_front_faces_minus_y(drawn, category, behind, front):
    for style, prog in drawn[category]:
        for part in prog.parts:
            if part.label in behind:
                assert _centre(part)[1] > 0, (style, part.name)
            if part.label in front:
                assert _centre(part)[1] < 0, (style, part.name)


def test_repeated_legs_share_one_profile_and_spokes_are_exact_rotations(drawn):
    for category in ("chair", "table"):
        for style, prog in drawn[category]:
            legs = [p for p in prog.parts if p.label == "leg"]
            profiles = {tuple((e.profile, e.extent, e.operation) for e in p.extrusions) for p in legs}
            assert len(profiles) <= 1, style
    spoked = [prog for style, prog in drawn["chair"] if style == "office"]
    assert spoked
    for prog in spoked:
        spokes = [p.extrusions[0] for p in prog.parts if p.label == "spoke"]
        assert len(spokes) == 5
        assert len({(s.profile, s.extent, s.plane.origin, s.plane.rotation[1:]) for s in spokes}) == 1
        yaws = sorted(s.plane.rotation[0] % 360.0 for s in spokes)
        assert np.allclose(np.diff(yaws), 72.0)


def test_sketch_loops_are_counter_clockwise_and_closed():
    loops = [sketch.rect(10, 20), sketch.rounded_rect(100, 50, 10), sketch.slot(80, 20), sketch.slot(80, 20, vertical=True),
             sketch.oval(300, 120), sketch.oval(120, 300), sketch.arched(200, 100, 30, bottom_rise=20),
             sketch.band(400, 20, 60), sketch.trapezoid(40, 30, 200), sketch.polygon([(0, 0), (0, 10), (10, 0)])]
    for loop in loops:
        ext = sketch.ext(sketch.horizontal(), loop, sketch.one(5))
        program.validate(program.Program("chair", (program.Part("seat", 0, (ext,)),)))
        assert planar.signed_area(loop.polygon()) > 0
    oval = sketch.oval(300, 120)  # its end arcs and side arcs peak on the axes at the requested size
    (start, end), top = [(s, c) for s, c in oval.segments()][0], [(s, c) for s, c in oval.segments()][1]
    assert planar.arc_mid(start, end.end, end.sweep) == pytest.approx((150.0, 0.0))
    assert planar.arc_mid(top[0], top[1].end, top[1].sweep) == pytest.approx((0.0, 60.0))
    assert sketch.arched(2000, 100, 5).curves[2] == program.Line((-1000.0, 100.0))  # too flat for an arc


def test_an_unknown_category_is_refused():
    with pytest.raises(ValueError, match="unknown category 'sofa'"):
        sample.draw_program("sofa", 1)
