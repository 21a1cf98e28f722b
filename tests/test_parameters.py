"""The spreadsheet planner: aliases, coverage of every attribute, links between copies."""

import glob
import math
import os
import re

import pytest

from freecad_img2cad import parameters, program

from conftest import EXAMPLES
from generated_forms import COLUMN, office_chair


def rect(x0, y0, x1, y1):
    return {"start": [x0, y0], "curves": [{"type": "line", "end": p} for p in ([x1, y0], [x1, y1], [x0, y1], [x0, y0])]}


def part(label, instance, origin=(0, 0, 0), rotation=(0, 0, 0), outer=None, extent=None, more=()):
    ext = {"plane": {"origin": list(origin), "rotation": list(rotation)},
           "profile": {"outer": outer or rect(-10, -10, 10, 10), "holes": []},
           "extent": extent or {"type": "one_sided", "distance": 400.0}, "operation": "new"}
    return {"label": label, "instance": instance, "extrusions": [ext] + list(more)}


def make(parts, category="chair", symmetry=None):
    return program.from_dict({"format": program.FORMAT, "version": program.VERSION, "category": category,
                              "symmetry": symmetry or {"type": "none"}, "parts": parts})


def example_programs():
    paths = sorted(glob.glob(os.path.join(EXAMPLES, "*" + program.SUFFIX)))
    if not paths:
        pytest.skip("examples are not written yet")
    return [program.load(p) for p in paths]


def sample_program():
    """Lines, arcs both ways, a circle hole, a two-sided cut: every kind of cell."""
    outer = {"start": [0, 0], "curves": [
        {"type": "line", "end": [100, 0]}, {"type": "arc", "end": [100, 40], "sweep": 180.0},
        {"type": "line", "end": [60, 40]}, {"type": "arc", "end": [40, 40], "sweep": -180.0},
        {"type": "line", "end": [0, 40]}, {"type": "line", "end": [0, 0]}]}
    hole = {"curves": [{"type": "circle", "center": [20, 20], "radius": 5}]}
    cut = {"plane": {"origin": [80, 20, 0], "rotation": [0, 0, 0]},
           "profile": {"outer": {"curves": [{"type": "circle", "center": [0, 0], "radius": 4}]}},
           "extent": {"type": "two_sided", "distance": 3, "distance2": 2}, "operation": "cut"}
    seat = part("seat", 0, origin=(1, 2, 3), rotation=(30, 45, 60), outer=outer, more=[cut])
    seat["extrusions"][0]["profile"]["holes"] = [hole]
    return make([seat])


# ----------------------------------------------------------------------------- evaluating planned formulas


def evaluate(plan, formula, part_index):
    """Value of a planned formula, with cells looked up in the plan (trig in degrees, as in FreeCAD)."""
    cells = {"%s.%s" % (p.sheet, c.alias): c for p in plan.parts for c in p.cells}
    cells.update({"%s.%s" % (plan.model_sheet, d.name): parameters.Cell(d.name, d.label, d.value, ()) for d in plan.named})
    own = {c.alias: c for c in plan.parts[part_index].cells}

    def value(name):
        cell = cells[name] if name in cells else own[name]
        return evaluate(plan, cell.formula, part_index) if cell.formula else cell.value

    text = re.sub(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)?",
                  lambda m: m.group(0) if m.group(0) in ("cos", "sin") else "(%r)" % value(m.group(0)), formula[1:])
    return eval(text, {"cos": lambda d: math.cos(math.radians(d)), "sin": lambda d: math.sin(math.radians(d))})


# ----------------------------------------------------------------------------- aliases


@pytest.mark.parametrize("name", ["mm", "in", "deg", "A1", "ab12", "e0", "_x", "pi", "Leg_0", "leg-0", "0leg", ""])
def test_unsafe_aliases_are_rejected(name):
    assert not parameters.is_safe_alias(name)


@pytest.mark.parametrize("name", ["leg_0_e0_d1", "scale", "spoke_1_turn", "seat_0_e1_l0_c3_sweep"])
def test_planned_kinds_of_alias_are_safe(name):
    assert parameters.is_safe_alias(name)


