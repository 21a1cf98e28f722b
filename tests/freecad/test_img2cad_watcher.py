"""The model watcher under freecadcmd (Init.py registers it): what a user reads in the report
view after a cell edit breaks the model, instead of FreeCAD's bare "Recompute failed!"; Sketcher
edits of named constraints and numbers typed into a rectangle's following corner cells written
back to the cells they stand for, or refused naming the cell; and one Undo taking either back."""

import json
import unittest

import FreeCAD as App

from freecad_img2cad import builder, readback, watcher
from test_img2cad_builder import FreeCADCase, load_example


class Reports(FreeCADCase):
    def setUp(self):
        FreeCADCase.setUp(self)
        self.messages = []
        self.saved = watcher.report
        watcher.report = self.messages.append
        self.assertIsNotNone(watcher.watcher, "Init.py registers the watcher")
        self.model = self.build(load_example("chair"))

    def tearDown(self):
        watcher.report = self.saved
        FreeCADCase.tearDown(self)

    def edit(self, part, alias, content):
        sheet = self.model.model_sheet if part is None else self.model.sheets[part]
        sheet.set(alias, str(content))
        self.doc.recompute()
        return self.messages.pop() if self.messages else ""

    def test_a_zero_leg_length_names_the_legs_the_pad_and_the_cell(self):
        before = builder.fused_shape(self.model).BoundBox
        message = self.edit("leg_0", "leg_0_e0_d1", 0)
        self.assertIn("last valid shape", message)
        self.assertIn("leg_0: leg_0_e0_pad failed", message)
        self.assertIn("Params_leg_0.leg_0_e0_d1 = 0 (was 430)", message)
        for k in (1, 2, 3):
            self.assertIn("leg_%d: leg_%d_e0_pad failed" % (k, k), message)  # the copies follow leg 0
        self.assertNotIn("seat_0", message)
        self.assertAlmostEqual(builder.fused_shape(self.model).BoundBox.ZMin, before.ZMin, delta=1e-9)
        self.assertEqual(self.edit("leg_0", "leg_0_e0_d1", 0), "")  # said once, not at every recompute
        self.assertEqual(self.edit("leg_0", "leg_0_e0_d1", 430), "")
        self.assertIn("leg_0_e0_d1 = -5 (was 430)", self.edit("leg_0", "leg_0_e0_d1", -5))

    def test_a_zero_scale_says_the_scale_must_be_above_zero(self):
        message = self.edit(None, "scale", 0)
        self.assertIn("Params_model.scale is 0: the scale must be above 0", message)
        self.assertEqual(self.edit(None, "scale", 1), "")
        self.assertEqual([o.Label for o in self.doc.Objects if "Invalid" in o.State], [])

    def test_a_sketch_that_cannot_solve_names_its_cell(self):
        message = self.edit("back_0", "back_0_e1_l0_c0_r", -10)
        self.assertIn("back_0: back_0_e1_sketch", message)
        self.assertIn("Params_back_0.back_0_e1_l0_c0_r = -10 (was 40)", message)

    def test_a_rectangle_turned_inside_out_says_so_and_names_the_cell(self):
        message = self.edit("stretcher_0", "stretcher_0_e0_l0_c1_x", -12)  # past its other side, at -10
        self.assertIn("stretcher_0: stretcher_0_e0_sketch failed: a rectangle's width or height would change "
                      "sign", message)
        self.assertIn("Params_stretcher_0.stretcher_0_e0_l0_c1_x = -12 (was 10)", message)

    def test_a_failed_build_is_not_reported_twice(self):
        doc = App.newDocument("Other")
        try:
            doc.addObject("Part::Box", "Box")
            doc.recompute()
        finally:
            App.closeDocument(doc.Name)
        self.assertEqual(self.messages, [])


class ChairWithReports(FreeCADCase):
    """The chair example built, with the watcher's reports collected in self.messages."""

    def setUp(self):
        FreeCADCase.setUp(self)
        self.messages = []
        self.saved = watcher.report
        watcher.report = self.messages.append
        self.model = self.build(load_example("chair"))

    def tearDown(self):
        watcher.report = self.saved
        FreeCADCase.tearDown(self)


