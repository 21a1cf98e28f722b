"""Contact repair of generated furniture knocked out of shape the way stage 2 leaves it: legs lifted off
the floor or stopping short of the seat, a shelf slid off a side, a handle pulled off its drawer
come back to one piece standing on the floor, mirrored parts still mirrored, and furniture that is
already one piece is left exactly as it is."""

import dataclasses
import json
import time

import numpy as np
import pytest

from freecad_img2cad import parameters, program
from img2cad import kernel, meshes, metrics
from img2cad.data import sample
from img2cad.fit import contacts


def _scc(prog):
    """#SCC as benchmark/scoring.py counts it: pieces of the kernel's mesh."""
    return metrics.connected_components(meshes.tessellate(kernel.build(prog)).mesh)


def _z_range(part):
    zs = [c[2] for e in part.extrusions if e.operation != "cut" for c in program.extrusion_corners(e)]
    return min(zs), max(zs)


def _size(prog):
    lo, hi = program.bounding_box(prog)
    return max(h - l for h, l in zip(hi, lo))


def _with_part(prog, index, part):
    return dataclasses.replace(prog, parts=prog.parts[:index] + (part,) + prog.parts[index + 1:])


def _moved(part, shift):
    return dataclasses.replace(part, extrusions=tuple(dataclasses.replace(e, plane=dataclasses.replace(
        e.plane, origin=tuple(o + s for o, s in zip(e.plane.origin, shift)))) for e in part.extrusions))


def _shortened(part, by):
    """A one-extrusion vertical leg `by` mm shorter at its top."""
    (e,) = part.extrusions
    assert e.extent.type == "one_sided" and e.plane.rotation[1:] == (0.0, 0.0)
    return dataclasses.replace(part, extrusions=(dataclasses.replace(
        e, extent=dataclasses.replace(e.extent, distance=e.extent.distance - by)),))


def _index(prog, name):
    return [p.name for p in prog.parts].index(name)


def _numbers(value):
    """Every number of a program's JSON form, in order."""
    if isinstance(value, dict):
        return [n for k in sorted(value) for n in _numbers(value[k])]
    if isinstance(value, list):
        return [n for v in value for n in _numbers(v)]
    return [float(value)] if isinstance(value, (int, float)) and not isinstance(value, bool) else []


def _valid_round_trip(prog):
    program.validate(prog)
    assert program.from_dict(program.to_dict(prog)) == prog


def _linked_cells(prog):
    """(cell alias, formula) of every copy cell parameters.plan links to its first instance."""
    return {(c.alias, c.formula) for p in parameters.plan(prog).parts for c in p.cells if c.formula}


@pytest.mark.parametrize("category", program.CATEGORIES)
def test_furniture_that_is_one_piece_is_left_exactly_as_it_is(category):
    for seed in range(6):
        _, prog = sample.draw_program(category, seed)
        repaired, report = contacts.repair(prog)
        assert repaired is prog
        assert report["changes"] == [] and report["pieces"] == {"before": 1, "after": 1}


@pytest.mark.parametrize("category, seed", [("chair", 3), ("table", 1), ("storagefurniture", 1)])
def test_legs_lifted_off_the_floor_stand_on_it_again_and_stay_mirrored(category, seed):
    _, prog = sample.draw_program(category, seed)
    legs = [i for i, p in enumerate(prog.parts) if p.label == "leg"]
    assert len(legs) >= 4 and prog.symmetry.type == "reflection"
    lifted = prog
    for i in legs:
        lifted = _with_part(lifted, i, _moved(lifted.parts[i], (0.0, 0.0, 30.0)))
    repaired, report = contacts.repair(lifted)
    for i in legs:
        assert _z_range(repaired.parts[i])[0] == pytest.approx(0.0, abs=1e-6)
    # the legs kept their tops in what they carry, so they were moved back down: the drawn program again
    assert np.allclose(_numbers(program.to_dict(repaired)), _numbers(program.to_dict(prog)), atol=1e-6)
    assert _linked_cells(repaired) == _linked_cells(prog)
    assert [c["rule"] for c in report["changes"]] == ["floor"]
    _valid_round_trip(repaired)


