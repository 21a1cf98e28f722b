"""Program -> editable FreeCAD model: one PartDesign Body per connected piece of
each semantic part, sketches fully constrained and every number in a spreadsheet.

Tree: a root group ``Img2CAD_<category>`` holding the model sheet
(``Params_model``, with ``scale``), the provenance record and one ``App::Part``
per part (``leg_1``) with its sheet (``Params_leg_1``) and body or bodies. Each
extrusion becomes a sketch whose placement is one expression of the sheet's
origin and yaw/pitch/roll cells, and a Pad (new/join) or Pocket (cut) whose
lengths are cell expressions. FreeCAD 0.20 allows one solid per Body, so a join
that does not touch the part's body so far starts another body, and a cut goes
into every body of its part that it intersects.
"""

import json
import math
import os
import tempfile
import zlib
from dataclasses import dataclass

import FreeCAD as App
import Part
import Sketcher

from . import parameters, planar, program, provenance

PALETTE = (
    (0.80, 0.52, 0.25), (0.35, 0.55, 0.75), (0.55, 0.70, 0.35), (0.85, 0.75, 0.40),
    (0.65, 0.40, 0.60), (0.40, 0.70, 0.70), (0.85, 0.45, 0.45), (0.55, 0.55, 0.58),
    (0.60, 0.45, 0.30), (0.45, 0.45, 0.80), (0.75, 0.60, 0.75), (0.35, 0.60, 0.45),
)
MIN_OVERLAP = 1e-6  # mm^3: a cut whose common volume with a body is smaller misses it
VOLUME_RTOL = 1e-5  # a checked union may differ this much (relative) from |a| + |b| - |a & b|
FUZZY = 1e-6  # fuzzy-boolean tolerance, relative to the operands' size, for the last retry


class BuildError(Exception):
    """The program could not be built; the message names the part and extrusion."""


@dataclass
class Model:
    root: object  # App::DocumentObjectGroup
    bodies: list  # every PartDesign::Body, in program order
    part_containers: list  # App::Part per program part, in program order
    sheets: dict  # part name -> Spreadsheet::Sheet
    model_sheet: object  # Spreadsheet::Sheet with the global `scale`
    provenance: object  # App::FeaturePython record (see provenance.py)
    part_bodies: dict  # part name -> list of its bodies

    @property
    def program(self):
        """The program as built (the structure; current values come from readback)."""
        return program.loads(self.provenance.Program)


def build(doc, prog, progress=None):
    """Add the whole tree for `prog` to `doc`, recompute and check every feature.

    On failure everything this call added is removed again and BuildError is
    raised. The caller owns the undo transaction.
    """
    try:
        program.validate(prog)
    except program.ProgramError as e:
        raise BuildError(str(e)) from None
    before = {o.Name for o in doc.Objects}
    try:
        return _Builder(doc, prog, progress or (lambda fraction, message: None)).run()
    except BaseException:
        _remove_new_objects(doc, before)
        raise


def find_model(doc, name=None):
    """The model a previous `build` put into `doc` (e.g. after reopening its FCStd).

    `name` picks one root group (``Img2CAD_chair``) when the document holds several.
    """
    records = [o for o in doc.Objects if provenance.is_provenance(o)]
    if name is not None:
        records = [o for o in records if name in (o.Root, o.Name)]
    if not records:
        raise LookupError("document %s holds no Img2CAD model%s" % (doc.Name, " named %r" % name if name else ""))
    if len(records) > 1:
        raise LookupError("document %s holds several Img2CAD models (%s): name one"
                          % (doc.Name, ", ".join(o.Root for o in records)))
    record = records[0]
    root = doc.getObject(record.Root)
    names = [p["label"] + "_%d" % p["instance"] for p in json.loads(record.Program)["parts"]]
    if root is None or record.ModelSheet is None or len(record.Sheets) != len(names) \
            or len(record.Containers) != len(names) or len(record.Bodies) != len(record.BodyParts):
        raise LookupError("document %s: the Img2CAD model %s is incomplete (objects were deleted)"
                          % (doc.Name, record.Root))
    part_bodies = {n: [] for n in names}
    for body, index in zip(record.Bodies, record.BodyParts):
        part_bodies[names[index]].append(body)
    return Model(root, list(record.Bodies), list(record.Containers), dict(zip(names, record.Sheets)),
                 record.ModelSheet, record, part_bodies)


