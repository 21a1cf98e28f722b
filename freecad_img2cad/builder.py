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
from dataclasses import dataclass

import FreeCAD as App
import Part
import Sketcher

from . import files, palette, parameters, planar, program, provenance

MIN_OVERLAP = 1e-6  # mm^3: solids sharing less volume do not overlap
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


def build(doc, prog, progress=None):
    """Add the whole tree for `prog` to `doc`, recompute and check every feature.

    Raises BuildError on failure. The caller owns the undo transaction: inside an
    open one, its abortTransaction() takes the added objects away (removing them
    here as well makes FreeCAD 0.20 crash on that abort); outside, this call
    removes everything it added before raising.
    """
    try:
        program.validate(prog)
    except program.ProgramError as e:
        raise BuildError(str(e)) from None
    before = {o.Name for o in doc.Objects}
    try:
        return _Builder(doc, prog, progress or (lambda fraction, message: None)).run()
    except BaseException:
        if not (doc.UndoMode and doc.HasPendingTransaction):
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
    """Write the model's bodies to a STEP file, atomically. (Exporting the App::Part
    containers would also visit their spreadsheets and warn "has null shape".)"""
    import Import

    with files.atomic_path(path) as tmp:
        Import.export(list(model.bodies), tmp)
        if os.path.getsize(tmp) == 0:
            raise BuildError("%s: STEP export wrote nothing" % path)


def fused_shape(model):
    """Union of all bodies' shapes, in world coordinates.

    Bodies whose boxes touch are fused one by one (each union checked); groups
    that cannot meet are put side by side in a compound, saving the booleans."""
    clusters = []  # [fused shape, bound box]
    for body in model.bodies:
        shape = body.Shape.copy()
        shape.Placement = body.getGlobalPlacement()
        near = [c for c in clusters if c[1].intersect(shape.BoundBox)]
        for cluster in near:
            try:
                shape = union(cluster[0], shape)
            except Part.OCCError as e:
                raise BuildError("cannot fuse body %s with the bodies before it (%s)" % (body.Name, e)) from None
        clusters = [c for c in clusters if not any(c is n for n in near)] + [[shape, shape.BoundBox]]
    return clusters[0][0] if len(clusters) == 1 else Part.makeCompound([c[0] for c in clusters])


def union(a, b, overlap=None):
    """a | b, checked by volume: OCCT 7.6 sometimes returns one operand unchanged
    (a seat fused with a back lost the seat), so retry swapped, then fuzzy.
    `overlap` is the volume of a & b when the caller has it."""
    expected = a.Volume + b.Volume - (_overlap(a, b) if overlap is None else overlap)
    size = max(1.0, a.BoundBox.DiagonalLength, b.BoundBox.DiagonalLength)
    for attempt in (lambda: a.fuse(b), lambda: b.fuse(a), lambda: a.fuse(b, FUZZY * size)):
        result = attempt()
        if abs(result.Volume - expected) <= VOLUME_RTOL * max(expected, 1.0):
            return result
    raise Part.OCCError("the union has volume %.6g, expected %.6g" % (result.Volume, expected))


def _overlap(a, b):
    """Volume common to two solids (no boolean when their boxes are apart)."""
    return a.common(b).Volume if a.BoundBox.intersect(b.BoundBox) else 0.0


def _joined(a, b, keep=True):
    """a | b when it is one solid (the two overlap or share a face), else None.
    With keep False, overlapping solids give `a` itself: nobody needs their union."""
    if not a.BoundBox.intersect(b.BoundBox):
        return None
    overlap = a.common(b).Volume
    if overlap > MIN_OVERLAP and not keep:
        return a
    fused = union(a, b, overlap)
    return fused if len(fused.Solids) == 1 else None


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
        try:
            self.plan = parameters.plan(prog, {p.name: s.Name for p, s in zip(prog.parts, sheets)},
                                        self.model_sheet.Name)
        except ValueError as e:
            raise BuildError(str(e)) from None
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
        """Sketch + Pad/Pocket per extrusion, grouped into bodies that each stay one solid.

        Each group tracks its body's solid so far (what PartDesign will compute),
        except after the part's last extrusion, where nothing asks for it. A cut
        that misses every body still goes into the first, so that editing its
        cells can bring it onto the part."""
        groups = []  # [body, its solid so far], in creation order
        for j, ext in enumerate(part.extrusions):
            where = "parts[%d] (%s).extrusions[%d]" % (i, part.name, j)
            last = j == len(part.extrusions) - 1
            try:
                prism = extrusion_prism(ext)
                if ext.operation == "cut":
                    targets = [g for g in groups if _overlap(g[1], prism) > MIN_OVERLAP] or groups[:1]
                    for g in targets:
                        self._feature(i, j, g[0], "Pocket", where)
                        if not last:
                            g[1] = g[1].cut(prism)
                    continue
                group = None
                for g in groups:
                    joined = _joined(g[1], prism, keep=not last)
                    if joined is not None:
                        group, g[1] = g, joined
                        break
                if group is None:
                    group = [self._body(i, part, len(groups)), prism]
                    groups.append(group)
            except Part.OCCError as e:
                raise BuildError("%s: cannot build its solid to place it in a body (%s)" % (where, e)) from None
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
            color = palette.label_colour(self.prog.parts[i].label)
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
