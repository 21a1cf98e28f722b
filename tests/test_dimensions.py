"""The named dimensions each example gets, and that they equal the built geometry (no FreeCAD)."""

import math
import os
import re

import pytest

from freecad_img2cad import attachments, parameters, program
from generated_forms import COLUMN, office_chair
from test_attachments import boxes, moved, touching

EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")
NAMES = {
    "chair": {"seat_height": 460, "seat_width": 440, "seat_depth": 420, "back_height": 440, "leg_section": 35},
    "pedestal_table": {"height": 750, "top_thickness": 30, "top_diameter": 900},
    "cabinet": {"width": 800, "depth": 400, "height": 920, "panel_thickness": 18, "shelf_0_height": 480},
    "office_chair": {"seat_height": 520, "seat_width": 500, "seat_depth": 480, "spoke_length": 330},
}


def planned(name):
    prog = program.load(os.path.join(EXAMPLES, name + ".img2cad.json"))
    return prog, parameters.plan(prog, contacts=attachments.derive(prog))


def evaluate(formula, plan, values):
    """A driven cell's formula evaluated at the names' `values` (it is "k * name + ... + constant")."""
    text = formula[1:]
    for d in sorted(plan.named, key=lambda d: -len(d.name)):
        text = text.replace("%s.%s" % (plan.model_sheet, d.name), repr(float(values[d.name])))
    return eval(text, {"__builtins__": {}})


@pytest.mark.parametrize("name", sorted(NAMES))
def test_each_example_names_its_dimensions_with_the_built_values(name):
    _, plan = planned(name)
    assert {d.name: d.value for d in plan.named} == NAMES[name]
    model = {c.alias: c for c in plan.model_cells}
    assert all(model[n].formula is None for n in NAMES[name])  # inputs only: no sheet cycle


@pytest.mark.parametrize("name", sorted(NAMES))
def test_driven_cells_keep_their_built_values_and_follow_the_names(name):
    _, plan = planned(name)
    values = {d.name: d.value for d in plan.named}
    driven = [c for p in plan.parts for c in p.cells if "Params_model." in (c.formula or "")]
    assert driven
    for cell in driven:
        assert evaluate(cell.formula, plan, values) == pytest.approx(cell.value, abs=1e-9), cell.alias


def test_seat_height_lengthens_the_first_leg_only_and_the_copies_follow_it():
    _, plan = planned("chair")
    cells = {(p.part, c.alias): c for p in plan.parts for c in p.cells}
    assert cells[("leg_0", "leg_0_e0_d1")].formula == "=Params_model.seat_height - 30"
    assert cells[("leg_3", "leg_3_e0_d1")].formula == "=Params_leg_0.leg_0_e0_d1"
    assert cells[("leg_0", "leg_0_e0_ox")].formula == "=-0.5 * Params_model.seat_width + 40"


def test_a_table_height_keeps_the_top_thickness_out_of_the_pedestal():
    _, plan = planned("pedestal_table")
    pedestal = {c.alias: c for c in plan.parts[1].cells}
    assert pedestal["pedestal_0_e0_d1"].formula == "=Params_model.height - Params_model.top_thickness + 10"


def test_a_base_of_turned_copies_does_not_move_with_the_seat_depth():
    _, plan = planned("office_chair")
    drives = {d.name: {plan.parts[i].part for i, _, _, _ in d.drives} for d in plan.named}
    assert drives["seat_depth"] == {"seat_0", "arm_0"}


