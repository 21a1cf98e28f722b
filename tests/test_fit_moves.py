"""The fit's free attributes: zero changes nothing, copies follow their first instance as the
FreeCAD spreadsheet links them, and the program's numbers move the way the rasterizer's
transforms do."""

import numpy as np
import pytest

from freecad_img2cad import parameters, program
from img2cad.data import sample
from img2cad.fit.moves import Moves


def dining_table():
    style, prog = next(sample.draw_program("table", seed) for seed in range(50)
                       if sample.draw_program("table", seed)[0] == "dining")
    return prog


def test_the_zero_vector_gives_the_candidate_back():
    prog = dining_table()
    moves = Moves(prog)
    assert program.to_dict(moves.program(moves.zero())) == program.to_dict(prog)


def test_moving_the_first_leg_moves_every_leg_as_the_spreadsheet_links_them():
    prog = dining_table()
    moves = Moves(prog)
    legs = next(g for g in moves.groups if prog.parts[g.master].label == "leg")
    assert len(legs.members) >= 4
    x = moves.zero()
    k = 3 + 6 * moves.groups.index(legs)
    first = np.mean(program.extrusion_corners(prog.parts[legs.master].extrusions[0]), axis=0)
    x[k + 3:k + 5] = np.sign(first[:2]) * (0.05, 0.03)  # the first leg moves outwards in x and y
    x[k + 2] = 0.2  # and gets longer
    moved = moves.program(x)
    before = parameters.plan(prog)
    after = parameters.plan(moved)

    def formulas(plan):  # links between parts; a named dimension's (reading the model sheet) may change its constant
        return {c.alias: c.formula for sheet in plan.parts for c in sheet.cells
                if not (c.formula and plan.model_sheet + "." in c.formula)}

    assert formulas(after) == formulas(before)  # every link (equal, mirrored) still holds
    old = [np.mean(program.extrusion_corners(prog.parts[i].extrusions[0]), axis=0) for i in legs.members]
    corners = [i for i, o in zip(legs.members, old) if np.allclose(np.abs(o), np.abs(old[0]))]
    assert len(corners) == 4
    centres = [np.mean(program.extrusion_corners(moved.parts[i].extrusions[0]), axis=0) for i in corners]
    assert np.allclose(np.abs(centres), np.abs(centres[0]), atol=1e-6)  # still placed symmetrically
    assert all(np.all(np.abs(c[:2]) > np.abs(old[0][:2]) + 1.0) for c in centres)  # all moved outwards


@pytest.mark.parametrize("category", program.CATEGORIES)
def test_the_program_moves_as_the_transforms_say_for_axis_aligned_sketches(category):
    rng = np.random.default_rng(0)
    for seed in range(6):
        _, prog = sample.draw_program(category, seed)
        moves = Moves(prog)
        x = rng.normal(0.0, 1.0, moves.dims) * moves.sigmas()
        moved, transforms = moves.program(x), moves.affines(x)
        for i, (part, after) in enumerate(zip(prog.parts, moved.parts)):
            for e, f in zip(part.extrusions, after.extrusions):
                turned = np.abs(np.array(e.plane.matrix)) % 1.0
                curved = any(not isinstance(c, program.Line) for loop in e.profile.loops for c in loop.curves)
                if curved or np.any((turned > 1e-9) & (turned < 1 - 1e-9)):
                    continue  # exact only for lines on sketch planes along the axes
                expected = np.array(program.extrusion_corners(e)) @ transforms[i, :, :3].T + transforms[i, :, 3]
                assert np.allclose(np.array(program.extrusion_corners(f)), expected, atol=1e-6)


def test_the_floor_stays_where_it_is_when_the_object_grows():
    prog = dining_table()
    moves = Moves(prog)
    x = moves.zero()
    x[:3] = (0.1, -0.1, 0.3)
    lo, hi = program.bounding_box(moves.program(x))
    lo0, hi0 = program.bounding_box(prog)
    assert lo[2] == pytest.approx(lo0[2], abs=1e-6)
    assert hi[2] - lo[2] == pytest.approx((hi0[2] - lo0[2]) * np.exp(0.3), rel=1e-6)
