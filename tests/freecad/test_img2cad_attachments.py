"""Contacts survive edits: parts stay on what carries them (run under freecadcmd).

A contact is a pair of parts whose FreeCAD shapes touch as built (Part distToShape 0). Every
edit of an exposed length cell (a plain number in a part's sheet: origins, extents, profile
coordinates, radii; not angles, which turn parts rather than move them) must keep every
contact an attachment states within CONTACT_TOL, measured on the shapes the model then shows,
unless it moves a part along an axis no attachment holds it on; the other contacts are counted,
and must hold too where the test says `strict`.
"""

import sys
import unittest

import FreeCAD as App

from freecad_img2cad import attachments, builder, program, provenance, readback
from test_img2cad_builder import EXAMPLES, FreeCADCase, load_example, part_shape

CONTACT_TOL = 0.01  # mm
EDIT = 0.05  # an edit adds this share of the cell's value (at least MIN_EDIT mm)
MIN_EDIT = 2.0
ANGLE_FIELDS = (".rotation[", ".sweep")


def shapes(model):
    return {p.name: part_shape(model, p.name) for p in model.present}


def distance(a, b):
    return a.distToShape(b)[0]


def contacts(model):
    """The pairs of parts whose shapes touch."""
    found = shapes(model)
    names = sorted(found)
    return [(a, b) for k, a in enumerate(names) for b in names[k + 1:]
            if found[a].BoundBox.intersect(_grown(found[b].BoundBox)) and distance(found[a], found[b]) <= CONTACT_TOL]


def _grown(box):
    box = App.BoundBox(box)
    box.enlarge(2 * CONTACT_TOL)
    return box


def exposed_length_cells(model, prog):
    """(part, alias) of every part cell that holds a length as a plain number, in the parts
    whose planes are aligned with the world axes (a turned part has no face a cell sets)."""
    aligned = {p.name for p in prog.parts if attachments.is_aligned(p)}
    sheets = {s.Name: (p.name, s) for p, s in ((p, p.sheet) for p in model.present)}
    out = []
    for sheet_name, alias, _, paths in provenance.bindings(model.provenance)["cells"]:
        part, sheet = sheets[sheet_name]
        if part in aligned and not any(f in path for f in ANGLE_FIELDS for path in paths) \
                and not str(sheet.getContents(alias)).startswith("="):
            out.append((part, alias))
    return out


class ContactCase(FreeCADCase):
    def assertContactsHeld(self, model, pairs, what):
        found = shapes(model)
        for a, b in pairs:
            gap = distance(found[a], found[b])
            self.assertLessEqual(gap, CONTACT_TOL, "%s: %s and %s are %.4g mm apart" % (what, a, b, gap))

    def edit(self, model, part, alias, value):
        sheet = model.model_sheet if part is None else model.sheets[part]
        sheet.set(alias, "%r" % value)
        self.doc.recompute()

    def valid(self, model):
        return not any({"Invalid", "Error"} & set(o.State)
                       for o in list(model.sheets.values()) + [model.model_sheet] + model.provenance.Generated)

    def assertEditsKeepContacts(self, name, strict=True):
        """Every exposed length edit keeps every contact an attachment states (but for free moves,
        see `free_moves`) and, when `strict`, every other contact too. Returns (edits checked, edits a part itself refused, other
        contacts lost by some edit)."""
        prog = load_example(name)
        model = self.build(prog)
        pairs = contacts(model)
        stated = attached_pairs(prog)
        self.assertTrue(stated <= set(pairs), "%s: attachments between parts that do not touch: %s"
                        % (name, sorted(stated - set(pairs))))
        free = free_moves(prog)
        checked, refused, lost = 0, [], set()
        for part, alias in exposed_length_cells(model, prog):
            sheet = model.sheets[part]
            before = sheet.get(alias)
            self.edit(model, part, alias, before + max(MIN_EDIT, EDIT * abs(before)))
            if self.valid(model):
                what = "%s: %s.%s = %g" % (name, part, alias, sheet.get(alias))
                if alias not in free:
                    self.assertContactsHeld(model, sorted(stated), what)
                lost |= {(a, b, alias) for a, b in self.broken(model, pairs)}
                checked += 1
            else:
                refused.append(alias)
            self.edit(model, part, alias, before)
        self.assertTrue(self.valid(model))
        self.assertGreater(checked, 3 * len(refused), "%s: the edits of %s break the parts" % (name, refused))
        print("%s: %d edits keep %d stated contacts; %d other contacts, lost by %d edits %s; %d edits break a part %s"
              % (name, checked, len(stated), len(pairs) - len(stated), len(lost), sorted(lost), len(refused),
                 refused), file=sys.stderr)
        if strict:
            self.assertFalse(lost, "%s: contacts lost: %s" % (name, sorted(lost)))
        return checked, refused, lost

    def broken(self, model, pairs):
        found = shapes(model)
        return [(a, b) for a, b in pairs if distance(found[a], found[b]) > CONTACT_TOL]


def free_moves(prog):
    """The origin cells that move a part along an axis no attachment holds it on: such a move
    takes the part where the user puts it, contacts or not."""
    held = {(a.part, a.axis_index) for a in builder.contacts_of(prog)}
    return {"%s_e%d_o%s" % (p.name, j, "xyz"[axis]) for p in prog.parts for j in range(len(p.extrusions))
            for axis in range(3) if (p.name, axis) not in held}


def attached_pairs(prog):
    """(part, support) in name order of every contact an attachment keeps (with its driving support)."""
    return {tuple(sorted((a.part, a.on[0].part))) for a in builder.contacts_of(prog)
            if a.on[0].part != attachments.FLOOR}


