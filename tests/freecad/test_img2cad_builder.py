"""The FreeCAD builder: program -> spreadsheet-driven PartDesign tree (run under freecadcmd).

Geometry is checked against a reference solid made here from the program alone
(program.py's frames, arcs sampled as polylines, plain Part booleans), so the
builder's placement expressions, arc directions, Pad/Pocket directions and body
grouping are all tested against an independent construction.
"""

import math
import os
import unittest

import FreeCAD as App
import Part

from freecad_img2cad import builder, palette, parameters, planar, program

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXAMPLES = ("chair", "office_chair", "pedestal_table", "cabinet")
SAGITTA = 1e-3  # mm: largest gap between a reference arc and its polyline
VOLUME_RTOL = 1e-4
BOX_TOL = 0.05  # mm


# ----------------------------------------------------------------------------- small programs


def rect(x0, y0, x1, y1):
    return {"start": [x0, y0], "curves": [{"type": "line", "end": p} for p in ([x1, y0], [x1, y1], [x0, y1], [x0, y0])]}


def circle(cx, cy, r):
    return {"curves": [{"type": "circle", "center": [cx, cy], "radius": r}]}


def extrusion(outer, origin=(0, 0, 0), rotation=(0, 0, 0), extent=("one_sided", 10.0), operation="new", holes=()):
    ext = {"type": extent[0], "distance": extent[1]}
    if extent[0] == "two_sided":
        ext["distance2"] = extent[2]
    return {"plane": {"origin": list(origin), "rotation": list(rotation)},
            "profile": {"outer": outer, "holes": list(holes)}, "extent": ext, "operation": operation}


def make_program(parts, category="chair", symmetry=None):
    """parts: [(label, instance, [extrusion dicts])]."""
    return program.from_dict({
        "format": program.FORMAT, "version": program.VERSION, "category": category,
        "symmetry": symmetry or {"type": "none"},
        "parts": [{"label": label, "instance": k, "extrusions": exts} for label, k, exts in parts]})


def four_legs():
    """A seat with a round hole (a pocket) on four legs mirrored about x=0 and y=0 (legs 1..3 link to leg 0)."""
    legs = [("leg", k, [extrusion(rect(-15, -15, 15, 15), origin=(sx * 150, sy * 120, 0), extent=("one_sided", 400.0))])
            for k, (sx, sy) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1)))]
    seat = ("seat", 0, [extrusion(rect(-200, -160, 200, 160), origin=(0, 0, 400), extent=("one_sided", 30.0)),
                        extrusion(circle(0, 40, 25), origin=(0, 0, 400), extent=("one_sided", 30.0), operation="cut")])
    return make_program([seat] + legs, symmetry={"type": "reflection", "origin": [0, 0, 0], "normal": [1, 0, 0]})


def five_spokes():
    """Five bars turned 72 degrees apart about z around a column."""
    spokes = [("spoke", k, [extrusion(rect(0, -20, 300, 20), origin=(0, 0, 50), rotation=(72 * k - 90, 0, 0),
                                      extent=("one_sided", 30.0))]) for k in range(5)]
    column = ("swivel_column", 0, [extrusion(circle(0, 0, 40), extent=("one_sided", 400.0))])
    return make_program([column] + spokes)


def l_profile(x0, y0):
    """An L outline with its corner at (x0, y0): no mirror symmetry of its own."""
    return {"start": [x0, y0], "curves": [{"type": "line", "end": p} for p in (
        [x0 + 60, y0], [x0 + 60, y0 + 20], [x0 + 20, y0 + 20], [x0 + 20, y0 + 80], [x0, y0 + 80], [x0, y0])]}


def mirrored_arms():
    """Two arms mirrored about x = 0, as stage 2 writes them: the right one's outline is the
    left one's mirrored (vertices in reverse order, starting elsewhere), sketched on the same plane."""
    left = extrusion(l_profile(-260, 0), origin=(0, 0, 400), extent=("one_sided", 25.0))
    right = {"start": [260, 0], "curves": [{"type": "line", "end": p} for p in (
        [260, 80], [240, 80], [240, 20], [200, 20], [200, 0], [260, 0])]}
    return make_program([("arm", 0, [left]), ("arm", 1, [extrusion(right, origin=(0, 0, 400),
                                                                  extent=("one_sided", 25.0))])],
                        symmetry={"type": "reflection", "origin": [0, 0, 0], "normal": [1, 0, 0]})


def slotted_top():
    """A table top that a slot cuts into two pieces (valid, but no PartDesign Body can hold it in 0.20)."""
    top = ("top", 0, [extrusion(rect(-500, -300, 500, 300), origin=(0, 0, 700), extent=("one_sided", 25.0)),
                      extrusion(rect(-15, -400, 15, 400), origin=(0, 0, 690), extent=("one_sided", 50.0),
                                operation="cut")])
    return make_program([top], category="table")


def load_example(name):
    path = os.path.join(REPO, "examples", name + program.SUFFIX)
    if not os.path.exists(path):
        raise unittest.SkipTest("example %s is not written yet" % path)
    return program.load(path)


# ----------------------------------------------------------------------------- reference geometry