def export_step(model, path):
    """Write the model's part containers to a STEP file, atomically."""
    import Import

    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".img2cad-", suffix=".step", dir=directory)
    os.close(fd)
    try:
        Import.export(list(model.part_containers), tmp)
        if os.path.getsize(tmp) == 0:
            raise BuildError("%s: STEP export wrote nothing" % path)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def fused_shape(model):
    """Union of all bodies' shapes, in world coordinates."""
    fused = None
    for body in model.bodies:
        shape = body.Shape.copy()
        shape.Placement = body.getGlobalPlacement()
        try:
            fused = shape if fused is None else union(fused, shape)
        except Part.OCCError as e:
            raise BuildError("cannot fuse body %s with the bodies before it (%s)" % (body.Name, e)) from None
    return fused


def union(a, b):
    """a | b, checked by volume: OCCT 7.6 sometimes returns one operand unchanged
    (a seat fused with a back lost the seat), so retry swapped, then fuzzy."""
    expected = a.Volume + b.Volume - a.common(b).Volume
    size = max(1.0, a.BoundBox.DiagonalLength, b.BoundBox.DiagonalLength)
    for attempt in (lambda: a.fuse(b), lambda: b.fuse(a), lambda: a.fuse(b, FUZZY * size)):
        result = attempt()
        if abs(result.Volume - expected) <= VOLUME_RTOL * max(expected, 1.0):
            return result
    raise Part.OCCError("the union has volume %.6g, expected %.6g" % (result.Volume, expected))


def label_color(label):
    """A stable colour per part label: the same label always gets the same colour."""
    return PALETTE[zlib.crc32(label.encode("utf-8")) % len(PALETTE)]


# ----------------------------------------------------------------------------- building