class SketcherEdits(ChairWithReports):
    """What the datum dialog does to an expression-bound constraint: the expression cleared, a new value."""

    def edit(self, part, name, value, unit="mm", clear=True, undo_step=None):
        """Clear the constraint's expression (unless not `clear`), give it `value` (in the undo step
        `undo_step`, committed before the recompute as the datum dialog does), recompute."""
        sketch = self.doc.getObject("%s_e%s_sketch" % (part, name.split("_e", 1)[1].split("_", 1)[0]))
        if undo_step:
            self.doc.openTransaction(undo_step)
        if clear:
            sketch.setExpression(".Constraints." + name, None)
        sketch.setDatum(name, App.Units.Quantity("%r %s" % (value, unit)))
        if undo_step:
            self.doc.commitTransaction()
        self.doc.recompute()
        self.assertFeaturesValid(self.model)
        self.assertIn(".Constraints." + name, dict(sketch.ExpressionEngine), "bound again")
        return sketch

    def cell(self, part, alias):
        return self.model.sheets[part].get(alias)

    def box(self, part):
        return builder.placed_shape(self.model.part_bodies[part][0]).BoundBox

    def test_a_width_moves_the_far_corner_cell_and_the_shape_and_its_mirror_image_follow(self):
        before = self.box("stretcher_0")
        self.doc.UndoMode = 1
        sketch = self.edit("stretcher_0", "stretcher_0_e0_l0_width", 30.0, undo_step="Modify sketch constraints")
        self.assertEqual(self.doc.UndoNames[:2], [watcher.SKETCH_EDIT, "Modify sketch constraints"])
        self.assertEqual(self.messages, [])
        self.assertEqual(self.cell("stretcher_0", "stretcher_0_e0_l0_c1_x"), 20)
        self.assertEqual(self.cell("stretcher_0", "stretcher_0_e0_l0_c0_x"), 20)  # follows its corner
        self.assertEqual(self.cell("stretcher_0", "stretcher_0_e0_l0_c3_x"), -10)
        self.assertEqual(sketch.getDatum("stretcher_0_e0_l0_width").Value, 30)
        after, mirror = self.box("stretcher_0"), self.box("stretcher_1")
        self.assertAlmostEqual(after.XLength - before.XLength, 10, delta=1e-9)  # (its contact keeps it centred)
        self.assertAlmostEqual(mirror.XMin, -after.XMax, delta=1e-9)
        self.assertAlmostEqual(mirror.XMax, -after.XMin, delta=1e-9)
        stretcher = readback.read_program(self.doc).part("stretcher", 0).extrusions[0].profile.outer
        self.assertEqual([c.end for c in stretcher.curves], [(20, 140), (20, 165), (-10, 165), (-10, 140)])
        self.doc.undo()  # the write-back, as one step
        self.doc.undo()  # the user's edit
        self.doc.recompute()
        self.assertEqual(self.cell("stretcher_0", "stretcher_0_e0_l0_c1_x"), 10)
        self.assertEqual(sketch.getDatum("stretcher_0_e0_l0_width").Value, 20)

    def test_one_undo_puts_back_the_cells_the_expression_and_the_shape(self):
        before = self.box("stretcher_0")
        name = ".Constraints.stretcher_0_e0_l0_width"
        self.doc.UndoMode = 1
        sketch = self.edit("stretcher_0", "stretcher_0_e0_l0_width", 30.0, undo_step="Modify sketch constraints")
        built = dict(sketch.ExpressionEngine)[name]
        self.doc.undo()  # the write-back only: the user's step stays on the stack
        self.assertEqual(dict(sketch.ExpressionEngine).get(name), built, "still bound to its cells")
        for _ in range(2):  # and nothing is taken again
            self.doc.recompute()
            self.assertEqual(self.cell("stretcher_0", "stretcher_0_e0_l0_c1_x"), 10)
            self.assertEqual(sketch.getDatum("stretcher_0_e0_l0_width").Value, 20)
            self.assertSameBox(self.box("stretcher_0"), before, 1e-9)
            self.assertFeaturesValid(self.model)
        self.assertEqual(self.doc.UndoNames, ["Modify sketch constraints"])
        self.assertEqual(self.messages, [])

    def test_the_corner_moves_the_whole_rectangle_and_a_bound_value_counts_as_an_edit(self):
        self.edit("stretcher_0", "stretcher_0_e0_l0_c3_x", -5.0)
        self.assertEqual((self.cell("stretcher_0", "stretcher_0_e0_l0_c3_x"),
                          self.cell("stretcher_0", "stretcher_0_e0_l0_c1_x")), (-5, 15))
        self.edit("stretcher_0", "stretcher_0_e0_l0_height", 35.0, clear=False)
        self.assertEqual(self.cell("stretcher_0", "stretcher_0_e0_l0_c1_y"), 175)
        self.assertEqual(self.messages, [])

    def test_a_radius_and_a_clockwise_arc_write_their_cells(self):
        self.assertFalse(self.model.sheets["back_0"].getContents("back_0_e1_l0_c0_r").startswith("="))
        self.edit("back_0", "back_0_e1_l0_c0_r", 45.0)
        self.assertEqual(self.cell("back_0", "back_0_e1_l0_c0_r"), 45)
        self.edit("back_0", "back_0_e0_l0_c1_sweep", 25.0, "deg")  # the program's sweep is -20: clockwise
        self.assertAlmostEqual(self.cell("back_0", "back_0_e0_l0_c1_sweep"), -25, delta=1e-9)
        self.assertEqual(self.messages, [])

    def test_a_copy_refuses_naming_the_cell_it_follows_and_keeps_its_shape(self):
        before = self.box("stretcher_1")
        sketch = self.edit("stretcher_1", "stretcher_1_e0_l0_width", 50.0)
        self.assertEqual(self.messages, [
            "Img2CAD: the Sketcher edit of stretcher_1_e0_l0_width in stretcher_1_e0_sketch is undone: "
            "stretcher_1_e0_l0_c1_x follows stretcher_0 (formula =-Params_stretcher_0.stretcher_0_e0_l0_c2_x): "
            "edit Params_stretcher_0.stretcher_0_e0_l0_c3_x instead"])
        self.assertSameBox(self.box("stretcher_1"), before, 1e-9)
        self.assertEqual(sketch.getDatum("stretcher_1_e0_l0_width").Value, 20)
        self.assertEqual(self.model.sheets["stretcher_1"].getContents("stretcher_1_e0_l0_c1_x"),
                         "=-Params_stretcher_0.stretcher_0_e0_l0_c2_x")

    def test_a_named_dimension_refuses_naming_it(self):
        before = self.box("leg_0")
        self.edit("leg_0", "leg_0_e0_l0_width", 50.0)
        self.assertEqual(len(self.messages), 1)
        self.assertIn("leg_0_e0_l0_c1_x follows leg_section (formula =0.5 * Params_model.leg_section): "
                      "edit Params_model.leg_section instead", self.messages[0])
        self.assertSameBox(self.box("leg_0"), before, 1e-9)

    def test_renamed_constraints_renamed_aliases_and_old_records_do_not_break_it(self):
        sheet = self.model.sheets["stretcher_0"]
        sheet.setAlias(sheet.getCellFromAlias("stretcher_0_e0_l0_c1_x"), "stretcher_front")
        self.doc.recompute()
        self.edit("stretcher_0", "stretcher_0_e0_l0_width", 25.0)
        self.assertEqual(sheet.get("stretcher_front"), 15)
        sketch = self.doc.getObject("stretcher_0_e0_sketch")
        height = [c.Name for c in sketch.Constraints].index("stretcher_0_e0_l0_height")
        sketch.renameConstraint(height, "my_height")  # no longer one of ours
        sketch.setExpression(".Constraints.my_height", None)
        sketch.setDatum("my_height", App.Units.Quantity("40 mm"))
        self.doc.recompute()
        self.assertEqual(self.cell("stretcher_0", "stretcher_0_e0_l0_c1_y"), 165)
        record = self.model.provenance
        bindings = json.loads(record.Bindings)
        bindings["sketches"] = {"stretcher_0_e0_sketch": [["stretcher_0_e0_l0_c3_x", "Params_gone.x",
                                                            ["Params_gone.x"]]],
                                "Params_stretcher_0": [["x", "1", ["Params_stretcher_0.x"]]]}
        record.Bindings = json.dumps(bindings)  # what no build writes: a deleted sheet, a sheet for a sketch
        sketch.setExpression(".Constraints.stretcher_0_e0_l0_c3_x", None)
        sketch.setDatum("stretcher_0_e0_l0_c3_x", App.Units.Quantity("-8 mm"))
        self.doc.recompute()  # reported on the console, no exception
        del bindings["sketches"]  # a model built before sketches were named
        record.Bindings = json.dumps(bindings)
        self.doc.recompute()
        self.assertEqual(self.messages, [])