def loop_points(loop):
    """The loop as a polygon, arcs sampled finely enough that the chords stay within SAGITTA."""
    points = []
    for start, curve in loop.segments():
        points.append(start)
        if isinstance(curve, program.Arc):
            radius = planar.arc_radius(start, curve.end, curve.sweep)
            n = max(2, math.ceil(math.radians(abs(curve.sweep)) / math.sqrt(8 * SAGITTA / radius)))
            points += [planar.arc_point(start, curve.end, curve.sweep, k / n) for k in range(1, n)]
    return points


def reference_prism(ext):
    """The extrusion's solid from program.py geometry alone (frames matrices, sampled arcs)."""
    low, high = ext.extent.span()
    n = App.Vector(*ext.plane.normal)
    wires = []
    for loop in ext.profile.loops:
        if loop.is_circle:
            c = loop.curves[0]
            wires.append(Part.Wire(Part.makeCircle(c.radius, App.Vector(*ext.plane.to_world(c.center)) + n * low, n)))
            continue
        points = [App.Vector(*ext.plane.to_world(uv)) + n * low for uv in loop_points(loop)]
        wires.append(Part.makePolygon(points + points[:1]))
    face = Part.Face(wires[0])
    for hole in wires[1:]:
        face = face.cut(Part.Face(hole))
    return face.extrude(n * (high - low))


def reference_part(part):
    """Kernel semantics: the part's extrusions in order, joins fused, cuts subtracted."""
    shape = None
    for ext in part.extrusions:
        prism = reference_prism(ext)
        if shape is None:
            shape = prism
        elif ext.operation == "cut":
            shape = shape.cut(prism)
        else:
            shape = builder.union(shape, prism)
    return shape


def reference_object(prog):
    shape = None
    for part in prog.parts:
        solid = reference_part(part)
        shape = solid if shape is None else builder.union(shape, solid)
    return shape


def numbers(value):
    """Every number of a program dict, in document order."""
    if isinstance(value, dict):
        return [n for k in sorted(value) for n in numbers(value[k])]
    if isinstance(value, list):
        return [n for v in value for n in numbers(v)]
    return [value] if isinstance(value, float) else []


def part_shape(model, name):
    shapes = [builder.placed_shape(b) for b in model.part_bodies[name]]
    shape = shapes[0]
    for other in shapes[1:]:
        shape = builder.union(shape, other)
    return shape


