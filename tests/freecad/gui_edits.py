"""GUI edit test (issue 18), run as a macro by `freecad` under Xvfb (see gui_smoke.sh).

Imports each example with the real Import command, then edits it the way a user does: types a
new value into a spreadsheet cell and recomputes. After every edit it checks on the shapes the
view shows that the edit did what its name says, that every pair of parts that touched as built
still touches (distToShape within CONTACT_TOL) and that mirrored or turned copies still mirror
or turn their first (bounding boxes). Saves one screenshot per example, after its edits, to
IMG2CAD_SMOKE_OUT/edits/ (gui_smoke.sh always sets it). Writes result.json there and leaves
with os._exit: 0 when every check passed, else 1.
"""

import json
import os
import sys
import time
import traceback

import FreeCAD
import FreeCADGui

OUT = os.environ["IMG2CAD_SMOKE_OUT"]
sys.path.insert(0, os.path.join(os.environ["IMG2CAD_REPO"], "tests", "freecad"))
from test_img2cad_attachments import CONTACT_TOL, contacts, distance, shapes  # noqa: E402
from test_img2cad_builder import BOX_TOL, REPO, part_shape  # noqa: E402
from gui_checks import check  # noqa: E402

X, Y = (1, 0, 0), (0, 1, 0)


# ----------------------------------------------------------------------------- the cases
# Each edit: (part or None for Params_model, alias, change in mm, [(part, box field, its change)]).
# Each symmetry: (first, copy, ("mirror", normal) or ("turn", degrees about z)).

CASES = {
    "chair": {
        "edits": [
            (None, "seat_height", 50, [("seat_0", "ZMax", 50), ("back_0", "ZMin", 50), ("leg_3", "ZLength", 50)]),
            ("leg_0", "leg_0_e0_d1", 30, [("leg_0", "ZLength", 30), ("leg_3", "ZLength", 30), ("seat_0", "ZMax", 30)]),
            (None, "seat_width", 60, [("seat_0", "XLength", 60)]),
            ("leg_0", "leg_0_e0_ox", 30, [("stretcher_0", "XMin", 30), ("stretcher_0", "XLength", 0)]),  # legs in
        ],
        "symmetry": [("leg_0", "leg_1", ("mirror", X)), ("leg_0", "leg_2", ("mirror", Y)),
                     ("leg_2", "leg_3", ("mirror", X)), ("stretcher_0", "stretcher_1", ("mirror", X))],
    },
    "office_chair": {
        "edits": [  # the spoke's tip is its profile's two far corners; spoke_length moves both, and the casters
            (None, "spoke_length", -80, [("spoke_0", "YLength", -80), ("caster_0", "YMin", 80)]),
            ("spoke_0", "spoke_0_e0_l0_c0_x", 40, [("spoke_0", "YLength", 40)]),
            ("spoke_0", "spoke_0_e0_l0_c1_x", 40, [("spoke_0", "YLength", 0)]),
        ],
        "symmetry": [(first, "%s_%d" % (first[:-2], k), ("turn", 72 * k)) for first in ("spoke_0", "caster_0")
                     for k in range(1, 5)] + [("arm_0", "arm_1", ("mirror", X))],
    },
    "pedestal_table": {
        "edits": [
            (None, "height", 40, [("top_0", "ZMax", 40)]),
            (None, "top_diameter", 100, [("top_0", "XLength", 100)]),
        ],
        "symmetry": [],
    },
    "cabinet": {
        "edits": [
            (None, "height", 100, [("top_0", "ZMax", 100), ("side_panel_1", "ZLength", 100)]),
            (None, "shelf_0_height", -120, [("shelf_0", "ZMin", -120), ("shelf_0", "XLength", 0)]),
        ],
        "symmetry": [("side_panel_0", "side_panel_1", ("mirror", X))],
    },
}


# ----------------------------------------------------------------------------- steps


def import_example(name):
    """A new document and the example built into it by the Import command (file dialog replaced)."""
    from freecad_img2cad import builder, commands

    doc = FreeCAD.newDocument(name)
    path = os.path.join(REPO, "examples", name + ".img2cad.json")
    commands.choose_file = lambda *a, **k: path
    FreeCADGui.runCommand("Img2CAD_ImportProgram")
    model = builder.find_model(doc)
    check(model is not None and not invalid(doc), "%s: imported with no invalid feature" % name)
    return doc, model