def test_spoke_length_reaches_all_five_spokes_out_and_keeps_the_casters_at_their_tips():
    prog, plan = planned("office_chair")
    cells = {(p.part, c.alias): c for p in plan.parts for c in p.cells}
    assert cells[("spoke_0", "spoke_0_e0_l0_c0_x")].formula == "=Params_model.spoke_length"
    assert cells[("spoke_0", "spoke_0_e0_l0_c1_x")].formula == "=Params_model.spoke_length"
    assert cells[("caster_0", "caster_0_e0_oy")].formula == "=-Params_model.spoke_length + 20"
    after = moved(prog, plan, {"Params_model.spoke_length": 250})
    for k in range(5):
        spoke, caster = after.part("spoke", k), after.part("caster", k)
        assert [c.end[0] for c in spoke.extrusions[0].profile.outer.curves[:2]] == [250, 250]
        assert math.hypot(*caster.extrusions[0].plane.origin[:2]) == pytest.approx(230, abs=1e-9)  # 20 in from the tip
    assert boxes(after)["spoke_0"].lo[1] == pytest.approx(-250)
    assert touching(prog) <= touching(after)  # the casters still carry the spokes


def test_a_generated_star_base_gets_spoke_length_and_every_caster_stays_at_its_tip():
    prog = office_chair()  # every spoke and caster on a plane through the column axis, as the generator draws them
    plan = parameters.plan(prog, contacts=attachments.derive(prog))
    assert {d.name: d.value for d in plan.named}["spoke_length"] == 330
    after = moved(prog, plan, {"Params_model.spoke_length": 250})
    for k in range(5):
        spoke, caster = after.part("spoke", k), after.part("caster", k)
        assert [c.end[0] for c in spoke.extrusions[0].profile.outer.curves[:2]] == [250, 250]
        wheel = caster.extrusions[0].plane.to_world(caster.extrusions[0].profile.outer.curves[0].center)
        assert math.hypot(wheel[0] - COLUMN[0], wheel[1] - COLUMN[1]) == pytest.approx(230, abs=1e-9)
    assert touching(prog) <= touching(after)


def noisy_chair():
    """The chair as a fit leaves it: a leg and the seat's right edge 77 picometres off round numbers."""
    data = program.to_dict(program.load(os.path.join(EXAMPLES, "chair.img2cad.json")))
    names = [(p["label"], p["instance"]) for p in data["parts"]]
    leg, seat = names.index(("leg", 0)), names.index(("seat", 0))
    data["parts"][leg]["extrusions"][0]["extent"]["distance"] += 7.7e-8
    for curve in data["parts"][seat]["extrusions"][0]["profile"]["outer"]["curves"]:
        if curve["end"][0] > 0:
            curve["end"][0] += 7.7e-8
    return program.from_dict(data)


def test_constants_near_round_values_are_written_on_the_nanometre_grid():
    prog = noisy_chair()
    plan = parameters.plan(prog, contacts=attachments.derive(prog))
    cells = {c.alias: c for p in plan.parts for c in p.cells}
    assert cells["leg_0_e0_d1"].formula == "=Params_model.seat_height - 30"
    assert cells["seat_0_e0_l0_c0_x"].formula == "=0.5 * Params_model.seat_width - 30"
    assert cells["seat_0_e0_l0_c1_x"].formula == "=0.5 * Params_model.seat_width"
    values = {d.name: d.value for d in plan.named}
    formulas = [c for c in cells.values() if c.formula] + [c for c in plan.model_cells if c.formula]
    assert not [c.formula for c in formulas if re.search(r"e-\d|\.\d{7}", c.formula)]  # no float noise
    for cell in cells.values():
        if "Params_model." in (cell.formula or ""):
            assert evaluate(cell.formula, plan, values) == pytest.approx(cell.value, abs=1e-6), cell.alias


def test_a_name_whose_parts_are_absent_is_left_out():
    prog, _ = planned("chair")
    data = program.to_dict(prog)
    data["parts"] = [p for p in data["parts"] if p["label"] != "back"]
    names = {d.name for d in parameters.plan(program.from_dict(data)).named}
    assert "back_height" not in names and "seat_width" in names
    data["parts"] = [p for p in data["parts"] if p["label"] != "seat"]
    assert parameters.plan(program.from_dict(data)).named == ()