class FreeCADCase(unittest.TestCase):
    """A fresh document per test, closed afterwards."""

    def setUp(self):
        self.doc = App.newDocument("Img2CADTest")

    def tearDown(self):
        App.closeDocument(self.doc.Name)

    def build(self, prog):
        return builder.build(self.doc, prog)

    def set_cell(self, model, part, alias, content):
        """Edit one cell as a user would, recompute, and check nothing failed."""
        sheet = model.model_sheet if part is None else model.sheets[part]
        sheet.set(alias, str(content))
        self.doc.recompute()
        self.assertFeaturesValid(model)

    def assertFeaturesValid(self, model):
        for obj in list(model.sheets.values()) + [model.model_sheet] + model.provenance.Generated:
            self.assertFalse({"Invalid", "Error", "Touched"} & set(obj.State), "%s: %s" % (obj.Label, obj.State))

    def assertBox(self, box, expected, tol=BOX_TOL):
        got = (box.XMin, box.YMin, box.ZMin, box.XMax, box.YMax, box.ZMax)
        for g, e in zip(got, expected):
            self.assertAlmostEqual(g, e, delta=tol, msg="bound box %s, expected %s" % (got, expected))

    def assertSameBox(self, got, expected, tol=BOX_TOL):
        self.assertBox(got, (expected.XMin, expected.YMin, expected.ZMin, expected.XMax, expected.YMax, expected.ZMax),
                       tol)

    def assertMirrorImage(self, model, first, copy, normal):
        """Part `copy` is part `first` mirrored about the plane through 0 with `normal`."""
        mirrored = part_shape(model, first).mirror(App.Vector(0, 0, 0), App.Vector(*normal))
        got = part_shape(model, copy)
        self.assertSameVolume(got.Volume, mirrored.Volume)
        self.assertSameBox(got.BoundBox, mirrored.BoundBox)
        self.assertLess(got.cut(mirrored).Volume, VOLUME_RTOL * got.Volume, "%s is not %s mirrored" % (copy, first))

    def assertSameVolume(self, got, expected, rtol=VOLUME_RTOL):
        self.assertLess(abs(got - expected), rtol * expected, "volume %.6g, expected %.6g" % (got, expected))

    def assertBuiltValid(self, model, prog):
        """Every generated feature recomputed cleanly and sketches are fully constrained."""
        self.assertFeaturesValid(model)
        generated = model.provenance.Generated
        sketches = [o for o in generated if o.TypeId == "Sketcher::SketchObject"]
        for sk in sketches:
            self.assertTrue(sk.FullyConstrained, sk.Label)
        pads = [o for o in generated if o.TypeId == "PartDesign::Pad"]
        pockets = [o for o in generated if o.TypeId == "PartDesign::Pocket"]
        exts = [e for p in prog.parts for e in p.extrusions]
        self.assertEqual(len(pads), sum(e.operation != "cut" for e in exts))
        self.assertGreaterEqual(len(pockets), sum(e.operation == "cut" for e in exts))
        self.assertEqual(len(sketches), len(pads) + len(pockets))
        for body in model.bodies:
            self.assertTrue(body.Shape.isValid())
            self.assertEqual(len(body.Shape.Solids), 1, body.Label)

    def assertIntentDimensions(self, model, prog):
        """Every sketch solves with no redundant or conflicting constraint and no freedom left (0.20 has no
        DoF getter: solve() is 0, -2 redundant, -3 conflicting, -4 over-constrained); every constraint
        bound to a cell is named, uniquely; rectangles have a width and height, circles a Radius."""
        plan = {p.part: p for p in parameters.plan(prog, contacts=builder.contacts_of(prog)).parts}
        for part in prog.parts:
            for j, ext in enumerate(part.extrusions):
                sketch = self.doc.getObject("%s_e%d_sketch" % (part.name, j))
                self.assertEqual(sketch.solve(), 0, sketch.Label)
                self.assertTrue(sketch.FullyConstrained, sketch.Label)
                named = {c.Name: c for c in sketch.Constraints if c.Name}
                self.assertEqual(len(named), len([c for c in sketch.Constraints if c.Name]), sketch.Label)
                bound = dict(sketch.ExpressionEngine)
                self.assertEqual({path for path in bound if path.startswith(".Constraints.")},
                                 {".Constraints." + n for n in named}, sketch.Label)
                for loop, cells in zip(ext.profile.loops, plan[part.name].extrusions[j].loops):
                    self.assertLoopDimensions(sketch, named, loop, cells)

    def assertLoopDimensions(self, sketch, named, loop, cells):
        stem = parameters.loop_stem(cells)
        if loop.is_circle:
            self.assertEqual(named[cells[0].aliases["r"]].Type, "Radius")
            self.assertAlmostEqual(named[cells[0].aliases["r"]].Value, loop.curves[0].radius, delta=1e-9)
            return
        rectangle = parameters.is_rectangle(loop)
        self.assertEqual(stem + "_width" in named, rectangle, stem)
        if not rectangle:
            self.assertTrue(all(c.aliases["x"] in named and c.aliases["y"] in named for c in cells), stem)
            return
        corner, opposite = (loop.curves[k].end for k in parameters.RECTANGLE_CORNERS)
        for axis, kind, name in ((0, "DistanceX", "width"), (1, "DistanceY", "height")):
            constraint = named["%s_%s" % (stem, name)]
            self.assertEqual(constraint.Type, kind)
            self.assertAlmostEqual(constraint.Value, opposite[axis] - corner[axis], delta=1e-9)
            self.assertAlmostEqual(named[cells[parameters.RECTANGLE_CORNERS[0]].aliases["xy"[axis]]].Value,
                                   corner[axis], delta=1e-9)
        first = named[cells[parameters.RECTANGLE_CORNERS[0]].aliases["x"]].Second - parameters.RECTANGLE_CORNERS[0]
        upright = {c.First for c in sketch.Constraints if c.Type in ("Horizontal", "Vertical")}
        self.assertTrue(set(range(first, first + 4)) <= upright, stem)
        self.assertNotIn(cells[0].aliases["x"], named)  # that corner follows the two others

    def assertMatchesProgram(self, model, prog):
        """Each part's bodies have the reference part's volume and bounding box."""
        for part in prog.parts:
            got, ref = part_shape(model, part.name), reference_part(part)
            self.assertSameVolume(got.Volume, ref.Volume)
            b = ref.BoundBox
            self.assertBox(got.BoundBox, (b.XMin, b.YMin, b.ZMin, b.XMax, b.YMax, b.ZMax))


# ----------------------------------------------------------------------------- tests


