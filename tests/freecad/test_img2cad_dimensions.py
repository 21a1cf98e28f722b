"""Named dimensions of Params_model drive the shapes (run under freecadcmd).

Each test builds an example, types a new value into one named cell of the model sheet, and
measures the parts' shapes: what the name sets moves by the edit, what sits on it follows, and
every contact that touched as built still touches (distToShape within CONTACT_TOL).
"""

import os
import sys

import FreeCAD as App

from freecad_img2cad import parameters, program, readback
from test_img2cad_attachments import CONTACT_TOL, ContactCase, contacts, distance
from test_img2cad_builder import BOX_TOL, REPO, load_example, part_shape, reference_part

sys.path.insert(0, os.path.join(REPO, "tests"))  # the venv tests' programs (standard library only)
from generated_forms import COLUMN, office_chair  # noqa: E402


class NamedDimensionCase(ContactCase):
    def box(self, model, name):
        return part_shape(model, name).BoundBox

    def edited(self, prog, name, change):
        """The model of `prog` after `name` grew by `change` mm, and its contacts as built."""
        model = self.build(prog)
        pairs = contacts(model)
        value = model.model_sheet.get(name)
        self.set_cell(model, None, name, value + change)
        self.assertContactsHeld(model, pairs, "%s + %g" % (name, change))
        return model

    def assertTurnedImage(self, model, first, copy, degrees, centre=(0, 0)):
        """Part `copy` is part `first` turned by `degrees` about the vertical axis at `centre` (bounding boxes)."""
        turned = part_shape(model, first).copy()
        turned.rotate(App.Vector(centre[0], centre[1], 0), App.Vector(0, 0, 1), degrees)
        self.assertSameBox(part_shape(model, copy).BoundBox, turned.BoundBox, BOX_TOL)

    def assertReadsBack(self, model):
        """The edited model reads back into a program whose parts rebuild the shapes the model shows."""
        prog = readback.model_program(model)
        for part in prog.parts:
            shape, rebuilt = part_shape(model, part.name), reference_part(part)
            self.assertSameVolume(rebuilt.Volume, shape.Volume)
            self.assertSameBox(rebuilt.BoundBox, shape.BoundBox)


class ChairDimensions(NamedDimensionCase):
    def test_seat_height_lifts_the_seat_and_back_on_longer_legs(self):
        before = self.build(load_example("chair"))
        seat, back, leg = (self.box(before, n) for n in ("seat_0", "back_0", "leg_3"))
        model = self.edited(load_example("chair"), "seat_height", 50)
        self.assertAlmostEqual(self.box(model, "seat_0").ZMax, seat.ZMax + 50, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "back_0").ZMax, back.ZMax + 50, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "back_0").ZMin, back.ZMin + 50, delta=1e-6)
        for k in range(4):
            self.assertAlmostEqual(self.box(model, "leg_%d" % k).ZLength, leg.ZLength + 50, delta=1e-6)
        self.assertReadsBack(model)

    def test_a_wider_seat_keeps_the_legs_at_its_corners(self):
        before = self.build(load_example("chair"))
        seat = self.box(before, "seat_0")
        inset = [self.box(before, "leg_%d" % k).XMin - seat.XMin for k in (0, 2)]
        model = self.edited(load_example("chair"), "seat_width", 60)
        wider = self.box(model, "seat_0")
        self.assertAlmostEqual(wider.XLength, seat.XLength + 60, delta=1e-6)
        for k, gap in zip((0, 2), inset):
            self.assertAlmostEqual(self.box(model, "leg_%d" % k).XMin - wider.XMin, gap, delta=1e-6)
        for left, right in ((0, 1), (2, 3)):
            self.assertMirrorImage(model, "leg_%d" % left, "leg_%d" % right, (1, 0, 0))
        self.assertReadsBack(model)

    def test_back_height_raises_only_the_backrest_top(self):
        before = self.build(load_example("chair"))
        back = self.box(before, "back_0")
        model = self.edited(load_example("chair"), "back_height", 40)
        self.assertAlmostEqual(self.box(model, "back_0").ZMax, back.ZMax + 40, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "back_0").ZMin, back.ZMin, delta=1e-6)


class OfficeChairDimensions(NamedDimensionCase):
    def test_spoke_length_reaches_all_five_spokes_out_with_their_casters(self):
        before = self.build(load_example("office_chair"))
        spoke, caster = self.box(before, "spoke_0"), self.box(before, "caster_0")
        # 250 mm: the casters used to float 35 mm away
        model = self.edited(load_example("office_chair"), "spoke_length", -80)
        self.assertAlmostEqual(self.box(model, "spoke_0").YMin, spoke.YMin + 80, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "caster_0").YMin, caster.YMin + 80, delta=1e-6)
        for k in range(1, 5):
            self.assertTurnedImage(model, "spoke_0", "spoke_%d" % k, 72 * k)
            self.assertTurnedImage(model, "caster_0", "caster_%d" % k, 72 * k)
        self.assertReadsBack(model)


    def test_a_generated_star_base_reaches_out_with_every_caster_on_its_spoke(self):
        model = self.edited(office_chair(), "spoke_length", -80)  # spokes and casters on planes through the column
        for k in range(5):
            gap = distance(part_shape(model, "caster_%d" % k), part_shape(model, "spoke_%d" % k))
            self.assertLessEqual(gap, CONTACT_TOL, "caster_%d is %.4g mm off its spoke" % (k, gap))
        self.assertAlmostEqual(self.box(model, "spoke_0").YMin, COLUMN[1] - 250, delta=1e-6)
        for k in range(1, 5):
            self.assertTurnedImage(model, "spoke_0", "spoke_%d" % k, 72 * k, COLUMN)
            self.assertTurnedImage(model, "caster_0", "caster_%d" % k, 72 * k, COLUMN)
        self.assertReadsBack(model)