def test_a_leg_that_stops_short_of_the_seat_reaches_it_again():
    _, stool = sample.draw_program("chair", 68)  # a stool whose legs only the seat holds
    seat, leg = _index(stool, "seat_0"), _index(stool, "leg_0")
    seat_bottom = _z_range(stool.parts[seat])[0]
    gap = 0.04 * _size(stool)  # beyond the #SCC threshold (about 3 % of the size), within the tolerance (5 %)
    short = _with_part(stool, leg, _shortened(stool.parts[leg], _z_range(stool.parts[leg])[1] - (seat_bottom - gap)))
    assert _scc(short) == 2
    repaired, report = contacts.repair(short)
    assert _scc(repaired) == 1
    bottom, top = _z_range(repaired.parts[leg])
    assert bottom == pytest.approx(0.0, abs=1e-9) and seat_bottom < top <= seat_bottom + 1.0
    (change,) = report["changes"]
    assert change["parts"] == ["leg_0"] and change["action"] == "extend"
    assert change["mm"] == pytest.approx(gap + contacts.OVERLAP, abs=0.01) and "seat_0" in change["why"]
    _valid_round_trip(repaired)


def test_mirrored_front_legs_that_both_stop_short_are_extended_alike():
    _, chair = sample.draw_program("chair", 3)  # a dining chair, mirror symmetric about x = 0
    assert chair.symmetry.type == "reflection"
    left, right = _index(chair, "leg_0"), _index(chair, "leg_1")
    assert chair.parts[left].extrusions[0].plane.origin[0] == -chair.parts[right].extrusions[0].plane.origin[0]
    short = chair
    for i in (left, right):
        short = _with_part(short, i, _shortened(short.parts[i], 20.0))
    repaired, report = contacts.repair(short)
    a, b = (repaired.parts[i].extrusions[0] for i in (left, right))
    assert a.plane.origin[0] == -b.plane.origin[0] and a.plane.origin[1:] == b.plane.origin[1:]
    assert a.extent == b.extent and a.profile == b.profile
    assert _z_range(repaired.parts[left])[1] > _z_range(chair.parts[_index(chair, "seat_0")])[0]
    assert [c.get("linked") for c in report["changes"]] == [["leg_1"]]
    _valid_round_trip(repaired)


def test_a_turned_leg_whose_foot_stands_beside_it_is_one_piece_again():
    _, stool = sample.draw_program("chair", 26)  # turned legs: a thin foot, then the leg, one part
    leg = _index(stool, "leg_0")
    foot, upper = stool.parts[leg].extrusions
    assert kernel.build(stool).n_solids == 1
    apart = _with_part(stool, leg, dataclasses.replace(stool.parts[leg], extrusions=(_moved(
        dataclasses.replace(stool.parts[leg], extrusions=(foot,)), (40.0, 0.0, 0.0)).extrusions[0], upper)))
    assert kernel.build(apart).n_solids == 2  # the foot is a solid of its own
    repaired, report = contacts.repair(apart)
    assert kernel.build(repaired).n_solids == 1 and _scc(repaired) == 1
    assert report["changes"][0]["rule"] == "part" and report["changes"][0]["parts"] == ["leg_0"]
    assert _z_range(repaired.parts[leg])[0] == pytest.approx(0.0, abs=1e-9)
    _valid_round_trip(repaired)