class TreeAndSheets(FreeCADCase):
    def test_plate_with_hole_is_a_pad_with_cells(self):
        prog = make_program([("seat", 0, [extrusion(rect(-50, -30, 50, 30), holes=[circle(10, 5, 10)])])])
        model = self.build(prog)
        self.assertBuiltValid(model, prog)
        self.assertEqual(model.root.Label, "Img2CAD_chair")
        self.assertEqual([c.Label for c in model.part_containers], ["seat_0"])
        self.assertEqual([b.Label for b in model.bodies], ["seat_0_body"])
        self.assertIsNotNone(self.doc.getObject("seat_0_e0_pad"))
        self.assertSameVolume(builder.fused_shape(model).Volume, (100 * 60 - math.pi * 100) * 10, 1e-9)
        sheet = model.sheets["seat_0"]
        self.assertEqual(sheet.get("seat_0_e0_d1"), 10)
        self.assertEqual(sheet.get("seat_0_e0_l1_c0_r"), 10)
        self.assertEqual(sheet.getCellFromAlias("seat_0_e0_ox"), "B2")
        self.assertTrue(sheet.get("A2").startswith("e0 plane origin x"))
        self.assertEqual(model.model_sheet.get("scale"), 1)

    def test_hole_radius_cell_changes_volume(self):
        prog = make_program([("seat", 0, [extrusion(rect(-50, -30, 50, 30), holes=[circle(10, 5, 10)])])])
        model = self.build(prog)
        before = builder.fused_shape(model).Volume
        self.set_cell(model, "seat_0", "seat_0_e0_l1_c0_r", 15)
        self.assertSameVolume(before - builder.fused_shape(model).Volume, math.pi * (15 ** 2 - 10 ** 2) * 10, 1e-9)

    def test_arcs_both_ways_on_a_tilted_plane(self):
        # A bar with a convex semicircular end (CCW arc) and a concave notch (CW arc).
        outer = {"start": [0, 0], "curves": [
            {"type": "line", "end": [100, 0]},
            {"type": "arc", "end": [100, 40], "sweep": 180.0},
            {"type": "line", "end": [60, 40]},
            {"type": "arc", "end": [40, 40], "sweep": -180.0},
            {"type": "line", "end": [0, 40]},
            {"type": "line", "end": [0, 0]}]}
        prog = make_program([("back", 0, [extrusion(outer, origin=(10, -20, 300), rotation=(30, 45, 60))])])
        model = self.build(prog)
        self.assertBuiltValid(model, prog)
        area = 100 * 40 + math.pi * 20 ** 2 / 2 - math.pi * 10 ** 2 / 2
        self.assertSameVolume(builder.fused_shape(model).Volume, area * 10, 1e-9)
        self.assertMatchesProgram(model, prog)

    def test_extent_types_of_pads(self):
        square = rect(0, 0, 10, 10)
        for extent, (low, high) in ((("one_sided", 6.0), (0, 6)), (("symmetric", 3.0), (-3, 3)),
                                    (("two_sided", 6.0, 2.0), (-2, 6))):
            with self.subTest(extent=extent[0]):
                prog = make_program([("seat", 0, [extrusion(square, origin=(0, 0, 100), extent=extent)])])
                model = self.build(prog)
                self.assertBox(model.bodies[0].Shape.BoundBox, (0, 0, 100 + low, 10, 10, 100 + high))
                # the same extent on a plane facing -x (yaw 0, pitch -90): the span runs along -x
                prog = make_program([("seat", 1, [extrusion(square, origin=(0, 0, 100), rotation=(0, -90, 0),
                                                            extent=extent)])])
                self.assertMatchesProgram(self.build(prog), prog)

    def test_extent_types_of_pockets_cut_along_the_normal(self):
        # A 40 mm cube; a round pocket sketched on its bottom face (normal +z). The program
        # spans [0, d] / [-d, d] / [-d2, d] along the normal, so the depth inside the cube is d.
        for extent in (("one_sided", 3.0), ("symmetric", 3.0), ("two_sided", 3.0, 5.0)):
            with self.subTest(extent=extent[0]):
                prog = make_program([("seat", 0, [
                    extrusion(rect(0, 0, 40, 40), extent=("one_sided", 40.0)),
                    extrusion(circle(20, 20, 10), extent=extent, operation="cut")])])
                model = self.build(prog)
                self.assertBuiltValid(model, prog)
                self.assertEqual(len([o for o in model.provenance.Generated if o.TypeId == "PartDesign::Pocket"]), 1)
                self.assertSameVolume(builder.fused_shape(model).Volume, 40 ** 3 - math.pi * 100 * 3, 1e-9)

    def test_disjoint_joins_become_bodies_and_a_cut_reaches_both(self):
        prog = make_program([("seat", 0, [
            extrusion(rect(0, 0, 50, 50)),
            extrusion(rect(100, 0, 150, 50), operation="join"),  # does not touch the first: a second body
            extrusion(rect(50, 0, 100, 50), operation="join"),  # touches both; goes into the first body
            extrusion(rect(20, 20, 130, 30), operation="cut", extent=("symmetric", 20.0))])])
        model = self.build(prog)
        self.assertBuiltValid(model, prog)
        self.assertEqual([b.Label for b in model.part_bodies["seat_0"]], ["seat_0_body", "seat_0_body_1"])
        self.assertIsNotNone(self.doc.getObject("seat_0_e3_pocket"))
        self.assertIsNotNone(self.doc.getObject("seat_0_e3_b1_pocket"))
        self.assertSameVolume(builder.fused_shape(model).Volume, (150 * 50 - 110 * 10) * 10, 1e-9)
        # both pockets follow the cut's cells: the slot's far side moves from y=30 to y=40
        self.set_cell(model, "seat_0", "seat_0_e3_l0_c1_y", 40)
        self.set_cell(model, "seat_0", "seat_0_e3_l0_c2_y", 40)
        self.assertSameVolume(builder.fused_shape(model).Volume, (150 * 50 - 110 * 20) * 10, 1e-9)

    def test_a_cut_that_misses_is_kept_and_can_be_moved_onto_the_part(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 40, 30)), extrusion(circle(200, 15, 5), operation="cut")])])
        model = self.build(prog)
        self.assertBuiltValid(model, prog)
        self.assertSameVolume(builder.fused_shape(model).Volume, 40 * 30 * 10, 1e-9)
        self.set_cell(model, "seat_0", "seat_0_e1_l0_c0_cx", 20)
        self.assertSameVolume(builder.fused_shape(model).Volume, (40 * 30 - math.pi * 25) * 10, 1e-9)

    def test_bodies_are_coloured_by_label(self):
        model = self.build(four_legs())
        colours = {tuple(round(c, 4) for c in body.ViewObject.ShapeColor[:3]) if App.GuiUp else None for body in model.bodies}
        self.assertEqual(len(colours), 1)  # four legs, one label, one colour (None headless)
        for cat in program.CATEGORIES:
            self.assertEqual(len({palette.label_colour(label) for label in program.VOCABULARY[cat]}),
                             len(program.VOCABULARY[cat]))