def test_aliases_are_safe_and_unique_per_sheet():
    for prog in example_programs() + [sample_program()]:
        plan = parameters.plan(prog)
        for p in plan.parts:
            aliases = [c.alias for c in p.cells]
            assert len(aliases) == len(set(aliases)), p.part
            assert all(parameters.is_safe_alias(a) and a.startswith(p.part + "_") for a in aliases)
            assert [c.row for c in p.cells] == list(range(parameters.FIRST_ROW, parameters.FIRST_ROW + len(p.cells)))
        assert len({p.sheet for p in plan.parts}) == len(plan.parts)


def test_alias_names_say_what_they_hold():
    plan = parameters.plan(sample_program())
    aliases = {c.alias: c for c in plan.parts[0].cells}
    assert aliases["seat_0_e0_d1"].value == 400
    assert aliases["seat_0_e0_yaw"].value == 30
    assert aliases["seat_0_e0_l0_c3_sweep"].value == -180
    assert aliases["seat_0_e0_l0_c1_x"].value == 100
    assert aliases["seat_0_e0_l1_c0_r"].value == 5
    assert aliases["seat_0_e1_d2"].value == 2
    assert aliases["seat_0_e0_ox"].label == "e0 plane origin x (mm)"
    curves = plan.parts[0].extrusions[0].loops[0]
    assert [c.kind for c in curves] == ["line", "arc", "line", "arc", "line", "line"]
    assert [c.reversed for c in curves] == [False, False, False, True, False, False]


# ----------------------------------------------------------------------------- coverage


def numeric_paths(value, path=""):
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in numeric_paths(v, "%s.%s" % (path, k) if path else k)]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in numeric_paths(v, "%s[%d]" % (path, i))]
    return [path] if isinstance(value, float) and not isinstance(value, bool) else []


def test_every_attribute_has_exactly_one_cell():
    for prog in example_programs() + [sample_program()]:
        data = program.to_dict(prog)
        wanted = set(numeric_paths(data["parts"], "parts"))
        planned = [path for p in parameters.plan(prog).parts for c in p.cells for path in c.paths]
        assert len(planned) == len(set(planned))
        assert set(planned) == wanted


def test_assigning_every_cell_value_rebuilds_the_program():
    for prog in example_programs() + [sample_program()]:
        plan = parameters.plan(prog)
        data = program.to_dict(prog)
        blank = program.to_dict(prog)  # wipe every number, then write the cells back
        for path in numeric_paths(blank["parts"], "parts"):
            parameters.assign(blank, path, 12345.0)
        for index, p in enumerate(plan.parts):
            for c in p.cells:
                value = evaluate(plan, c.formula, index) if c.formula else c.value
                for path in c.paths:
                    parameters.assign(blank, path, value)
        got, want = numeric_paths(blank["parts"], "parts"), numeric_paths(data["parts"], "parts")
        assert got == want
        for a, b in zip(_values(blank, got), _values(data, want)):
            assert a == pytest.approx(b, abs=1e-9)


def _values(data, paths):
    out = []
    for path in paths:
        target = data
        for name, index in re.findall(r"([A-Za-z_]+)|\[(\d+)\]", path):
            target = target[name] if name else target[int(index)]
        out.append(target)
    return out


def test_assign_rejects_malformed_paths():
    data = {"parts": [{"x": [0.0]}]}
    parameters.assign(data, "parts[0].x[0]", 5.0)
    assert data["parts"][0]["x"][0] == 5.0
    for bad in ("", "parts[0]..x", "parts[a]", "parts[0].x[0]; import os", 3):
        with pytest.raises(KeyError):
            parameters.assign(data, bad, 1.0)


# ----------------------------------------------------------------------------- links


def legs(offsets, profile=None):
    return make([part("leg", k, origin=o, outer=profile) for k, o in enumerate(offsets)])


def formulas(plan, name):
    return {c.alias: c.formula for p in plan.parts if p.part == name for c in p.cells}