def test_a_shelf_slid_off_one_side_reaches_it_again():
    _, stand = sample.draw_program("storagefurniture", 10)  # a nightstand with a shelf between its sides
    shelf = _index(stand, "shelf_0")
    sides = [p for p in stand.parts if p.label == "side_panel"]
    left = min(sides, key=lambda p: p.extrusions[0].plane.origin[0])

    def fused_with_left(prog):
        return kernel.build(program.Program(prog.category, (prog.parts[shelf], left))).n_solids == 1

    assert fused_with_left(stand)
    slid = _with_part(stand, shelf, _moved(stand.parts[shelf], (20.0, 0.0, 0.0)))
    assert not fused_with_left(slid)
    repaired, report = contacts.repair(slid)
    assert fused_with_left(repaired)
    assert [(c["parts"], c["rule"], c["action"]) for c in report["changes"]] == [(["shelf_0"], "end", "extend")]
    _valid_round_trip(repaired)


def test_a_handle_pulled_off_its_drawer_is_put_back_on_it():
    _, stand = sample.draw_program("storagefurniture", 10)
    handle = _index(stand, "handle_0")
    pulled = _with_part(stand, handle, _moved(stand.parts[handle], (0.0, -40.0, 0.0)))
    assert _scc(pulled) == 2
    repaired, report = contacts.repair(pulled)
    assert _scc(repaired) == 1
    (change,) = report["changes"]
    assert change["parts"] == ["handle_0"] and change["action"] == "translate" and change["rule"] == "join"
    json.dumps(report)  # JSON-ready as it is
    _valid_round_trip(repaired)


def test_gaps_beyond_the_tolerance_are_reported_not_closed():
    _, stool = sample.draw_program("chair", 68)
    leg = _index(stool, "leg_0")
    short = _with_part(stool, leg, _shortened(stool.parts[leg], 40.0))
    repaired, report = contacts.repair(short, tolerance=0.01)
    assert repaired is short and report["changes"] == []
    assert report["pieces"] == {"before": 2, "after": 2} and report["skipped"][-1]["why"] == "2 pieces remain"


def test_a_chair_is_repaired_in_milliseconds():
    _, chair = sample.draw_program("chair", 4)  # 15 parts
    legs = [i for i, p in enumerate(chair.parts) if p.label == "leg"]
    lifted = _with_part(chair, legs[0], _moved(chair.parts[legs[0]], (0.0, 0.0, 15.0)))
    timings = []
    for _ in range(3):
        start = time.perf_counter()
        contacts.repair(lifted)
        timings.append(time.perf_counter() - start)
    assert sorted(timings)[1] < 0.2  # typically 10-30 ms; generous for a loaded machine


def _mirrored_pair():
    """A bracket at x = -100 and its mirror image about x = 0 (the profile mirrored: its vertices in reverse order)."""
    outline = ((0.0, 0.0), (40.0, 0.0), (40.0, 10.0), (10.0, 30.0), (0.0, 30.0))

    def part(instance, points):
        loop = program.Loop(points[-1], tuple(program.Line(p) for p in points))
        e = program.Extrusion(program.Plane((-100.0 if instance == 0 else 100.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                              program.Profile(loop, ()), program.Extent("one_sided", 20.0), "new")
        return program.Part("leg", instance, (e,))

    mirrored = tuple((-x, y) for x, y in reversed(outline))
    return program.Program("table", (part(0, outline), part(1, mirrored)))


def test_a_change_of_a_first_instance_keeps_its_mirrored_copy_with_a_reversed_profile_linked():
    prog = _mirrored_pair()
    assert [p.master for p in parameters.plan(prog).parts] == [None, "leg_0"]
    links = contacts._Links(prog)
    delta = np.zeros(len(contacts._numbers(prog.parts[0])))
    delta[8 + 2 * 1] = 5.0  # the first instance's vertex (40, 0) moves 5 mm along u
    spread = links.spread(0, delta)
    parts = [contacts._with_numbers(p, contacts._numbers(p) + spread.get(i, 0.0)) for i, p in enumerate(prog.parts)]
    changed = dataclasses.replace(prog, parts=tuple(parts))
    assert parts[0].extrusions[0].profile.outer.curves[1].end == (45.0, 0.0)
    assert [p.master for p in parameters.plan(changed).parts] == [None, "leg_0"]