class Links(FreeCADCase):
    def test_leg_length_moves_every_linked_leg_and_a_typed_number_breaks_the_link(self):
        prog = four_legs()
        model = self.build(prog)
        self.assertBuiltValid(model, prog)
        self.assertEqual(model.sheets["leg_3"].getContents("leg_3_e0_ox"), "=-Params_leg_0.leg_0_e0_ox")
        self.set_cell(model, "leg_0", "leg_0_e0_d1", 420)
        for k in range(4):
            self.assertAlmostEqual(model.part_bodies["leg_%d" % k][0].Shape.BoundBox.ZMax, 420, delta=1e-6)
        self.set_cell(model, "leg_0", "leg_0_e0_ox", -170)  # legs spread out, still mirrored
        xs = sorted(round(model.part_bodies["leg_%d" % k][0].Shape.BoundBox.Center.x, 6) for k in range(4))
        self.assertEqual(xs, [-170, -170, 170, 170])
        self.set_cell(model, "leg_2", "leg_2_e0_d1", 300)  # a number typed into a copy: its own value now
        self.set_cell(model, "leg_0", "leg_0_e0_d1", 410)
        heights = [model.part_bodies["leg_%d" % k][0].Shape.BoundBox.ZMax for k in range(4)]
        self.assertEqual([round(h, 6) for h in heights], [410, 410, 300, 410])
        self.assertBuiltValid(model, prog)

    def test_turned_copies_follow_the_first_spoke(self):
        prog = five_spokes()
        model = self.build(prog)
        self.assertMatchesProgram(model, prog)
        self.set_cell(model, "spoke_0", "spoke_0_e0_l0_c0_x", 350)  # lengthen spoke 0's profile
        self.set_cell(model, "spoke_0", "spoke_0_e0_l0_c1_x", 350)
        self.set_cell(model, "spoke_0", "spoke_0_e0_yaw", -80)  # and turn it by 10 degrees
        data = program.to_dict(prog)
        for k in range(5):
            curves = "parts[%d].extrusions[0].profile.outer.curves" % (k + 1)
            parameters.assign(data, curves + "[0].end[0]", 350)
            parameters.assign(data, curves + "[1].end[0]", 350)
            parameters.assign(data, "parts[%d].extrusions[0].plane.rotation[0]" % (k + 1), 72 * k - 80)
        self.assertMatchesProgram(model, program.from_dict(data))

    def test_a_mirrored_copy_mirrors_edits_of_the_first_profile(self):
        prog = mirrored_arms()
        model = self.build(prog)
        self.assertMatchesProgram(model, prog)
        self.assertMirrorImage(model, "arm_0", "arm_1", (1, 0, 0))
        self.set_cell(model, "arm_0", "arm_0_e0_l0_c0_x", -180)  # the foot of the L grows inwards
        self.set_cell(model, "arm_0", "arm_0_e0_l0_c1_x", -180)
        self.set_cell(model, "arm_0", "arm_0_e0_ox", -10)  # and the arm moves 10 mm left
        self.assertBox(part_shape(model, "arm_0").BoundBox, (-270, 0, 400, -190, 80, 425))
        self.assertBox(part_shape(model, "arm_1").BoundBox, (190, 0, 400, 270, 80, 425))
        self.assertMirrorImage(model, "arm_0", "arm_1", (1, 0, 0))

    def test_chair_legs_mirror_a_wider_first_leg(self):
        prog = load_example("chair")
        model = self.build(prog)
        self.set_cell(model, "leg_0", "leg_0_e0_l0_c0_x", 40)  # leg 0's right side moves 22.5 mm right
        self.set_cell(model, "leg_0", "leg_0_e0_l0_c1_x", 40)
        box = {k: part_shape(model, "leg_%d" % k).BoundBox for k in range(4)}
        self.assertEqual((round(box[0].XMin, 6), round(box[0].XMax, 6)), (-197.5, -140))
        self.assertEqual((round(box[1].XMin, 6), round(box[1].XMax, 6)), (140, 197.5))  # mirrored about x = 0
        self.assertEqual((round(box[2].XMin, 6), round(box[2].XMax, 6)), (-197.5, -140))  # mirrored about y = 0
        self.assertEqual((round(box[3].XMin, 6), round(box[3].XMax, 6)), (140, 197.5))
        self.assertMirrorImage(model, "leg_0", "leg_1", (1, 0, 0))
        self.assertMirrorImage(model, "leg_0", "leg_2", (0, 1, 0))

    def test_office_chair_arms_stay_mirrored_when_the_first_turns(self):
        prog = load_example("office_chair")
        model = self.build(prog)
        self.assertMirrorImage(model, "arm_0", "arm_1", (1, 0, 0))
        yaw = prog.part("arm", 0).extrusions[0].plane.rotation[0]
        self.set_cell(model, "arm_0", "arm_0_e0_yaw", yaw + 10)
        self.set_cell(model, "arm_0", "arm_0_e0_d1", 20)
        self.assertMirrorImage(model, "arm_0", "arm_1", (1, 0, 0))

    def test_parts_of_one_label_are_linked_only_when_one_is_the_others_image(self):
        prog = load_example("chair")
        model = self.build(prog)
        before = {k: part_shape(model, "stretcher_%d" % k).BoundBox for k in range(3)}
        self.set_cell(model, "stretcher_0", "stretcher_0_e0_oy", 30)
        after = {k: part_shape(model, "stretcher_%d" % k).BoundBox for k in range(3)}
        self.assertAlmostEqual(after[0].YMin - before[0].YMin, 30, delta=1e-6)
        self.assertAlmostEqual(after[1].YMin - before[1].YMin, 30, delta=1e-6)  # its mirror image follows
        self.assertSameBox(after[2], before[2])  # the rear stretcher is no image of it: it stays
        self.assertNotIn("Params_stretcher", model.sheets["stretcher_2"].getContents("stretcher_2_e0_oy"))

    def test_a_zero_or_negative_scale_is_refused_and_undone_by_setting_it_back(self):
        prog = load_example("chair")
        model = self.build(prog)
        before = builder.fused_shape(model).BoundBox
        for bad in ("0", "-1"):
            with self.subTest(scale=bad):
                model.model_sheet.set("scale", bad)
                self.doc.recompute()
                self.assertIn("Invalid", model.model_sheet.State)
                self.assertSameBox(builder.fused_shape(model).BoundBox, before)  # the model keeps its shape
                self.set_cell(model, None, "scale", 1)
                self.assertSameBox(builder.fused_shape(model).BoundBox, before)
        self.assertMatchesProgram(model, prog)

    def test_scale_cell_scales_the_whole_model(self):
        prog = four_legs()
        model = self.build(prog)
        self.assertBuiltValid(model, prog)
        before = builder.fused_shape(model)
        self.set_cell(model, None, "scale", 2)
        after = builder.fused_shape(model)
        b = before.BoundBox
        self.assertBox(after.BoundBox, tuple(2 * v for v in (b.XMin, b.YMin, b.ZMin, b.XMax, b.YMax, b.ZMax)))
        self.assertSameVolume(after.Volume, 8 * before.Volume, 1e-9)


