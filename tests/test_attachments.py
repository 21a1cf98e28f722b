"""Attachments found from a program's geometry, checked against its parts, and the formulas
the planner makes of them (no FreeCAD: the formulas are evaluated here)."""

import math
import os
import re

import pytest

from freecad_img2cad import attachments, parameters, program
from freecad_img2cad.attachments import Attachment, AttachmentError, Support

EXAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples")


def example(name):
    return program.load(os.path.join(EXAMPLES, name + program.SUFFIX))


def found(name):
    """{(kind, part, face or axis): (supports, offsets)} of an example's derived attachments."""
    return {(a.kind, a.part, a.face or a.axis): (a.supports, a.offset) for a in attachments.derive(example(name))}


def test_chair_seat_and_back_rest_on_the_legs_and_stretchers_span_them():
    got = found("chair")
    assert got[("rests_on", "seat_0", "bottom")] == (("leg_0", "leg_1", "leg_2", "leg_3"), (0.0,))
    assert got[("rests_on", "back_0", "bottom")] == (("leg_2", "leg_3"), (0.0,))
    assert got[("spans", "stretcher_0", "y")] == (("leg_0", "leg_2"), (-17.5, 17.5))
    assert got[("spans", "stretcher_2", "x")] == (("leg_2", "leg_3"), (-17.5, 17.5))
    assert got[("rests_on", "leg_0", "bottom")] == (("floor",), (0.0,))


def test_office_chair_stacks_spoke_on_caster_and_seat_back_arms_on_the_column():
    got = found("office_chair")
    assert got[("rests_on", "spoke_0", "bottom")] == (("caster_0",), (-10.0,))
    assert got[("rests_on", "seat_0", "bottom")] == (("swivel_column_0",), (-10.0,))
    for part in ("back_0", "arm_0", "arm_1"):
        assert got[("rests_on", part, "bottom")] == (("seat_0",), (-40.0,))
    assert not any(part.startswith("spoke_") and part != "spoke_0" for _, part, _ in got)  # turned: no faces


def test_table_top_rests_on_the_pedestal():
    assert found("pedestal_table")[("rests_on", "top_0", "bottom")] == (("pedestal_0",), (-10.0,))


def test_cabinet_panels_span_the_sides_and_the_handle_hangs_on_the_door():
    got = found("cabinet")
    for part in ("bottom_0", "shelf_0", "back_panel_0"):
        assert got[("spans", part, "x")] == (("side_panel_0", "side_panel_1"), (0.0, 0.0))
    assert got[("spans", "door_0", "x")] == (("side_panel_0", "side_panel_1"), (2.0, -2.0))
    assert got[("spans", "back_panel_0", "z")] == (("plinth_0", "top_0"), (0.0, 0.0))
    assert got[("rests_on", "top_0", "bottom")] == (("side_panel_0", "side_panel_1"), (0.0,))
    assert got[("hangs_from", "handle_0", "back")] == (("door_0",), (0.0,))
    assert ("hangs_from", "back_panel_0", "front") not in got  # flush with the plinth, held by the sides


@pytest.mark.parametrize("name", ["chair", "office_chair", "pedestal_table", "cabinet"])
def test_derived_attachments_validate_and_survive_their_dict_form(name):
    prog = example(name)
    derived = attachments.derive(prog)
    names = [p.name for p in prog.parts]
    attachments.validate(derived, names)
    assert attachments.from_dicts([attachments.to_dict(a) for a in derived], names) == derived


def rest(part, on, face="bottom", kind="rests_on", support_face="top", offset=0.0):
    return Attachment(kind, part, (Support(on, support_face),), (offset,), face=face)