def test_equal_and_negated_values_link_to_the_first_instance():
    plan = parameters.plan(legs([(-150, -120, 0), (150, -120, 0), (-150, 120, 0), (150, 120, 0)]))
    f = formulas(plan, "leg_3")
    assert f["leg_3_e0_ox"] == "=-Params_leg_0.leg_0_e0_ox"
    assert f["leg_3_e0_oy"] == "=-Params_leg_0.leg_0_e0_oy"
    assert f["leg_3_e0_d1"] == "=Params_leg_0.leg_0_e0_d1"
    assert f["leg_3_e0_l0_c0_x"] == "=-Params_leg_0.leg_0_e0_l0_c2_x"  # mirrored: the profile turns over too
    assert formulas(plan, "leg_1")["leg_1_e0_oy"] == "=Params_leg_0.leg_0_e0_oy"
    assert {a: v for a, v in formulas(plan, "leg_0").items() if v} == RECTANGLE_FORMULAS  # the rest are numbers
    assert plan.parts[3].master == "leg_0" and plan.parts[0].master is None


RECTANGLE_FORMULAS = {  # rect(): the start corner is curve 3's end, the opposite one curve 1's
    "leg_0_e0_l0_c0_x": "=Params_leg_0.leg_0_e0_l0_c1_x", "leg_0_e0_l0_c0_y": "=Params_leg_0.leg_0_e0_l0_c3_y",
    "leg_0_e0_l0_c2_x": "=Params_leg_0.leg_0_e0_l0_c3_x", "leg_0_e0_l0_c2_y": "=Params_leg_0.leg_0_e0_l0_c1_y"}


def test_a_rectangle_is_its_start_and_opposite_corners():
    plan = parameters.plan(legs([(0, 0, 0)]))
    cells = {c.alias: c for c in plan.parts[0].cells}
    assert {a: c.formula for a, c in cells.items() if c.formula} == RECTANGLE_FORMULAS
    assert all(cells[a].note == parameters.RECTANGLE_NOTE for a in RECTANGLE_FORMULAS)
    upright_first = {"start": [0, 0],
                     "curves": [{"type": "line", "end": p} for p in ([0, -5], [8, -5], [8, 0], [0, 0])]}
    loop = legs([(0, 0, 0)], upright_first).parts[0].extrusions[0].profile.outer
    assert parameters.is_rectangle(loop)
    assert parameters.rectangle_twins(loop) == {(0, "x"): 3, (0, "y"): 1, (2, "x"): 1, (2, "y"): 3}
    slanted = {"start": [0, 0], "curves": [{"type": "line", "end": p} for p in ([10, 0], [10, 10], [1e-9, 10], [0, 0])]}
    loop = legs([(0, 0, 0)], slanted).parts[0].extrusions[0].profile.outer
    assert not parameters.is_rectangle(loop)  # exactly axis-aligned only: its cells must give the program back


def test_zero_is_linked_as_equal_never_as_negated():
    f = formulas(parameters.plan(legs([(0, -120, 0), (0, 120, 0)])), "leg_1")
    assert f["leg_1_e0_ox"] == "=Params_leg_0.leg_0_e0_ox"


def test_values_that_differ_keep_their_own_numbers():
    plan = parameters.plan(legs([(-150, -120, 0), (149.9, -120, 0)]))
    assert formulas(plan, "leg_1")["leg_1_e0_ox"] is None
    assert formulas(plan, "leg_1")["leg_1_e0_oy"] == "=Params_leg_0.leg_0_e0_oy"


def test_different_structure_or_label_is_not_linked():
    tri = {"start": [0, 0], "curves": [{"type": "line", "end": p} for p in ([10, 0], [0, 10], [0, 0])]}
    prog = make([part("leg", 0), part("leg", 1, outer=tri), part("arm", 0)])
    plan = parameters.plan(prog)
    assert [p.master for p in plan.parts] == [None, None, None]
    assert all(c.formula is None or c.note == parameters.RECTANGLE_NOTE for p in plan.parts for c in p.cells)