class IntentDimensions(FreeCADCase):
    def test_rectangles_any_way_round_holes_and_circles(self):
        upright = {"start": [40, 0],
                   "curves": [{"type": "line", "end": p} for p in ([40, 30], [0, 30], [0, 0], [40, 0])]}
        prog = make_program([("seat", 0, [extrusion(upright, holes=[rect(5, 5, 15, 25), circle(28, 15, 5)])]),
                             ("leg", 0, [extrusion(rect(-15, -15, 15, 15), origin=(0, 0, -400),
                                                   extent=("one_sided", 400.0))])])
        model = self.build(prog)
        self.assertBuiltValid(model, prog)
        self.assertIntentDimensions(model, prog)
        self.assertMatchesProgram(model, prog)
        named = {c.Name: c for c in self.doc.getObject("seat_0_e0_sketch").Constraints if c.Name}
        self.assertEqual(named["seat_0_e0_l0_width"].Value, -40)  # from the start corner (40, 0) to (0, 30)
        self.assertEqual(named["seat_0_e0_l1_height"].Value, 20)

    def test_a_rectangle_corner_cell_moves_both_its_edges_and_the_others_show_they_follow(self):
        prog = make_program([("seat", 0, [extrusion(rect(-50, -30, 50, 30))])])
        model = self.build(prog)
        sheet = model.sheets["seat_0"]
        self.assertEqual(sheet.getContents("seat_0_e0_l0_c0_x"), "=seat_0_e0_l0_c1_x")
        self.assertEqual(sheet.getContents("C%s" % sheet.getCellFromAlias("seat_0_e0_l0_c0_x")[1:]),
                         parameters.RECTANGLE_NOTE)
        self.set_cell(model, "seat_0", "seat_0_e0_l0_c1_x", 60)
        self.set_cell(model, "seat_0", "seat_0_e0_l0_c3_y", -40)
        self.assertBox(model.bodies[0].Shape.BoundBox, (-50, -40, 0, 60, 30, 10))
        self.assertEqual(sheet.get("seat_0_e0_l0_c0_x"), 60)


def cut_away():
    """A valid program no builder can make a solid of: its only cut removes the whole seat."""
    return make_program([("seat", 0, [
        extrusion(rect(0, 0, 100, 20)),
        extrusion(rect(-10, -10, 110, 30), operation="cut", extent=("symmetric", 50.0))])])


class SplitParts(FreeCADCase):
    def test_a_top_split_by_its_slot_is_built_with_part_features(self):
        prog = slotted_top()
        model = self.build(prog)
        self.assertFeaturesValid(model)
        (result,) = model.part_bodies["top_0"]
        self.assertEqual(result.TypeId, "Part::Cut")
        self.assertEqual(len(result.Shape.Solids), 2)
        self.assertIn("cannot hold", model.part_containers[0].Label2)
        self.assertMatchesProgram(model, prog)
        self.set_cell(model, "top_0", "top_0_e1_l0_c0_x", 40)  # the slot widens on one side
        self.set_cell(model, "top_0", "top_0_e1_l0_c1_x", 40)
        self.assertSameVolume(result.Shape.Volume, (1000 * 600 - 55 * 600) * 25)
        self.set_cell(model, None, "scale", 2)
        self.assertBox(result.Shape.BoundBox, (-1000, -600, 1400, 1000, 600, 1450))

    def test_step_export_of_a_split_part_holds_both_pieces(self):
        import tempfile

        model = self.build(slotted_top())
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "top.step")
            builder.export_step(model, path)
            self.assertEqual(len(Part.read(path).Solids), 2)