@pytest.mark.parametrize("items, path, reason", [
    ([rest("seat_0", "leg_0"), rest("back_0", "leg_0"), rest("arm_0", "leg_7")], "attachments[2].on[0]",
     "unknown part leg_7"),
    ([rest("seat_9", "leg_0")], "attachments[0].part", "unknown part seat_9"),
    ([rest("seat_0", "leg_0", support_face="up")], "attachments[0].on[0].face", "unknown face"),
    ([rest("seat_0", "leg_0", face="top", kind="hangs_from", support_face="top")], "attachments[0].on[0].face",
     "faces must be opposite"),
    ([rest("seat_0", "leg_0", face="top")], "attachments[0].face", "rests_on is for the bottom face"),
    ([rest("seat_0", "leg_0", support_face="left")], "attachments[0].on[0].face", "not on the z axis"),
    ([rest("seat_0", "seat_0")], "attachments[0].on[0]", "cannot carry itself"),
    ([rest("seat_0", "leg_0"), rest("seat_0", "back_0")], "attachments[1]", "already driven"),
    ([rest("seat_0", "back_0"), rest("back_0", "leg_0"), rest("leg_0", "seat_0")], "attachments[0]",
     "cycle seat_0 -> back_0 -> leg_0 -> seat_0"),
    ([rest("seat_0", "floor", support_face="bottom")], "attachments[0].on[0]", "floor"),
    ([rest("seat_0", "leg_0", offset=float("nan"))], "attachments[0].offset", "finite"),
    ([Attachment("spans", "seat_0", (Support("leg_0", "right"),), (0.0,), axis="x")], "attachments[0].on",
     "two supports"),
])
def test_validation_names_the_field_and_the_reason(items, path, reason):
    with pytest.raises(AttachmentError) as e:
        attachments.validate(items, ["seat_0", "leg_0", "back_0", "arm_0"])
    assert e.value.path == path
    assert reason in e.value.reason


@pytest.mark.parametrize("item, path", [
    ({"kind": "glued", "part": "seat_0", "on": [], "offset": 0}, "attachments[0].kind"),
    ({"kind": "rests_on", "part": "seat_0", "face": "bottom", "on": [{"part": "leg_0"}], "offset": 0},
     "attachments[0].on"),
    ({"kind": "rests_on", "part": "seat_0", "face": "bottom", "on": [], "offset": True}, "attachments[0].offset"),
    ({"kind": "rests_on", "part": "seat_0", "face": "bottom", "axis": "x", "on": [], "offset": 0},
     "attachments[0].axis"),
    ({"kind": "spans", "part": "seat_0", "on": [], "offset": [0, 0]}, "attachments[0].axis"),
])
def test_malformed_dicts_are_refused_with_their_path(item, path):
    with pytest.raises(AttachmentError) as e:
        attachments.from_dicts([item], ["seat_0", "leg_0"])
    assert e.value.path == path


# ----------------------------------------------------------------------------- formulas


FREECAD_FUNCTIONS = {"cos": lambda deg: math.cos(math.radians(deg)), "sin": lambda deg: math.sin(math.radians(deg))}


def evaluate(plan, values):
    """Every cell's value with the formulas evaluated (refs "Sheet.alias", and a turned copy's own
    turn cell by its bare alias), a dict by ref; and the evaluator of an expression."""
    cells = {"%s.%s" % (p.sheet, c.alias): c for p in plan.parts for c in p.cells}
    cells.update({"%s.%s" % (plan.model_sheet, c.alias): c for c in plan.model_cells if not c.formula})  # named inputs
    done = {}

    def value(ref):
        if ref not in done:
            cell = cells[ref]
            if ref in values:  # a typed number replaces a formula, as in FreeCAD
                done[ref] = values[ref]
            else:
                done[ref] = cell.value if not cell.formula else expression(cell.formula[1:], ref.split(".")[0])
        return done[ref]

    def expression(text, sheet=None):
        text = re.sub(r"Params_\w+\.\w+", lambda m: repr(value(m.group(0))), text)
        own = lambda m: repr(value("%s.%s" % (sheet, m.group(0)))) if "%s.%s" % (sheet, m.group(0)) in cells \
            else m.group(0)
        return eval(re.sub(r"\b[a-z]\w*\b", own, text), dict(FREECAD_FUNCTIONS))  # numbers, cos and sin only

    for ref in cells:
        value(ref)
    return done, expression


def moved(prog, plan, values):
    """The program FreeCAD's model would read back after `values` ({ref: number}) are typed in:
    every cell evaluated into its program fields, each part moved by its planned shift."""
    done, expression = evaluate(plan, values)
    data = program.to_dict(prog)
    for part in plan.parts:
        for cell in part.cells:
            for path in cell.paths:
                parameters.assign(data, path, done["%s.%s" % (part.sheet, cell.alias)])
    for part, move in zip(data["parts"], plan.shifts):
        for ext in part["extrusions"] if move else ():
            ext["plane"]["origin"] = [o + expression(m) for o, m in zip(ext["plane"]["origin"], move)]
    return program.from_dict(data)


def boxes(prog):
    return {p.name: attachments.part_box(p) for p in prog.parts}


def touching(prog, tol=0.01):
    """The pairs of parts whose boxes touch (a box test: a necessary condition for the shapes)."""
    found = boxes(prog)
    names = sorted(found)
    return {(a, b) for k, a in enumerate(names) for b in names[k + 1:] if found[a].touches(found[b], tol)}


