"""The named dimensions each example gets, and that they equal the built geometry (no FreeCAD)."""

import os

import pytest

from freecad_img2cad import attachments, parameters, program

EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")
NAMES = {
    "chair": {"seat_height": 460, "seat_width": 440, "seat_depth": 420, "back_height": 440, "leg_section": 35},
    "pedestal_table": {"height": 750, "top_thickness": 30, "top_diameter": 900},
    "cabinet": {"width": 800, "depth": 400, "height": 920, "panel_thickness": 18, "shelf_0_height": 480},
    "office_chair": {"seat_height": 520, "seat_width": 500, "seat_depth": 480},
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


def test_a_name_whose_parts_are_absent_is_left_out():
    prog, _ = planned("chair")
    data = program.to_dict(prog)
    data["parts"] = [p for p in data["parts"] if p["label"] != "back"]
    names = {d.name for d in parameters.plan(program.from_dict(data)).named}
    assert "back_height" not in names and "seat_width" in names
    data["parts"] = [p for p in data["parts"] if p["label"] != "seat"]
    assert parameters.plan(program.from_dict(data)).named == ()
