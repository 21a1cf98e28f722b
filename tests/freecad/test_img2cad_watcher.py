"""The model watcher under freecadcmd (Init.py registers it): what a user reads in the report
view after a cell edit breaks the model, instead of FreeCAD's bare "Recompute failed!"."""

import unittest

import FreeCAD as App

from freecad_img2cad import builder, watcher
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

    def test_a_failed_build_is_not_reported_twice(self):
        doc = App.newDocument("Other")
        try:
            doc.addObject("Part::Box", "Box")
            doc.recompute()
        finally:
            App.closeDocument(doc.Name)
        self.assertEqual(self.messages, [])


if __name__ == "__main__":
    unittest.main()