def contact_plan(name):
    prog = example(name)
    return prog, parameters.plan(prog, contacts=attachments.derive(prog))


def test_the_seat_moves_by_what_a_typed_leg_length_adds():
    _, plan = contact_plan("chair")
    seat = [p.part for p in plan.parts].index("seat_0")
    for length, rise in ((400, -30), (480, 50)):
        _, expression = evaluate(plan, {"Params_leg_0.leg_0_e0_d1": length})
        assert [expression(m) for m in plan.shifts[seat]] == [0, 0, rise]
    assert evaluate(plan, {})[1](plan.shifts[seat][2]) == 0  # as built, nothing moves


def test_stretchers_follow_the_faces_of_legs_moved_in():
    _, plan = contact_plan("chair")
    values, _ = evaluate(plan, {"Params_leg_0.leg_0_e0_oy": -150, "Params_leg_0.leg_0_e0_ox": -170})
    oy, d1 = values["Params_stretcher_0.stretcher_0_e0_oy"], values["Params_stretcher_0.stretcher_0_e0_d1"]
    assert (oy - d1, oy + d1) == (-150, 150)  # leg middles, as built
    assert values["Params_stretcher_2.stretcher_2_e0_d1"] == 170
    stretcher_1 = next(c for p in plan.parts if p.part == "stretcher_1" for c in p.cells if c.alias.endswith("e0_d1"))
    assert stretcher_1.note == "follows stretcher_0"
    notes = {c.alias: c.note for p in plan.parts for c in p.cells}
    assert notes["stretcher_0_e0_d1"] == "spans leg_0 to leg_2"


def test_only_a_span_nothing_else_holds_keeps_its_place_on_its_first_support_across():
    chair = {(h.part, h.support, attachments.AXES[h.axis], h.side, h.offset)
             for h in attachments.across(example("chair"), attachments.derive(example("chair")))}
    assert chair == {("stretcher_0", "leg_0", "x", 0, 0.0), ("stretcher_1", "leg_1", "x", 0, 0.0),
                     ("stretcher_2", "leg_2", "y", 0, 0.0)}  # on the legs' middles
    cabinet = example("cabinet")
    assert attachments.across(cabinet, attachments.derive(cabinet)) == ()  # the back panel meets the shelf and bottom


@pytest.mark.parametrize("edits", [{"Params_leg_0.leg_0_e0_ox": -150}, {"Params_leg_0.leg_0_e0_oy": -160},
                                   {"Params_model.seat_width": 380}, {"Params_model.seat_depth": 360},
                                   {"Params_leg_0.leg_0_e0_ox": -150, "Params_leg_0.leg_0_e0_oy": -160}])
def test_stretchers_follow_the_legs_they_span_sideways(edits):
    prog, plan = contact_plan("chair")
    after = moved(prog, plan, edits)
    box = boxes(after)
    for a in attachments.derive(prog):
        if a.kind != "spans":
            continue
        part, legs = box[a.part], [box[s] for s in a.supports]
        across = 1 - a.axis_index  # the other horizontal axis
        for leg in legs:
            assert part.touches(leg, 0.01), (a.part, edits)
            assert leg.lo[across] - 1e-6 <= part.lo[across] and part.hi[across] <= leg.hi[across] + 1e-6, a.part
        assert legs[0].lo[a.axis_index] - 1e-6 <= part.lo[a.axis_index] \
            and part.hi[a.axis_index] <= legs[1].hi[a.axis_index] + 1e-6, a.part  # no end pokes out
    assert touching(prog) <= touching(after)


def test_a_face_an_attachment_meets_stays_flat():
    _, plan = contact_plan("chair")
    cells = {c.alias: c for p in plan.parts for c in p.cells}
    assert cells["back_0_e0_l0_c3_y"].formula == "=Params_back_0.back_0_e0_l0_c0_y"
    assert cells["back_0_e0_l0_c3_y"].note == "keeps back_0's bottom face flat"


def test_turned_copies_move_by_the_turned_move_of_their_first():
    _, plan = contact_plan("office_chair")
    names = [p.part for p in plan.parts]
    assert plan.shifts[names.index("spoke_3")] == plan.shifts[names.index("spoke_0")]  # only z moves
    assert plan.shifts[names.index("caster_2")] == ("0", "0", "-Params_caster_0.caster_0_e0_oz")  # kept on the floor


def test_without_contacts_the_plan_has_no_moves():
    plan = parameters.plan(example("chair"))
    assert not any(plan.shifts) and not any(c.note and not c.note.startswith("follows")
                                            for p in plan.parts for c in p.cells)