class _Builder:
    def __init__(self, doc, prog, progress):
        self.doc, self.prog, self.progress = doc, prog, progress
        self.checks = []  # (object, "parts[i] (name).extrusions[j]", "Sketch"/"Pad"/"Pocket") in build order
        self.bodies, self.body_parts = [], []

    def run(self):
        doc, prog = self.doc, self.prog
        self.progress(0.0, "creating the model tree")
        self.root = self._add("App::DocumentObjectGroup", "Img2CAD_" + prog.category)
        self.model_sheet = self._add("Spreadsheet::Sheet", parameters.MODEL_SHEET, self.root)
        self.containers = [self._add("App::Part", p.name, self.root) for p in prog.parts]
        sheets = [self._add("Spreadsheet::Sheet", parameters.sheet_name(p.name), c)
                  for p, c in zip(prog.parts, self.containers)]
        self.plan = parameters.plan(prog, {p.name: s.Name for p, s in zip(prog.parts, sheets)}, self.model_sheet.Name)
        _fill_sheet(self.model_sheet, "model", self.plan.model_cells)
        for part_sheet, sheet in zip(self.plan.parts, sheets):
            _fill_sheet(sheet, part_sheet.part, part_sheet.cells)
        for i, part in enumerate(prog.parts):
            self.progress(0.05 + 0.6 * i / len(prog.parts), "building %s" % part.name)
            self._part(i, part)
        record = self._record(sheets)
        self.progress(0.7, "recomputing")
        doc.recompute()
        self._check(sheets)
        self._style()
        self.progress(1.0, "done")
        part_bodies = {p.name: [] for p in prog.parts}
        for body, i in zip(self.bodies, self.body_parts):
            part_bodies[prog.parts[i].name].append(body)
        return Model(self.root, list(self.bodies), list(self.containers),
                     {p.name: s for p, s in zip(prog.parts, sheets)}, self.model_sheet, record, part_bodies)

    def _add(self, kind, name, parent=None):
        obj = self.doc.addObject(kind, name)
        obj.Label = name
        if parent is not None:
            parent.addObject(obj)
        return obj

    def _part(self, i, part):
        """Sketch + Pad/Pocket per extrusion, grouped into bodies that each stay one solid."""
        groups = []  # [body, its solid so far], in creation order
        for j, ext in enumerate(part.extrusions):
            where = "parts[%d] (%s).extrusions[%d]" % (i, part.name, j)
            try:
                prism = extrusion_prism(ext)
            except Part.OCCError as e:
                raise BuildError("%s: cannot make the extruded solid (%s)" % (where, e)) from None
            if ext.operation == "cut":
                targets = [g for g in groups if g[1].common(prism).Volume > MIN_OVERLAP] or groups[:1]
                for g in targets:
                    self._feature(i, j, g[0], "Pocket", where)
                    g[1] = g[1].cut(prism)
                continue
            group = None
            for g in groups:
                try:
                    fused = union(g[1], prism)
                except Part.OCCError as e:
                    raise BuildError("%s: cannot fuse it with the part so far (%s)" % (where, e)) from None
                if len(fused.Solids) == 1:
                    group, g[1] = g, fused
                    break
            if group is None:
                group = [self._body(i, part, len(groups)), prism]
                groups.append(group)
            self._feature(i, j, group[0], "Pad", where)

    def _body(self, i, part, k):
        name = "%s_body" % part.name + ("_%d" % k if k else "")
        body = self._add("PartDesign::Body", name, self.containers[i])
        self.bodies.append(body)
        self.body_parts.append(i)
        return body

    def _feature(self, i, j, body, kind, where):
        ext = self.prog.parts[i].extrusions[j]
        k = self.bodies.index(body) - self.body_parts.index(i)  # the body's number within its part
        base = "%s_e%d" % (self.prog.parts[i].name, j) + ("_b%d" % k if k else "")
        sketch = body.newObject("Sketcher::SketchObject", base + "_sketch")
        sketch.Label = base + "_sketch"
        xy = next(f for f in body.Origin.OriginFeatures if f.Role == "XY_Plane")
        setattr(sketch, "AttachmentSupport" if hasattr(sketch, "AttachmentSupport") else "Support", (xy, [""]))
        sketch.MapMode = "FlatFace"
        sketch.AttachmentOffset = App.Placement(App.Vector(*ext.plane.origin), App.Rotation(*ext.plane.rotation))
        sketch.setExpression(".AttachmentOffset", self.plan.placement(i, j))
        _draw(sketch, ext.profile, self.plan, i, self.plan.parts[i].extrusions[j])
        suffix = "_pocket" if kind == "Pocket" else "_pad"
        feature = body.newObject("PartDesign::" + kind, base + suffix)
        feature.Label = base + suffix
        feature.Profile = sketch
        _set_extent(feature, ext.extent, kind == "Pocket", self.plan, i, self.plan.parts[i].extrusions[j].aliases)
        self.checks += [(sketch, where, "Sketch"), (feature, where, kind)]

    def _record(self, sheets):
        record = provenance.create(self.doc)
        record.Label = "Img2CAD_provenance"
        self.root.addObject(record)
        record.Program = program.dumps(self.prog)
        record.Bindings = json.dumps({"model_sheet": self.model_sheet.Name, "scale": parameters.SCALE_ALIAS,
                                      "cells": self.plan.bindings()})
        record.Root = self.root.Name
        record.ModelSheet = self.model_sheet
        record.Sheets = sheets
        record.Containers = self.containers
        record.Bodies = self.bodies
        record.BodyParts = self.body_parts
        record.Generated = [obj for obj, _, _ in self.checks]
        return record

    def _check(self, sheets):
        for sheet in [self.model_sheet] + sheets:
            if _failed(sheet):
                raise BuildError("%s: spreadsheet error: %s" % (sheet.Name, sheet.getStatusString()))
        for obj, where, kind in self.checks:
            if _failed(obj):
                raise BuildError("%s: %s failed: %s" % (where, kind, obj.getStatusString()))
            if kind == "Sketch" and not obj.FullyConstrained:
                raise BuildError("%s: Sketch %s is not fully constrained" % (where, obj.Name))
        for body, i in zip(self.bodies, self.body_parts):
            shape = body.Shape
            if shape.isNull() or not shape.isValid() or len(shape.Solids) != 1:
                raise BuildError("parts[%d] (%s): body %s is not one valid solid"
                                 % (i, self.prog.parts[i].name, body.Name))

    def _style(self):
        """Colours by label and only each body's result visible (GUI only: headless objects have no view)."""
        for body, i in zip(self.bodies, self.body_parts):
            color = label_color(self.prog.parts[i].label)
            for obj in [body] + list(body.Group):
                view = getattr(obj, "ViewObject", None)
                if view is None:
                    continue
                if hasattr(view, "ShapeColor"):
                    view.ShapeColor = color
                if obj is not body and obj.TypeId != "App::Origin":
                    view.Visibility = obj is body.Tip


def _remove_new_objects(doc, before):
    for obj in reversed(doc.Objects):
        if obj.Name not in before and doc.getObject(obj.Name) is not None:
            doc.removeObject(obj.Name)


def _failed(obj):
    return "Invalid" in obj.State or "Error" in obj.State


def _fill_sheet(sheet, title, cells):
    """Column A a readable label, column B the value or link formula under its alias."""
    sheet.set("A1", "parameter (%s)" % title)
    sheet.set("B1", "value")
    sheet.setColumnWidth("A", 320)
    for cell in cells:
        sheet.set("A%d" % cell.row, cell.label)
        sheet.set(cell.address, cell.content)
        try:
            sheet.setAlias(cell.address, cell.alias)
        except ValueError as e:
            raise BuildError("%s.%s: FreeCAD rejects the alias (%s)" % (sheet.Name, cell.alias, e)) from None


