"""Read-back: edited spreadsheets -> program, also across save and reopen (run under freecadcmd)."""

import os
import shutil
import tempfile
import unittest

import FreeCAD as App

from freecad_img2cad import builder, program, readback
from test_img2cad_builder import EXAMPLES, FreeCADCase, circle, extrusion, five_spokes, four_legs, load_example, make_program, rect

TOL = 1e-9


def numbers(value):
    """Every number of a program dict, in document order, for tolerant comparison."""
    if isinstance(value, dict):
        return [n for k in sorted(value) for n in numbers(value[k])]
    if isinstance(value, list):
        return [n for v in value for n in numbers(v)]
    return [value] if isinstance(value, float) else []


class ReadBack(FreeCADCase):
    def assertSamePrograms(self, got, expected):
        a, b = program.to_dict(got), program.to_dict(expected)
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