class Failures(FreeCADCase):
    def test_a_cut_that_removes_the_whole_part_names_part_and_extrusion(self):
        with self.assertRaises(builder.BuildError) as caught:
            self.build(cut_away())
        self.assertTrue(str(caught.exception).startswith("parts[0] (seat_0).extrusions[1]: the cut removes"),
                        str(caught.exception))
        self.assertEqual(self.doc.Objects, [], "a failed build must leave nothing behind")

    def test_inside_a_transaction_the_abort_removes_a_failed_build(self):
        # a failure after objects exist: the sketch's pad length is zero once scaled
        prog = four_legs()
        self.doc.UndoMode = 1
        self.doc.openTransaction("Img2CAD test")
        original = builder._fill_sheet

        def zero_scale(sheet, title, cells):
            original(sheet, title, cells)
            if title == "model":
                sheet.set(parameters.SCALE_ALIAS, "0")

        builder._fill_sheet = zero_scale
        try:
            with self.assertRaises(builder.BuildError):
                self.build(prog)
        finally:
            builder._fill_sheet = original
        self.assertNotEqual(self.doc.Objects, [])  # left for the caller's abort
        self.doc.abortTransaction()
        self.assertEqual(self.doc.Objects, [])

    def test_an_invalid_program_is_a_build_error_naming_the_field(self):
        prog = make_program([("seat", 0, [extrusion(rect(0, 0, 10, 10))])])
        bad = program.Program(prog.category, (program.Part("seat", 0, (
            program.Extrusion(prog.parts[0].extrusions[0].plane, prog.parts[0].extrusions[0].profile,
                              program.Extent("one_sided", -1.0)),)),))
        with self.assertRaises(builder.BuildError) as caught:
            self.build(bad)
        self.assertIn("parts[0].extrusions[0].extent.distance", str(caught.exception))
        self.assertEqual(self.doc.Objects, [])


class Export(FreeCADCase):
    def test_step_export_is_atomic_and_reads_back(self):
        import tempfile

        prog = four_legs()
        model = self.build(prog)
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "legs.step")
            builder.export_step(model, path)
            self.assertEqual(os.listdir(d), ["legs.step"])
            shape = Part.read(path)
            self.assertSameVolume(sum(s.Volume for s in shape.Solids), builder.fused_shape(model).Volume, 1e-6)
            with self.assertRaises(Exception):
                builder.export_step(model, os.path.join(d, "missing", "x.step"))
            self.assertEqual(os.listdir(d), ["legs.step"])

    def test_step_export_shows_moved_parts_and_bodies_where_the_view_does(self):
        import tempfile

        model = self.build(four_legs())
        seat = model.part_containers[0]
        seat.Placement = App.Placement(App.Vector(0, 0, 100), App.Rotation())
        model.part_bodies["leg_1"][0].Placement = App.Placement(App.Vector(0, 0, -50), App.Rotation(90, 0, 0))
        self.doc.recompute()
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "moved.step")
            builder.export_step(model, path)
            solids = Part.read(path).Solids
        self.assertEqual(len(solids), 5)
        wanted = sorted(tuple(round(v, 3) for v in (b.XMin, b.YMin, b.ZMin, b.XMax, b.YMax, b.ZMax))
                        for b in (builder.placed_shape(body).BoundBox for body in model.bodies))
        got = sorted(tuple(round(v, 3) for v in (s.BoundBox.XMin, s.BoundBox.YMin, s.BoundBox.ZMin, s.BoundBox.XMax,
                                                  s.BoundBox.YMax, s.BoundBox.ZMax)) for s in solids)
        self.assertEqual(got, wanted)
        self.assertIn((-200.0, -160.0, 500.0, 200.0, 160.0, 530.0), got)  # the seat, 100 mm up


