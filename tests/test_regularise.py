"""Regularising a predicted program: near-copies become exact images that the planner links,
numbers snap without moving the shape, floating parts come to rest on what carries them."""

import dataclasses
import os

import pytest

from freecad_img2cad import attachments, parameters, program, regularise

EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")
NAMES = ("chair", "office_chair", "pedestal_table", "cabinet")


def example(name):
    return program.load(os.path.join(EXAMPLES, name + program.SUFFIX))


def with_part(prog, index, part):
    parts = prog.parts[:index] + (part,) + prog.parts[index + 1:]
    return dataclasses.replace(prog, parts=parts)


def jittered_spoke(part, turn, jitter):
    """The spoke turned by `turn` more degrees about z, its length and width off by `jitter` mm."""
    e = part.extrusions[0]
    yaw, pitch, roll = e.plane.rotation
    outer = e.profile.outer.mapped(lambda p: (p[0] + jitter if p[0] > 100 else p[0], p[1]))
    extent = dataclasses.replace(e.extent, distance=e.extent.distance + jitter)
    e = dataclasses.replace(e, plane=program.Plane(e.plane.origin, (yaw + turn, pitch, roll)),
                            profile=program.Profile(outer, e.profile.holes), extent=extent)
    return dataclasses.replace(part, extrusions=(e,))


def perturbed_office_chair():
    prog = example("office_chair")
    for k, (turn, jitter) in enumerate(((0.3, 0.5), (-0.3, -0.5), (0.3, 0.3), (-0.3, -0.3)), start=1):
        index = [p.name for p in prog.parts].index("spoke_%d" % k)
        prog = with_part(prog, index, jittered_spoke(prog.parts[index], turn, jitter))
    return prog


def masters(prog):
    return {p.part: p.master for p in parameters.plan(prog).parts}


def test_jittered_spokes_come_back_exact_turned_copies_that_the_planner_links():
    prog = perturbed_office_chair()
    assert not any(masters(prog)["spoke_%d" % k] == "spoke_0" for k in range(1, 5))
    done, counts = regularise.regularise(prog)
    linked = masters(done)
    assert [linked["spoke_%d" % k] for k in range(1, 5)] == ["spoke_0"] * 4
    assert counts["copies"] == 4
    original = example("office_chair")
    for k in range(1, 5):  # the turn went back to 72 k degrees: the spokes are the example's again
        assert done.part("spoke", k).extrusions[0].plane.rotation == pytest.approx(
            original.part("spoke", k).extrusions[0].plane.rotation, abs=1e-9)
    program.validate(done)


def test_table_top_10_mm_above_its_pedestal_comes_back_resting_on_it():
    prog = example("pedestal_table")  # the top reaches 10 mm into the pedestal: 20 mm up is 10 mm above it
    index = [p.name for p in prog.parts].index("top_0")
    prog = with_part(prog, index, regularise._translated(prog.parts[index], (0.0, 0.0, 20.0)))
    assert regularise.floating(prog) == ["top_0"]
    done, counts = regularise.regularise(prog)
    assert counts["gaps"] == 1 and regularise.floating(done) == []
    rests = {a.part: a for a in attachments.derive(done) if a.kind == "rests_on"}
    assert rests["top_0"].supports == ("pedestal_0",) and rests["top_0"].offset == (0.0,)
    assert done.part("top").extrusions[0].plane.origin == pytest.approx((0.0, 0.0, 730.0))


def test_arms_above_the_seat_come_down_together_and_stay_mirrored():
    prog = example("office_chair")  # the arms reach 40 mm into the seat: 80 mm up is 40 mm above it
    for k in (0, 1):
        index = [p.name for p in prog.parts].index("arm_%d" % k)
        prog = with_part(prog, index, regularise._translated(prog.parts[index], (0.0, 0.0, 80.0)))
    assert regularise.floating(prog) == ["arm_0", "arm_1"]
    done, counts = regularise.regularise(prog)
    assert counts["gaps"] == 1 and regularise.floating(done) == []
    assert masters(done)["arm_1"] == "arm_0"
    assert done.part("arm", 1).extrusions[0].plane.origin == pytest.approx((235.0, 0.0, 40.0))


def test_snapping_rounds_numbers_and_keeps_the_program_valid():
    prog = example("chair")
    seat = [p.name for p in prog.parts].index("seat_0")
    prog = with_part(prog, seat, regularise._translated(prog.parts[seat], (0.0123, -0.0456, 0.0371)))
    done, counts = regularise.snap_values(prog)
    program.validate(done)
    assert counts == 3
    assert program.to_dict(done) == program.to_dict(example("chair"))


def test_a_far_gap_is_a_wrong_prediction_and_stays():
    prog = example("pedestal_table")
    index = [p.name for p in prog.parts].index("top_0")
    prog = with_part(prog, index, regularise._translated(prog.parts[index], (0.0, 0.0, 300.0)))
    done, counts = regularise.close_gaps(prog)
    assert counts == 0 and done is prog


@pytest.mark.parametrize("name", NAMES)
def test_a_regular_program_comes_back_unchanged(name):
    prog = example(name)
    done, counts = regularise.regularise(prog)
    assert counts == {"copies": 0, "values": 0, "gaps": 0}
    assert program.to_dict(done) == program.to_dict(prog)
