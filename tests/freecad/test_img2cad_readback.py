"""Read-back: edited spreadsheets -> program, also across save and reopen (run under freecadcmd)."""

import os
import shutil
import tempfile
import unittest

import FreeCAD as App
import Part

from freecad_img2cad import builder, program, readback
from test_img2cad_builder import (EXAMPLES, FreeCADCase, circle, extrusion, five_spokes, four_legs, load_example,
                                  make_program, numbers, rect, slotted_top)

TOL = 1e-9


def add_sketch(body, placement, geometry):
    """A user's sketch in `body` (not attached: its placement is given)."""
    sketch = body.newObject("Sketcher::SketchObject", "UserSketch")
    sketch.Placement = placement
    sketch.addGeometry(geometry, False)
    return sketch


def add_feature(body, kind, sketch, **properties):
    """A user's Pad or Pocket on `sketch`, as the PartDesign commands make them."""
    feature = body.newObject("PartDesign::" + kind, "User" + kind)
    feature.Profile = sketch
    for name, value in properties.items():
        setattr(feature, name, value)
    body.Document.recompute()
    return feature


def square(x0, y0, x1, y1):
    corners = [App.Vector(x0, y0, 0), App.Vector(x1, y0, 0), App.Vector(x1, y1, 0), App.Vector(x0, y1, 0)]
    return [Part.LineSegment(corners[k], corners[(k + 1) % 4]) for k in range(4)]