class EveryEditKeepsContacts(ContactCase):
    def test_chair(self):
        self.assertEditsKeepContacts("chair")

    def test_office_chair(self):
        self.assertEditsKeepContacts("office_chair")

    def test_pedestal_table(self):
        self.assertEditsKeepContacts("pedestal_table")

    def test_cabinet(self):
        self.assertEditsKeepContacts("cabinet", strict=False)


class ChairStory(ContactCase):
    """The issue's chair: a leg length typed over, legs moved in, and the result read back."""

    def test_a_typed_leg_length_keeps_the_seat_and_back_on_the_legs(self):
        model = self.build(load_example("chair"))
        pairs = contacts(model)
        for length in (400, 480):
            self.edit(model, "leg_0", "leg_0_e0_d1", length)
            self.assertTrue(self.valid(model))
            self.assertContactsHeld(model, pairs, "leg_0_e0_d1 = %d" % length)
            seat = part_shape(model, "seat_0").BoundBox
            self.assertAlmostEqual(seat.ZMin, length, delta=1e-6)
            self.assertAlmostEqual(part_shape(model, "back_0").BoundBox.ZMin, length, delta=1e-6)

    def test_legs_moved_in_keep_the_stretchers_between_them(self):
        model = self.build(load_example("chair"))
        pairs = contacts(model)
        self.edit(model, "leg_0", "leg_0_e0_oy", -160)  # all four legs 10 mm closer front to back
        self.edit(model, "leg_0", "leg_0_e0_ox", -170)  # and 10 mm closer side to side
        self.assertContactsHeld(model, pairs, "legs moved in")
        stretcher, leg = part_shape(model, "stretcher_0").BoundBox, part_shape(model, "leg_0").BoundBox
        self.assertAlmostEqual(stretcher.YMin, -160, delta=1e-6)  # still ends at the leg's middle
        self.assertLess(leg.YMin, stretcher.YMin)
        self.assertAlmostEqual(part_shape(model, "stretcher_2").BoundBox.XLength, 340, delta=1e-6)

    def test_legs_moved_sideways_keep_each_stretcher_on_both_its_legs(self):
        prog = load_example("chair")
        model = self.build(prog)
        pairs = contacts(model)
        spans = [a for a in builder.contacts_of(prog) if a.kind == "spans"]
        for part, alias, value in ((None, "seat_width", 380), ("leg_0", "leg_0_e0_ox", -140),
                                   ("leg_0", "leg_0_e0_oy", -160)):  # legs 30, 40 and 10 mm in
            what = "%s = %g" % (alias, value)
            self.edit(model, part, alias, value)
            self.assertTrue(self.valid(model), what)
            self.assertContactsHeld(model, pairs, what)
            for a in spans:
                self.assertWithinSupports(model, a, what)

    def assertWithinSupports(self, model, span, what):
        """The spanning part pokes out past neither support: across the span it lies within each,
        along it within the two."""
        box = part_shape(model, span.part).BoundBox
        supports = [part_shape(model, s).BoundBox for s in span.supports]
        along, across = "XY"[span.axis_index], "YX"[span.axis_index]
        for support in supports:
            self.assertGreaterEqual(getattr(box, across + "Min"), getattr(support, across + "Min") - 1e-6, what)
            self.assertLessEqual(getattr(box, across + "Max"), getattr(support, across + "Max") + 1e-6, what)
        self.assertGreaterEqual(getattr(box, along + "Min"), getattr(supports[0], along + "Min") - 1e-6, what)
        self.assertLessEqual(getattr(box, along + "Max"), getattr(supports[1], along + "Max") + 1e-6, what)

    def test_the_edited_chair_reads_back_to_a_program_that_rebuilds_the_same_shapes(self):
        model = self.build(load_example("chair"))
        self.edit(model, "leg_0", "leg_0_e0_d1", 480)
        edited = shapes(model)
        prog = readback.model_program(model)
        self.assertAlmostEqual(prog.part("seat").extrusions[0].plane.origin[2], 480, delta=1e-6)
        self.assertEqual(prog.attachments, attachments.derive(load_example("chair")))  # offsets unchanged
        other = App.newDocument("Img2CADReread")
        try:
            rebuilt = builder.build(other, prog)
            for name, shape in shapes(rebuilt).items():
                self.assertLess(abs(shape.Volume - edited[name].Volume), 1e-6 * edited[name].Volume, name)
                self.assertLess((shape.BoundBox.Center - edited[name].BoundBox.Center).Length, 1e-6, name)
        finally:
            App.closeDocument(other.Name)


    def test_deleting_a_leg_drops_the_attachments_that_need_it(self):
        model = self.build(load_example("chair"))
        self.doc.removeObject(model.part_bodies["leg_2"][0].Name)
        prog = readback.model_program(builder.find_model(self.doc), warn=lambda text: None)
        kept = {(a.kind, a.part): a.supports for a in prog.attachments}
        self.assertEqual(kept[("rests_on", "back_0")], ("leg_3",))  # leg_2 dropped out of its supports
        self.assertNotIn(("spans", "stretcher_0"), kept)  # one end gone
        self.assertNotIn(("spans", "stretcher_2"), kept)
        self.assertEqual(kept[("rests_on", "seat_0")], ("leg_0", "leg_1", "leg_3"))


class Derived(unittest.TestCase):
    def test_every_example_has_attachments_that_validate(self):
        for name in EXAMPLES:
            prog = load_example(name)
            found = attachments.derive(prog)
            self.assertTrue(found, name)
            attachments.validate(found, [p.name for p in prog.parts])


if __name__ == "__main__":
    unittest.main()