class TableDimensions(NamedDimensionCase):
    def test_height_lifts_the_top_on_a_longer_pedestal(self):
        before = self.build(load_example("pedestal_table"))
        top = self.box(before, "top_0")
        model = self.edited(load_example("pedestal_table"), "height", 40)
        self.assertAlmostEqual(self.box(model, "top_0").ZMax, top.ZMax + 40, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "top_0").ZLength, top.ZLength, delta=1e-6)
        self.assertReadsBack(model)

    def test_a_thicker_top_keeps_the_height(self):
        before = self.build(load_example("pedestal_table"))
        top = self.box(before, "top_0")
        model = self.edited(load_example("pedestal_table"), "top_thickness", 10)
        self.assertAlmostEqual(self.box(model, "top_0").ZMax, top.ZMax, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "top_0").ZLength, top.ZLength + 10, delta=1e-6)

    def test_top_diameter_widens_the_round_top(self):
        before = self.build(load_example("pedestal_table"))
        top = self.box(before, "top_0")
        model = self.edited(load_example("pedestal_table"), "top_diameter", 100)
        self.assertAlmostEqual(self.box(model, "top_0").XLength, top.XLength + 100, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "top_0").YLength, top.YLength + 100, delta=1e-6)


class CabinetDimensions(NamedDimensionCase):
    def test_height_lifts_the_top_on_taller_sides(self):
        before = self.build(load_example("cabinet"))
        top, side = self.box(before, "top_0"), self.box(before, "side_panel_1")
        model = self.edited(load_example("cabinet"), "height", 100)
        self.assertAlmostEqual(self.box(model, "top_0").ZMax, top.ZMax + 100, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "side_panel_1").ZLength, side.ZLength + 100, delta=1e-6)
        self.assertReadsBack(model)

    def test_a_shelf_moves_between_the_sides(self):
        before = self.build(load_example("cabinet"))
        shelf = self.box(before, "shelf_0")
        model = self.edited(load_example("cabinet"), "shelf_0_height", -120)
        self.assertAlmostEqual(self.box(model, "shelf_0").ZMin, shelf.ZMin - 120, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "shelf_0").XLength, shelf.XLength, delta=1e-6)

    def test_width_widens_the_carcass_and_what_spans_it(self):
        before = self.build(load_example("cabinet"))
        top, shelf = self.box(before, "top_0"), self.box(before, "shelf_0")
        model = self.edited(load_example("cabinet"), "width", 80)
        self.assertAlmostEqual(self.box(model, "top_0").XLength, top.XLength + 80, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "shelf_0").XLength, shelf.XLength + 80, delta=1e-6)

    def test_thicker_panels_keep_the_outside_width(self):
        before = self.build(load_example("cabinet"))
        sides, shelf = [self.box(before, "side_panel_%d" % k) for k in (0, 1)], self.box(before, "shelf_0")
        model = self.edited(load_example("cabinet"), "panel_thickness", 6)
        for k, side in enumerate(sides):
            got = self.box(model, "side_panel_%d" % k)
            self.assertAlmostEqual(got.XLength, side.XLength + 6, delta=1e-6)
            self.assertAlmostEqual(max(abs(got.XMin), abs(got.XMax)), max(abs(side.XMin), abs(side.XMax)), delta=1e-6)
        self.assertAlmostEqual(self.box(model, "shelf_0").XLength, shelf.XLength - 12, delta=1e-6)
        self.assertAlmostEqual(self.box(model, "shelf_0").ZLength, shelf.ZLength + 6, delta=1e-6)
        self.assertReadsBack(model)


class FittedNumbers(NamedDimensionCase):
    def test_float_noise_leaves_the_formulas_and_moves_the_model_less_than_a_nanometre(self):
        data = program.to_dict(load_example("chair"))
        parameters.assign(data, "parts[1].extrusions[0].extent.distance", 430 + 7.7e-8)  # leg_0, as a fit leaves it
        prog = program.from_dict(data)
        model = self.build(prog)
        self.assertEqual(model.sheets["leg_0"].getContents("leg_0_e0_d1"), "=Params_model.seat_height - 30")
        parts = {p.name: p for p in prog.parts}
        for name in ("leg_0", "leg_3", "seat_0", "stretcher_0"):  # no arcs on their boxes: exact references
            self.assertSameBox(self.box(model, name), reference_part(parts[name]).BoundBox, 1e-6)