# ----------------------------------------------------------------------------- geometry


def curve_geometry(start, curve):
    """The Part geometry of one program curve; arcs always counter-clockwise, as the sketcher needs."""
    if isinstance(curve, program.Circle):
        return Part.Circle(App.Vector(curve.center[0], curve.center[1], 0), App.Vector(0, 0, 1), curve.radius)
    a, b = App.Vector(start[0], start[1], 0), App.Vector(curve.end[0], curve.end[1], 0)
    if isinstance(curve, program.Line):
        return Part.LineSegment(a, b)
    mid = planar.arc_mid(start, curve.end, curve.sweep)
    m = App.Vector(mid[0], mid[1], 0)
    return Part.ArcOfCircle(a, m, b) if curve.sweep > 0 else Part.ArcOfCircle(b, m, a)


def extrusion_prism(ext):
    """The solid one extrusion sweeps, in world coordinates (for grouping into bodies)."""
    wires = [Part.Wire(Part.__sortEdges__([curve_geometry(s, c).toShape() for s, c in loop.segments()]))
             for loop in ext.profile.loops]
    face = Part.makeFace(wires, "Part::FaceMakerBullseye")
    rotation = App.Rotation(*ext.plane.rotation)
    normal = rotation.multVec(App.Vector(0, 0, 1))
    low, high = ext.extent.span()
    face.Placement = App.Placement(App.Vector(*ext.plane.origin) + normal * low, rotation)
    return face.extrude(normal * (high - low))


def _draw(sketch, profile, plan, i, cells):
    """Geometry plus the full-constraint scheme: vertices by DistanceX/Y from the origin,
    coincident consecutive curves, arcs by sweep angle, circles by centre and radius."""
    geometry, constraints, expressions = [], [], []

    def bound(constraint, expression):
        expressions.append((len(constraints), expression))
        constraints.append(constraint)

    for loop, loop_cells in zip(profile.loops, cells.loops):
        first = len(geometry)
        segments = loop.segments()
        geometry += [curve_geometry(s, c) for s, c in segments]
        if loop.is_circle:
            circle, names = loop.curves[0], loop_cells[0].aliases
            bound(Sketcher.Constraint("DistanceX", -1, 1, first, 3, circle.center[0]), plan.length(i, names["cx"]))
            bound(Sketcher.Constraint("DistanceY", -1, 1, first, 3, circle.center[1]), plan.length(i, names["cy"]))
            bound(Sketcher.Constraint("Radius", first, circle.radius), plan.length(i, names["r"]))
            continue
        n = len(segments)
        for k, ((start, curve), cc) in enumerate(zip(segments, loop_cells)):
            g, nxt = first + k, first + (k + 1) % n
            end = 1 if cc.reversed else 2  # a reversed (clockwise) arc ends at the sketcher's start point
            next_start = 2 if loop_cells[(k + 1) % n].reversed else 1
            constraints.append(Sketcher.Constraint("Coincident", g, end, nxt, next_start))
            bound(Sketcher.Constraint("DistanceX", -1, 1, g, end, curve.end[0]), plan.length(i, cc.aliases["x"]))
            bound(Sketcher.Constraint("DistanceY", -1, 1, g, end, curve.end[1]), plan.length(i, cc.aliases["y"]))
            if cc.kind == "arc":
                bound(Sketcher.Constraint("Angle", g, math.radians(abs(curve.sweep))),
                      plan.angle(i, cc.aliases["sweep"], -1 if cc.reversed else 1))
    sketch.addGeometry(geometry, False)
    sketch.addConstraint(constraints)
    for index, expression in expressions:
        sketch.setExpression("Constraints[%d]" % index, expression)


def _set_extent(feature, extent, cut, plan, i, aliases):
    """Pad/Pocket lengths bound to the extent cells. A Pocket cuts against the sketch
    normal unless Reversed, so one- and two-sided cuts are reversed to match the
    program's span [-d2, d] along the normal."""
    if extent.type == "symmetric":
        feature.Type = "Length"
        feature.Midplane = True
        feature.Length = 2 * extent.distance
        feature.setExpression("Length", plan.length(i, aliases["d1"], 2))
        return
    feature.Reversed = cut
    feature.Length = extent.distance
    feature.setExpression("Length", plan.length(i, aliases["d1"]))
    if extent.type == "two_sided":
        feature.Type = "TwoLengths"
        feature.Length2 = extent.distance2
        feature.setExpression("Length2", plan.length(i, aliases["d2"]))
    else:
        feature.Type = "Length"