def test_turned_copies_link_origin_and_yaw_through_a_turn_cell():
    spokes = [part("spoke", k, origin=(300 * math.cos(math.radians(72 * k - 90)),
                                       300 * math.sin(math.radians(72 * k - 90)), 50),
                   rotation=(72 * k - 90, 0, 90)) for k in range(5)]
    prog = make(spokes)
    plan = parameters.plan(prog)
    for k in range(1, 5):
        cells = {c.alias: c for c in plan.parts[k].cells}
        turn = cells["spoke_%d_turn" % k]
        assert turn.value == pytest.approx(72 * k) and turn.paths == () and turn.row == parameters.FIRST_ROW
        assert "cos(spoke_%d_turn)" % k in cells["spoke_%d_e0_ox" % k].formula
        assert cells["spoke_%d_e0_yaw" % k].formula == "=Params_spoke_0.spoke_0_e0_yaw + spoke_%d_turn" % k
        assert cells["spoke_%d_e0_oz" % k].formula == "=Params_spoke_0.spoke_0_e0_oz"
        for key, value in zip(("ox", "oy", "yaw"), prog.parts[k].extrusions[0].plane.origin[:2]
                              + (prog.parts[k].extrusions[0].plane.rotation[0],)):
            assert evaluate(plan, cells["spoke_%d_e0_%s" % (k, key)].formula, k) == pytest.approx(value, abs=1e-9)


def test_turn_about_the_programs_rotational_axis():
    centre = (100.0, -40.0)
    feet = [part("foot", k, origin=(centre[0] + 200 * math.cos(math.radians(90 * k)),
                                    centre[1] + 200 * math.sin(math.radians(90 * k)), 0),
                 rotation=(90 * k, 0, 0)) for k in range(4)]
    prog = make(feet, category="table",
                symmetry={"type": "rotational", "origin": [centre[0], centre[1], 0], "axis": [0, 0, 1], "order": 4})
    plan = parameters.plan(prog)
    for k in range(1, 4):
        for axis, key in enumerate(("ox", "oy")):
            cell = next(c for c in plan.parts[k].cells if c.alias == "foot_%d_e0_%s" % (k, key))
            assert "cos(foot_%d_turn)" % k in cell.formula
            assert evaluate(plan, cell.formula, k) == pytest.approx(prog.parts[k].extrusions[0].plane.origin[axis])


def test_a_yaw_change_without_the_matching_origin_is_no_link():
    prog = make([part("leg", 0, origin=(100, 0, 0)), part("leg", 1, origin=(100, 0, 0), rotation=(45, 0, 0))])
    f = formulas(parameters.plan(prog), "leg_1")
    assert "leg_1_turn" not in f
    assert f["leg_1_e0_yaw"] is None and f["leg_1_e0_ox"] is None  # no image of leg_0: its own numbers


def links_of(prog):
    plan = parameters.plan(prog)
    return plan, parameters.links(prog, {i: (p.sheet, p.extrusions) for i, p in enumerate(plan.parts)})


def assert_formulas_give_the_program(plan):
    for k, p in enumerate(plan.parts):
        for c in p.cells:
            if c.formula:
                assert evaluate(plan, c.formula, k) == pytest.approx(c.value, abs=1e-6), c.alias


def test_spokes_drawn_on_one_plane_origin_turn_about_its_vertical_line():
    prog = office_chair()  # every spoke and caster on a plane through the column axis at (0, -39)
    plan, found = links_of(prog)
    names = [p.name for p in prog.parts]
    for label in ("spoke", "caster"):
        for k in range(1, 5):
            link = found[names.index("%s_%d" % (label, k))]
            assert (link.master, link.turn % 360, link.centre) == (names.index(label + "_0"), pytest.approx(72 * k),
                                                                   COLUMN)
    assert "(Params_spoke_0.spoke_0_e0_oy + 39) * sin(spoke_1_turn)" in formulas(plan, "spoke_1")["spoke_1_e0_ox"]
    assert_formulas_give_the_program(plan)