class Examples(FreeCADCase):
    def build_example(self, name):
        prog = load_example(name)
        model = self.build(prog)
        self.assertBuiltValid(model, prog)
        return prog, model

    def assertObjectMatches(self, model, prog):
        self.assertSameVolume(builder.fused_shape(model).Volume, reference_object(prog).Volume)
        self.assertMatchesProgram(model, prog)

    def edited(self, prog, changes):
        """The program with {path: value} changes, as the cells should make it."""
        data = program.to_dict(prog)
        for path, value in changes.items():
            parameters.assign(data, path, value)
        return program.from_dict(data)

    def test_every_sketch_of_every_example_has_intent_dimensions(self):
        for name in EXAMPLES:
            with self.subTest(example=name):
                prog = load_example(name)
                self.assertIntentDimensions(self.build(prog), prog)
                App.closeDocument(self.doc.Name)
                self.doc = App.newDocument("Img2CADTest")

    def test_every_example_reads_back_exactly_from_its_fcstd(self):
        """Program -> FCStd -> program gives every number back bit for bit, but for turned copies,
        whose origins their cells compute with cos and sin (to 1e-9)."""
        import shutil
        import tempfile

        from freecad_img2cad import readback

        folder = tempfile.mkdtemp()
        try:
            for name in EXAMPLES:
                with self.subTest(example=name):
                    prog = load_example(name)
                    self.build(prog)
                    path = os.path.join(folder, name + ".FCStd")
                    self.doc.saveAs(path)
                    App.closeDocument(self.doc.Name)
                    self.doc = App.openDocument(path)
                    got = readback.read_program(self.doc)
                    App.closeDocument(self.doc.Name)
                    self.doc = App.newDocument("Img2CADTest")
                    self.assertEqual(got.attachments, tuple(builder.contacts_of(prog)))
                    turned = {p.part for p in parameters.plan(prog).parts
                              if p.part + "_turn" in {c.alias for c in p.cells}}
                    for a, b in zip(program.to_dict(got)["parts"], program.to_dict(prog)["parts"]):
                        if "%s_%d" % (a["label"], a["instance"]) not in turned:
                            self.assertEqual(a, b)
                            continue
                        for x, y in zip(numbers(a), numbers(b)):
                            self.assertAlmostEqual(x, y, delta=1e-9 * max(1.0, abs(y)))
        finally:
            shutil.rmtree(folder)

    def test_chair(self):
        prog, model = self.build_example("chair")
        self.assertObjectMatches(model, prog)
        legs = [i for i, p in enumerate(prog.parts) if p.label == "leg"]
        length = prog.parts[legs[0]].extrusions[0].extent.distance
        self.set_cell(model, "leg_0", "leg_0_e0_d1", length + 25)
        for i in legs:
            self.assertAlmostEqual(model.part_bodies[prog.parts[i].name][0].Shape.BoundBox.ZMax,
                                   prog.parts[i].extrusions[0].plane.origin[2] + length + 25, delta=1e-6)
        self.set_cell(model, "back_0", "back_0_e1_l0_c0_r", 50)
        changes = {"parts[%d].extrusions[0].extent.distance" % i: length + 25 for i in legs}
        back = next(i for i, p in enumerate(prog.parts) if p.label == "back")
        changes["parts[%d].extrusions[1].profile.outer.curves[0].radius" % back] = 50
        for i, part in enumerate(prog.parts):  # the seat and the back rest on the legs: up they go
            if part.label in ("seat", "back"):
                for j, ext in enumerate(part.extrusions):
                    changes["parts[%d].extrusions[%d].plane.origin[2]" % (i, j)] = ext.plane.origin[2] + 25
        self.assertObjectMatches(model, self.edited(prog, changes))

    def test_office_chair_spokes_follow_spoke_0(self):
        prog, model = self.build_example("office_chair")
        self.assertObjectMatches(model, prog)
        spokes = [i for i, p in enumerate(prog.parts) if p.label == "spoke"]
        yaw = prog.parts[spokes[0]].extrusions[0].plane.rotation[0]
        self.set_cell(model, "spoke_0", "spoke_0_e0_yaw", yaw + 5)
        changes = {"parts[%d].extrusions[0].plane.rotation[0]" % i: prog.parts[i].extrusions[0].plane.rotation[0] + 5
                   for i in spokes}
        self.assertMatchesProgram(model, self.edited(prog, changes))

    def test_pedestal_table_feet_follow_foot_0(self):
        prog, model = self.build_example("pedestal_table")
        self.assertObjectMatches(model, prog)
        feet = [i for i, p in enumerate(prog.parts) if p.label == "foot"]
        width = prog.parts[feet[0]].extrusions[0].extent.distance
        self.set_cell(model, "foot_0", "foot_0_e0_d1", width + 5)
        changes = {"parts[%d].extrusions[0].extent.distance" % i: width + 5 for i in feet}
        self.assertObjectMatches(model, self.edited(prog, changes))

    def test_cabinet_pocket_depth(self):
        prog, model = self.build_example("cabinet")
        self.assertObjectMatches(model, prog)
        door = next(i for i, p in enumerate(prog.parts) if p.label == "door")
        cut = next(j for j, e in enumerate(prog.parts[door].extrusions) if e.operation == "cut")
        recess = prog.parts[door].extrusions[cut]
        area = sum((1 if k == 0 else -1) * abs(planar.signed_area(loop_points(loop)))
                   for k, loop in enumerate(recess.profile.loops))
        # The recess is cut from inside the door towards its front face, so a longer cut
        # alone only reaches into the air; moved 2 mm back as well, it is 2 mm deeper.
        before = builder.fused_shape(model).Volume
        self.set_cell(model, "door_0", "door_0_e%d_d1" % cut, recess.extent.distance + 2)
        self.assertSameVolume(builder.fused_shape(model).Volume, before, 1e-9)
        origin = [o - 2 * n for o, n in zip(recess.plane.origin, recess.plane.normal)]
        for axis, key in enumerate(("ox", "oy", "oz")):
            self.set_cell(model, "door_0", "door_0_e%d_%s" % (cut, key), origin[axis])
        self.assertSameVolume(before - builder.fused_shape(model).Volume, area * 2)
        changes = {"parts[%d].extrusions[%d].plane.origin[%d]" % (door, cut, axis): origin[axis] for axis in range(3)}
        changes["parts[%d].extrusions[%d].extent.distance" % (door, cut)] = recess.extent.distance + 2
        self.assertObjectMatches(model, self.edited(prog, changes))


if __name__ == "__main__":
    unittest.main()