class ReadBack(FreeCADCase):
    def assertSamePrograms(self, got, expected):
        """Same numbers and parts; the attachments the builder kept (the stated or the derived ones)."""
        self.assertEqual(got.attachments, builder.contacts_of(expected))
        a, b = program.to_dict(got), program.to_dict(expected)
        a.pop("attachments", None)
        b.pop("attachments", None)
        na, nb = numbers(a), numbers(b)
        self.assertEqual(len(na), len(nb))
        for x, y in zip(na, nb):
            self.assertAlmostEqual(x, y, delta=TOL * max(1.0, abs(y)))
        self.assertEqual([(p["label"], p["instance"]) for p in a["parts"]],
                         [(p["label"], p["instance"]) for p in b["parts"]])

    def test_examples_read_back_unchanged(self):
        for name in EXAMPLES:
            with self.subTest(example=name):
                prog = load_example(name)
                builder.build(self.doc, prog)
                self.assertSamePrograms(readback.read_program(self.doc), prog)
                App.closeDocument(self.doc.Name)
                self.doc = App.newDocument("Img2CADTest")

    def test_edits_and_links_reach_the_program(self):
        prog = four_legs()
        model = self.build(prog)
        self.set_cell(model, "leg_0", "leg_0_e0_d1", 415.5)
        self.set_cell(model, "leg_3", "leg_3_e0_oy", 100)  # breaks leg 3's link to leg 0
        got = readback.read_program(self.doc)
        for k in range(4):
            self.assertEqual(got.part("leg", k).extrusions[0].extent.distance, 415.5)
        self.assertEqual(got.part("leg", 3).extrusions[0].plane.origin[1], 100)
        self.assertEqual(got.part("leg", 2).extrusions[0].plane.origin[1], 120)

    def test_scale_multiplies_every_length(self):
        prog = four_legs()
        model = self.build(prog)
        self.set_cell(model, None, "scale", 1.5)
        self.assertSamePrograms(readback.read_program(self.doc), program.scaled(prog, 1.5))

    def test_turned_angles_beyond_a_full_turn_are_wrapped(self):
        prog = five_spokes()
        model = self.build(prog)
        self.set_cell(model, "spoke_0", "spoke_0_e0_yaw", 170)  # spoke 4: 170 + 288 = 458 degrees
        got = readback.read_program(self.doc)
        self.assertAlmostEqual(got.part("spoke", 4).extrusions[0].plane.rotation[0], 98, delta=TOL)
        self.assertAlmostEqual(got.part("spoke", 1).extrusions[0].plane.rotation[0], 242, delta=TOL)

    def test_last_curve_end_is_the_loop_start(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 40, 30))])])
        model = self.build(prog)
        self.set_cell(model, "seat_0", "seat_0_e0_l0_c3_x", -5)  # moves the closing vertex (0, 0)
        loop = readback.read_program(self.doc).parts[0].extrusions[0].profile.outer
        self.assertEqual(loop.start, (-5.0, 0.0))
        self.assertEqual(loop.curves[-1].end, (-5.0, 0.0))

    def test_save_reopen_edit_read_back(self):
        prog = make_program([("seat", 0, [extrusion(rect(-50, -30, 50, 30), holes=[circle(0, 0, 10)])])])
        builder.build(self.doc, prog)
        folder = tempfile.mkdtemp()
        try:
            path = os.path.join(folder, "seat.FCStd")
            self.doc.saveAs(path)
            App.closeDocument(self.doc.Name)
            self.doc = App.openDocument(path)
            model = builder.find_model(self.doc)
            self.assertEqual(type(model.provenance.Proxy).__name__, "Provenance")  # the proxy came back
            self.assertEqual(sorted(model.sheets), ["seat_0"])
            self.assertEqual(len(model.bodies), 1)
            self.set_cell(model, "seat_0", "seat_0_e0_l1_c0_r", 12)
            self.assertAlmostEqual(model.bodies[0].Shape.Volume, (100 * 60 - 3.141592653589793 * 144) * 10, 6)
            got = readback.read_program(self.doc)
            self.assertEqual(got.parts[0].extrusions[0].profile.holes[0].curves[0].radius, 12)
            out = os.path.join(folder, "seat.img2cad.json")
            program.save(got, out)
            self.assertEqual(program.load(out).parts[0].extrusions[0].profile.holes[0].curves[0].radius, 12)
        finally:
            shutil.rmtree(folder)

    def test_bad_edit_names_the_cell(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 40, 30))])])
        model = self.build(prog)
        model.sheets["seat_0"].set("seat_0_e0_d1", "-3")
        with self.assertRaises(program.ProgramError) as caught:
            readback.read_program(self.doc)
        self.assertIn("Params_seat_0.seat_0_e0_d1", str(caught.exception))
        self.assertIn("must be positive", str(caught.exception))
        model.sheets["seat_0"].set("seat_0_e0_d1", "thick")
        with self.assertRaises(program.ProgramError) as caught:
            readback.read_program(self.doc)
        self.assertIn("not a number", str(caught.exception))
        model.sheets["seat_0"].clear(model.sheets["seat_0"].getCellFromAlias("seat_0_e0_d1"))
        with self.assertRaises(program.ProgramError) as caught:
            readback.read_program(self.doc)
        self.assertIn("Params_seat_0.seat_0_e0_d1", str(caught.exception))

    def assertSameGeometry(self, prog, model):
        """`prog` built afresh has the shape the edited model shows."""
        doc = App.newDocument("Rebuilt")
        try:
            rebuilt = builder.fused_shape(builder.build(doc, prog))
            shown = builder.fused_shape(model)
            self.assertSameVolume(rebuilt.Volume, shown.Volume, 1e-6)
            self.assertSameBox(rebuilt.BoundBox, shown.BoundBox)
        finally:
            App.closeDocument(doc.Name)

    def test_moved_bodies_and_app_parts_move_their_parts(self):
        prog = four_legs()
        model = self.build(prog)
        model.part_containers[0].Placement = App.Placement(App.Vector(0, 0, 100), App.Rotation())  # the seat
        model.part_bodies["leg_1"][0].Placement = App.Placement(App.Vector(10, 0, -50), App.Rotation(90, 0, 0))
        self.doc.recompute()
        got = readback.read_program(self.doc)
        self.assertEqual(got.part("seat").extrusions[0].plane.origin, (0, 0, 500))
        self.assertAlmostEqual(got.part("leg", 1).extrusions[0].plane.rotation[0], 90, delta=1e-9)
        self.assertSameGeometry(got, model)

    def test_a_part_whose_bodies_moved_apart_is_refused_by_name(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 50, 50)),
                                          extrusion(rect(100, 0, 150, 50), operation="join")])])
        model = self.build(prog)
        model.bodies[1].Placement = App.Placement(App.Vector(0, 0, 5), App.Rotation())
        self.doc.recompute()
        with self.assertRaises(program.ProgramError) as caught:
            readback.read_program(self.doc)
        self.assertIn(model.bodies[1].Label, str(caught.exception))

    def test_added_pockets_and_pads_become_cuts_and_joins(self):
        prog = make_program([("seat", 0, [extrusion(rect(-100, -100, 100, 100), origin=(0, 0, 400),
                                                    extent=("one_sided", 30.0))])])
        for kind, properties, placement in (
                ("Pocket", {"Length": 10}, App.Placement(App.Vector(0, 0, 430), App.Rotation())),  # down from the top
                ("Pocket", {"Type": "ThroughAll"}, App.Placement(App.Vector(0, 0, 430), App.Rotation())),
                ("Pocket", {"Length": 10, "Reversed": True}, App.Placement(App.Vector(0, 0, 400), App.Rotation())),
                ("Pocket", {"Type": "TwoLengths", "Length": 5, "Length2": 40},
                 App.Placement(App.Vector(0, 0, 410), App.Rotation(0, 0, 180))),
                ("Pad", {"Length": 20, "Midplane": True}, App.Placement(App.Vector(0, 0, 430), App.Rotation(0, 0, 90))),
                ("Pad", {"Length": 15, "Reversed": True}, App.Placement(App.Vector(0, 0, 400), App.Rotation()))):
            with self.subTest(kind=kind, **{k: str(v) for k, v in properties.items()}):
                try:
                    model = self.build(prog)
                    body = model.bodies[0]
                    outline = [Part.Circle(App.Vector(0, 0, 0), App.Vector(0, 0, 1), 30)] if kind == "Pocket" \
                        else square(-20, -20, 20, 20)
                    feature = add_feature(body, kind, add_sketch(body, placement, outline), **properties)
                    self.assertEqual(feature.State, ["Up-to-date"])
                    got = readback.read_program(self.doc)
                    self.assertEqual([e.operation for e in got.parts[0].extrusions],
                                     ["new", "cut" if kind == "Pocket" else "join"])
                    self.assertSameGeometry(got, model)
                finally:
                    App.closeDocument(self.doc.Name)
                    self.doc = App.newDocument("Img2CADTest")

    def test_an_added_pocket_keeps_its_place_in_the_body(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 100, 100)),
                                          extrusion(rect(0, 0, 100, 100), origin=(0, 0, 10), operation="join")])])
        model = self.build(prog)
        body = model.bodies[0]
        pad = self.doc.getObject("seat_0_e0_pad")
        sketch = add_sketch(body, App.Placement(App.Vector(0, 0, 10), App.Rotation()), square(40, 40, 60, 60))
        pocket = add_feature(body, "Pocket", sketch, Length=5)
        body.removeObject(pocket)
        body.insertObject(pocket, pad, True)  # right after the first pad: the second pad fills it again
        self.doc.recompute()
        got = readback.read_program(self.doc)
        self.assertEqual([e.operation for e in got.parts[0].extrusions], ["new", "cut", "join"])
        self.assertSameGeometry(got, model)

    def test_what_a_program_cannot_say_is_refused_by_name(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 100, 100), extent=("one_sided", 20.0))])])
        model = self.build(prog)
        body = model.bodies[0]
        fillet = body.newObject("PartDesign::Fillet", "Fillet")
        fillet.Base = (self.doc.getObject("seat_0_e0_pad"), ["Edge1"])
        self.doc.recompute()
        with self.assertRaises(program.ProgramError) as caught:
            readback.read_program(self.doc)
        self.assertIn("Fillet", str(caught.exception))
        self.doc.removeObject("Fillet")
        sketch = add_sketch(body, App.Placement(App.Vector(0, 0, 20), App.Rotation()), square(10, 10, 30, 30))
        pad = add_feature(body, "Pad", sketch, Length=10, UseCustomVector=True, Direction=App.Vector(1, 0, 1))
        self.assertEqual(pad.State, ["Up-to-date"])
        with self.assertRaises(program.ProgramError) as caught:
            readback.read_program(self.doc)
        self.assertIn("UserPad", str(caught.exception))
        self.assertIn("no straight extrusion", str(caught.exception))

    def test_a_length_typed_over_its_cell_is_refused_by_name(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 40, 30))])])
        model = self.build(prog)
        pad = self.doc.getObject("seat_0_e0_pad")
        pad.setExpression("Length", None)
        pad.Length = 25
        self.doc.recompute()
        self.assertEqual(model.bodies[0].Shape.BoundBox.ZMax, 25)
        with self.assertRaises(program.ProgramError) as caught:
            readback.read_program(self.doc)
        self.assertIn("seat_0_e0_pad", str(caught.exception))

    def test_a_deleted_pocket_drops_its_cut(self):
        prog = load_example("chair")
        model = self.build(prog)
        pocket = self.doc.getObject("back_0_e1_pocket")
        model.part_bodies["back_0"][0].removeObject(pocket)  # as the tree's Delete: the pad becomes the tip
        self.doc.removeObject(pocket.Name)
        self.doc.recompute()
        got = readback.read_program(self.doc)
        self.assertEqual([e.operation for e in got.part("back").extrusions], ["new"])
        self.assertSameGeometry(got, model)

    def test_a_split_part_reads_back(self):
        prog = slotted_top()
        model = self.build(prog)
        self.set_cell(model, "top_0", "top_0_e1_d1", 60)
        got = readback.read_program(self.doc)
        self.assertEqual(got.parts[0].extrusions[1].extent.distance, 60)
        self.assertSameGeometry(got, model)

    def test_renamed_alias_is_found_by_its_cell(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 40, 30))])])
        model = self.build(prog)
        sheet = model.sheets["seat_0"]
        address = sheet.getCellFromAlias("seat_0_e0_d1")
        sheet.setAlias(address, "seat_thickness")
        sheet.set("seat_thickness", "22")
        self.doc.recompute()
        self.assertEqual(model.bodies[0].Shape.BoundBox.ZMax, 22)
        self.assertEqual(readback.read_program(self.doc).parts[0].extrusions[0].extent.distance, 22)

    def test_no_model_and_several_models(self):
        with self.assertRaises(LookupError):
            readback.read_program(self.doc)
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 40, 30))])])
        first = self.build(prog)
        second = self.build(prog)
        self.assertNotEqual(first.sheets["seat_0"].Name, second.sheets["seat_0"].Name)
        with self.assertRaises(LookupError) as caught:
            readback.read_program(self.doc)
        self.assertIn("several", str(caught.exception))
        second.sheets["seat_0"].set("seat_0_e0_d1", "7")
        self.assertEqual(readback.read_program(self.doc, second.root.Name).parts[0].extrusions[0].extent.distance, 7)
        self.assertEqual(readback.read_program(self.doc, first.root.Name).parts[0].extrusions[0].extent.distance, 10)


if __name__ == "__main__":
    unittest.main()