def test_copies_turn_about_the_axis_other_copies_were_found_turned_about():
    chair = program.load(os.path.join(EXAMPLES, "office_chair" + program.SUFFIX))
    moved = program.transformed(chair, translation=COLUMN + (0.0,))  # the casters' origins turned about the column
    plan, found = links_of(moved)
    casters = [i for i, p in enumerate(moved.parts) if p.label == "caster"]
    assert [found[i].centre for i in casters[1:]] == [COLUMN] * 4
    assert_formulas_give_the_program(plan)


def test_examples_link_their_repeated_parts():
    for prog in example_programs():
        plan = parameters.plan(prog)
        assert_formulas_give_the_program(plan)
        names = {p.part: p for p in plan.parts}
        if "spoke_4" in names:
            assert names["spoke_4"].master == "spoke_0"
            assert any(c.alias == "spoke_4_turn" for c in names["spoke_4"].cells)
        if "leg_3" in names:
            assert names["leg_3"].master == "leg_0"


# ----------------------------------------------------------------------------- expressions


def test_expressions_use_the_sheet_names_freecad_gave():
    prog = legs([(-150, -120, 0), (150, -120, 0)])
    plan = parameters.plan(prog, {"leg_0": "Params_leg_0001"}, model_sheet="Params_model001")
    assert plan.length(0, "leg_0_e0_d1") == "Params_leg_0001.leg_0_e0_d1 * Params_model001.positive_scale"
    assert plan.length(0, "leg_0_e0_d1", 2) == "2 * Params_leg_0001.leg_0_e0_d1 * Params_model001.positive_scale"
    assert plan.angle(1, "leg_1_e0_l0_c0_x", -1) == "-Params_leg_1.leg_1_e0_l0_c0_x"
    assert formulas(plan, "leg_1")["leg_1_e0_ox"] == "=-Params_leg_0001.leg_0_e0_ox"
    assert plan.placement(1, 0) == (
        "create(<<placement>>; create(<<vector>>; Params_leg_1.leg_1_e0_ox * Params_model001.positive_scale; "
        "Params_leg_1.leg_1_e0_oy * Params_model001.positive_scale; Params_leg_1.leg_1_e0_oz * Params_model001.positive_scale); "
        "create(<<rotation>>; Params_leg_1.leg_1_e0_yaw; Params_leg_1.leg_1_e0_pitch; Params_leg_1.leg_1_e0_roll))")


def test_bindings_list_every_attribute_cell_with_its_address():
    plan = parameters.plan(legs([(-150, -120, 0), (150, -120, 0)]))
    bindings = plan.bindings()
    assert ["Params_leg_0", "leg_0_e0_d1", "B8", ["parts[0].extrusions[0].extent.distance"]] in bindings
    closing = next(b for b in bindings if b[1] == "leg_0_e0_l0_c3_x")
    assert closing[3] == ["parts[0].extrusions[0].profile.outer.curves[3].end[0]",
                          "parts[0].extrusions[0].profile.outer.start[0]"]


@pytest.mark.parametrize("value, text", [(0.0, "0"), (-0.0, "0"), (12.5, "12.5"), (-3.0, "-3"), (1e-05, "1e-05"),
                                         (0.1 + 0.2, "0.30000000000000004")])
def test_number_text_is_exact_and_short(value, text):
    assert parameters.number_text(value) == text
    assert float(text) == value


def test_sums_of_cells_read_as_freecad_expressions():
    leg, seat = "Params_leg_0.leg_0_e0_d1", "Params_seat_0.seat_0_e0_oz"
    s = parameters.Sum({leg: 1}) + 10 - parameters.Sum({seat: 1})
    assert s.text() == "Params_leg_0.leg_0_e0_d1 - Params_seat_0.seat_0_e0_oz + 10"
    assert (s * -0.5).text() == "-0.5 * Params_leg_0.leg_0_e0_d1 + 0.5 * Params_seat_0.seat_0_e0_oz - 5"
    assert (s - s).text() == "0" and (s - s).is_zero