def invalid(doc):
    return [o.Name for o in doc.Objects if {"Invalid", "Error"} & set(o.State)]


def type_into_cell(doc, model, part, alias, change):
    """What a user does in the spreadsheet: a new number in the cell, then Recompute."""
    sheet = model.model_sheet if part is None else model.sheets[part]
    value = sheet.get(alias) + change
    sheet.set(alias, "%r" % value)
    doc.recompute()
    check(not invalid(doc), "%s.%s = %g recomputes cleanly" % (sheet.Name, alias, value))


def boxes(model):
    return {name: shape.BoundBox for name, shape in shapes(model).items()}


def check_moves(what, before, after, expected):
    for part, field, change in expected:
        got = getattr(after[part], field) - getattr(before[part], field)
        check(abs(got - change) <= 1e-6, "%s: %s.%s changed by %.6g (expected %g)" % (what, part, field, got, change))


def check_contacts(what, model, pairs):
    found = shapes(model)
    gaps = {(a, b): distance(found[a], found[b]) for a, b in pairs}
    apart = {pair: gap for pair, gap in gaps.items() if gap > CONTACT_TOL}
    check(not apart, "%s: all %d contacts as built still touch%s"
          % (what, len(pairs), "".join("; %s-%s %.3g mm apart" % (a, b, g) for (a, b), g in sorted(apart.items()))))


def image_box(model, first, how):
    """The bounding box `first` would have mirrored (about the plane through 0) or turned about z."""
    shape = part_shape(model, first)
    kind, value = how
    if kind == "mirror":
        return shape.mirror(FreeCAD.Vector(0, 0, 0), FreeCAD.Vector(*value)).BoundBox
    turned = shape.copy()
    turned.rotate(FreeCAD.Vector(0, 0, 0), FreeCAD.Vector(0, 0, 1), value)
    return turned.BoundBox


def check_symmetry(what, model, pairs):
    for first, copy, how in pairs:
        want, got = image_box(model, first, how), part_shape(model, copy).BoundBox
        off = max(abs(getattr(want, f) - getattr(got, f)) for f in ("XMin", "YMin", "ZMin", "XMax", "YMax", "ZMax"))
        check(off <= BOX_TOL, "%s: %s is %s %s %s (box off by %.3g mm)"
              % (what, copy, first, how[0] + "ed", how[1], off))


def screenshot(doc, name):
    """The edited model in an isometric view, fitted, to OUT/<name>.png."""
    FreeCADGui.getDocument(doc.Name).ActiveView.viewIsometric()
    view = FreeCADGui.ActiveDocument.ActiveView
    view.fitAll()
    png = os.path.join(OUT, name + ".png")
    view.saveImage(png, 800, 600, "White")
    check(os.path.getsize(png) > 0, "%s: screenshot %s" % (name, png))
    return png


def run_case(name, case):
    doc, model = import_example(name)
    pairs = contacts(model)
    check(pairs, "%s: %d pairs of parts touch as built" % (name, len(pairs)))
    check_symmetry(name + " as built", model, case["symmetry"])
    for part, alias, change, expected in case["edits"]:
        what = "%s, %s %+g" % (name, alias, change)
        before = boxes(model)
        type_into_cell(doc, model, part, alias, change)
        check_moves(what, before, boxes(model), expected)
        check_contacts(what, model, pairs)
        check_symmetry(what, model, case["symmetry"])
    return screenshot(doc, name)


def main():
    result = {"ok": False, "screenshots": []}
    started = time.monotonic()
    try:
        os.makedirs(OUT, exist_ok=True)
        FreeCADGui.activateWorkbench("Img2CADWorkbench")
        for name, case in CASES.items():
            result["screenshots"].append(run_case(name, case))
        result["ok"] = True
    except Exception as e:
        traceback.print_exc()
        result["error"] = "%s: %s" % (type(e).__name__, e)
    result["seconds"] = round(time.monotonic() - started, 2)
    with open(os.path.join(OUT, "result.json"), "w", encoding="utf-8") as f:
        json.dump(result, f)
    print("edits result:", json.dumps(result), flush=True)
    os._exit(0 if result["ok"] else 1)


main()