class TypedCorners(ChairWithReports):
    """A number typed into a rectangle's corner cell that follows another corner cell (no sketch reads it)."""

    def type(self, part, alias, number, undo_step=None):
        """Type `number` into a cell (in the undo step `undo_step`, as the spreadsheet view does), recompute."""
        if undo_step:
            self.doc.openTransaction(undo_step)
        self.model.sheets[part].set(alias, str(number))
        if undo_step:
            self.doc.commitTransaction()
        self.doc.recompute()
        self.assertFeaturesValid(self.model)

    def contents(self, part, alias):
        return self.model.sheets[part].getContents(alias)

    def box(self, part):
        return builder.placed_shape(self.model.part_bodies[part][0]).BoundBox

    def outline(self, part, instance):
        outer = readback.read_program(self.doc).part(part, instance).extrusions[0].profile.outer
        return [c.end for c in outer.curves]

    def test_the_number_moves_the_corner_it_follows_and_the_cell_follows_it_again(self):
        before = self.box("stretcher_0")
        self.type("stretcher_0", "stretcher_0_e0_l0_c0_x", "2 cm")  # follows c1_x, the far corner
        self.assertEqual(self.model.sheets["stretcher_0"].get("stretcher_0_e0_l0_c1_x"), 20)
        self.assertEqual(self.contents("stretcher_0", "stretcher_0_e0_l0_c0_x"), "=stretcher_0_e0_l0_c1_x")
        after, mirror = self.box("stretcher_0"), self.box("stretcher_1")
        self.assertAlmostEqual(after.XLength - before.XLength, 10, delta=1e-9)
        self.assertAlmostEqual(mirror.XMin, -after.XMax, delta=1e-9)
        self.assertEqual(self.outline("stretcher", 0), [(20, 140), (20, 165), (-10, 165), (-10, 140)])
        self.assertEqual(self.messages, [])

    def test_one_undo_takes_the_number_back_and_nothing_is_taken_again(self):
        before = self.box("stretcher_0")
        self.doc.UndoMode = 1
        self.type("stretcher_0", "stretcher_0_e0_l0_c2_y", 175, undo_step="Edit cell")  # follows c1_y, the top
        self.assertEqual(self.doc.UndoNames, [watcher.CORNER_EDIT, "Edit cell"])
        self.doc.undo()
        for _ in range(2):
            self.doc.recompute()
            self.assertEqual(self.model.sheets["stretcher_0"].get("stretcher_0_e0_l0_c1_y"), 165)
            self.assertEqual(self.contents("stretcher_0", "stretcher_0_e0_l0_c2_y"), "=stretcher_0_e0_l0_c1_y")
            self.assertSameBox(self.box("stretcher_0"), before, 1e-9)
        self.assertEqual(self.doc.UndoNames, ["Edit cell"])

    def test_a_corner_that_is_a_formula_refuses_naming_the_cell_to_edit(self):
        before = self.box("leg_0")
        self.type("leg_0", "leg_0_e0_l0_c0_x", 50)
        self.assertEqual(self.messages, [
            "Img2CAD: what was typed into Params_leg_0.leg_0_e0_l0_c0_x is undone: that cell stands for its "
            "rectangle's corner leg_0_e0_l0_c1_x, and leg_0_e0_l0_c1_x follows leg_section (formula "
            "=0.5 * Params_model.leg_section): edit Params_model.leg_section instead"])
        self.assertEqual(self.contents("leg_0", "leg_0_e0_l0_c0_x"), "=leg_0_e0_l0_c1_x")
        self.assertSameBox(self.box("leg_0"), before, 1e-9)
        self.outline("leg", 0)  # reads back
        self.type("stretcher_0", "stretcher_0_e0_l0_c0_x", "wide")
        self.assertIn("stretcher_0_e0_l0_c1_x, and wide is no number", self.messages[-1])
        self.assertEqual(self.contents("stretcher_0", "stretcher_0_e0_l0_c0_x"), "=stretcher_0_e0_l0_c1_x")

    def test_in_a_copy_the_number_unlinks_the_corner_it_follows(self):
        master, before = self.box("stretcher_0"), self.box("stretcher_1")
        self.type("stretcher_1", "stretcher_1_e0_l0_c0_x", 15)  # follows c1_x, a formula of stretcher_0's cells
        self.assertEqual(self.contents("stretcher_1", "stretcher_1_e0_l0_c1_x"), "15")
        self.assertEqual(self.contents("stretcher_1", "stretcher_1_e0_l0_c0_x"), "=stretcher_1_e0_l0_c1_x")
        self.assertSameBox(self.box("stretcher_0"), master, 1e-9)
        self.assertAlmostEqual(self.box("stretcher_1").XLength - before.XLength, 5, delta=1e-9)
        self.assertEqual(self.outline("stretcher", 1)[:2], [(15, 140), (15, 165)])
        self.assertEqual(self.messages, [])


if __name__ == "__main__":
    unittest.main()
