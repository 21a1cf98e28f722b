"""Program -> editable FreeCAD model: one PartDesign Body per connected piece of
each semantic part, sketches fully constrained and every number in a spreadsheet.

Tree: a root group ``Img2CAD_<category>`` holding the model sheet
(``Params_model``, with ``scale``), the provenance record and one ``App::Part``
per part (``leg_1``) with its sheet (``Params_leg_1``) and body or bodies. Each
extrusion becomes a sketch whose placement is one expression of the sheet's
origin and yaw/pitch/roll cells, and a Pad (new/join) or Pocket (cut) whose
lengths are cell expressions. FreeCAD 0.20 allows one solid per Body, so a join
that does not touch the part's body so far starts another body, and a cut goes
into every body of its part that it intersects. A part that a cut splits into
pieces (a slot through a table top) cannot be a Body at all in 0.20: it is built
from Part workbench features instead (sketch -> Part::Extrusion -> Part::Fuse /
Part::Cut), bound to the same cells, and its App::Part says so in Label2.
"""

import json
import math
import os
import re
from dataclasses import dataclass, replace

import FreeCAD as App
import Part
import Sketcher

from . import attachments, files, palette, parameters, planar, program, provenance

MIN_OVERLAP = 1e-6  # mm^3: solids sharing less volume do not overlap
VOLUME_RTOL = 1e-5  # a checked union may differ this much (relative) from |a| + |b| - |a & b|
FUZZY = 1e-6  # fuzzy-boolean tolerance, relative to the operands' size, for the last retry
FORMULA_COLOUR = (0.88, 0.92, 1.0)  # background of the cells that follow other cells
PART_FEATURES_NOTE = ("built from Part workbench features: the cut %s splits it into pieces, "
                      "which one PartDesign Body cannot hold in FreeCAD 0.20")


class BuildError(Exception):
    """The program could not be built; the message names the part and extrusion."""


@dataclass
class PartObjects:
    """What the model holds of one program part; deleted objects are None or left out."""

    index: int  # in the program
    name: str  # leg_1
    container: object  # App::Part, or None when deleted
    sheet: object  # Spreadsheet::Sheet, or None when deleted
    bodies: list  # its PartDesign bodies (or its Part workbench result) that still have a shape
    features: dict  # name of every generated sketch and feature that is left -> its extrusion index

    @property
    def present(self):
        """A part is in the model as long as something of its geometry is."""
        return bool(self.bodies)


@dataclass
class Model:
    root: object  # App::DocumentObjectGroup
    model_sheet: object  # Spreadsheet::Sheet with the global `scale`
    provenance: object  # App::FeaturePython record (see provenance.py)
    parts: tuple  # PartObjects per program part, in program order

    @property
    def present(self):
        return [p for p in self.parts if p.present]

    @property
    def missing(self):
        """Names of the parts the user deleted."""
        return [p.name for p in self.parts if not p.present]

    @property
    def bodies(self):
        return [b for p in self.present for b in p.bodies]

    @property
    def part_containers(self):
        return [p.container for p in self.present if p.container is not None]

    @property
    def sheets(self):
        return {p.name: p.sheet for p in self.present if p.sheet is not None}

    @property
    def part_bodies(self):
        return {p.name: list(p.bodies) for p in self.present}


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
    """The model a previous `build` put into `doc` (e.g. after reopening its FCStd), with
    whatever of it the user has deleted left out (see Model.missing).

    `name` picks one model by its root group's name or label (``Img2CAD_chair``) when the
    document holds several."""
    found = provenance.records(doc)
    if name is not None:
        found = [r for r in found if name in (r.Root, r.Name, root_label(r))]
    if not found:
        raise LookupError("document %s holds no Img2CAD model%s" % (doc.Label, " named %r" % name if name else ""))
    if len(found) > 1:
        raise LookupError("document %s holds several Img2CAD models (%s): select one of them"
                          % (doc.Label, ", ".join(root_label(r) for r in found)))
    return model_of(found[0])


def model_of(record):
    """The Model a provenance record describes."""
    doc = record.Document
    if record.ModelSheet is None:
        raise LookupError("document %s: the model sheet of %s was deleted; undo that, or import the program again"
                          % (doc.Label, root_label(record)))
    return Model(doc.getObject(record.Root), record.ModelSheet, record, tuple(_part_objects(record)))


def model_containing(obj):
    """The record of the model `obj` belongs to (anything in its tree, or its record), or None."""
    chain = {o.Name for o in _ancestors(obj)}
    for record in provenance.records(obj.Document):
        members = [record, record.ModelSheet] + list(record.Sheets) + list(record.Containers) + list(record.Bodies)
        if record.Root in chain or any(m is not None and m.Name in chain for m in members):
            return record
    return None


def _ancestors(obj):
    """`obj` and the groups, App::Parts and Bodies it sits in, innermost first."""
    out = []
    while obj is not None and all(o.Name != obj.Name for o in out):
        out.append(obj)
        obj = obj.getParentGeoFeatureGroup() or obj.getParentGroup()
    return out


def root_label(record):
    """The label of a model's root group, as the tree shows it."""
    root = record.Document.getObject(record.Root)
    return root.Label if root is not None else record.Root


def _part_objects(record):
    """PartObjects per program part, from the record's names (its links drop deleted objects)."""
    doc = record.Document
    names = [p["label"] + "_%d" % p["instance"] for p in json.loads(record.Program)["parts"]]
    layout = provenance.bindings(record).get("parts") or _old_layout(record, names)
    alive = {o.Name for o in list(record.Containers) + list(record.Sheets) + list(record.Bodies)
             + list(record.Generated)}

    def live(object_name):
        return doc.getObject(object_name) if object_name in alive else None

    out = []
    for i, (name, entry) in enumerate(zip(names, layout)):
        bodies = [b for b in (live(n) for n in entry["bodies"]) if b is not None and not b.Shape.isNull()]
        features = {n: j for n, j in entry["features"] if n in alive}
        out.append(PartObjects(i, name, live(entry["container"]), live(entry["sheet"]), bodies, features))
    return out


_FEATURE_NAME = re.compile(r"_e(\d+)(?:_b\d+)?_(?:sketch|pad|pocket)\d*$")


def _old_layout(record, names):
    """The layout of a version 1 record (no object names stored): from its aligned link lists,
    which only line up while nothing was deleted."""
    if len(record.Sheets) != len(names) or len(record.Containers) != len(names) \
            or len(record.Bodies) != len(record.BodyParts):
        raise LookupError("document %s: parts of the Img2CAD model %s were deleted, and this model was saved by an "
                          "older Img2CAD that cannot tell which; undo the deletion, or import its program again"
                          % (record.Document.Label, root_label(record)))
    layout = [{"container": c.Name, "sheet": s.Name, "bodies": [], "features": []}
              for c, s in zip(record.Containers, record.Sheets)]
    for body, index in zip(record.Bodies, record.BodyParts):
        layout[index]["bodies"].append(body.Name)
        layout[index]["features"] += [[o.Name, int(_FEATURE_NAME.search(o.Name).group(1))]
                                      for o in body.Group if _FEATURE_NAME.search(o.Name)]
    return layout


def placed_shape(body):
    """A body's shape where the view shows it: moved by its own and every parent's placement."""
    shape = body.Shape.copy()
    shape.Placement = body.getGlobalPlacement()
    return shape


def export_step(model, path):
    """Write the model's bodies where the view shows them (moved Bodies and App::Parts
    included) to a STEP file with one product per body, atomically. The shapes go through a
    hidden scratch document: exporting the App::Part containers would also visit their
    spreadsheets and warn "has null shape"."""
    import Import

    bodies = model.bodies
    if not bodies:
        raise BuildError("%s: the model has no parts left to export" % path)
    active = App.ActiveDocument
    scratch = App.newDocument("Img2CADExport", hidden=True)
    try:
        shapes = []
        for body in bodies:
            feature = scratch.addObject("Part::Feature", body.Name)
            feature.Label = body.Label
            feature.Shape = placed_shape(body)
            shapes.append(feature)
        with files.atomic_path(path) as tmp:
            Import.export(shapes, tmp)
            if os.path.getsize(tmp) == 0:
                raise BuildError("%s: STEP export wrote nothing" % path)
    finally:
        App.closeDocument(scratch.Name)
        if active is not None:
            App.setActiveDocument(active.Name)


def fused_shape(model):
    """Union of all bodies' shapes, in world coordinates.

    Bodies whose boxes touch are fused one by one (each union checked); groups
    that cannot meet are put side by side in a compound, saving the booleans."""
    clusters = []  # [fused shape, bound box]
    for body in model.bodies:
        shape = placed_shape(body)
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


class _Splits(Exception):
    """A cut leaves a body in several pieces (or none): the part needs Part workbench features."""

    def __init__(self, extrusion):
        Exception.__init__(self, extrusion)
        self.extrusion = extrusion


def body_groups(part):
    """Which bodies each extrusion of `part` goes into: [[body number, ...] per extrusion].

    Tracks each body's solid (what PartDesign will compute), except joins after the last
    cut, whose union nobody needs. Raises _Splits when a cut would leave a body in pieces
    or empty, and Part.OCCError when a solid cannot be made."""
    last_cut = max([j for j, e in enumerate(part.extrusions) if e.operation == "cut"], default=-1)
    solids, out = [], []
    for j, ext in enumerate(part.extrusions):
        prism = extrusion_prism(ext)
        if ext.operation == "cut":
            targets = [k for k, s in enumerate(solids) if _overlap(s, prism) > MIN_OVERLAP] or [0]
            for k in targets:
                solids[k] = solids[k].cut(prism)
                if len(solids[k].Solids) != 1:
                    raise _Splits(j)
            out.append(targets)
            continue
        for k, solid in enumerate(solids):
            joined = _joined(solid, prism, keep=j < last_cut)
            if joined is not None:
                solids[k] = joined
                out.append([k])
                break
        else:
            solids.append(prism)
            out.append([len(solids) - 1])
    return out


def _solid_of(part):
    """The part's solid by plain booleans in program order (what Part workbench features make)."""
    shape = None
    for ext in part.extrusions:
        prism = extrusion_prism(ext)
        shape = prism if shape is None else shape.cut(prism) if ext.operation == "cut" else shape.fuse(prism)
    return shape


# ----------------------------------------------------------------------------- building


class _Builder:
    def __init__(self, doc, prog, progress):
        self.doc, self.prog, self.progress = doc, prog, progress
        self.checks = []  # (object, "parts[i] (name).extrusions[j]", kind) in build order
        self.layout = []  # per part: {"container", "sheet", "bodies", "features"} (object names)
        self.bodies, self.body_parts = [], []
        self.sketches = {}  # sketch name -> its bound constraints [[name, expression, cells an edit moves]]

    def run(self):
        doc, prog = self.doc, self.prog
        self.progress(0.0, "creating the model tree")
        self.contacts = contacts_of(prog)
        self.root = self._add("App::DocumentObjectGroup", "Img2CAD_" + prog.category)
        self.model_sheet = self._add("Spreadsheet::Sheet", parameters.MODEL_SHEET, self.root)
        self.containers = [self._add("App::Part", p.name, self.root) for p in prog.parts]
        sheets = [self._add("Spreadsheet::Sheet", parameters.sheet_name(p.name), c)
                  for p, c in zip(prog.parts, self.containers)]
        self.layout = [{"container": c.Name, "sheet": s.Name, "bodies": [], "features": []}
                       for c, s in zip(self.containers, sheets)]
        try:
            self.plan = parameters.plan(prog, {p.name: s.Name for p, s in zip(prog.parts, sheets)},
                                        self.model_sheet.Name, contacts=self.contacts)
        except ValueError as e:
            raise BuildError(str(e)) from None
        _fill_sheet(self.model_sheet, "model", self.plan.model_cells)
        for part_sheet, sheet in zip(self.plan.parts, sheets):
            _fill_sheet(sheet, part_sheet.part, part_sheet.cells)
        self._bind_moves()
        for i, part in enumerate(prog.parts):
            self.progress(0.05 + 0.6 * i / len(prog.parts), "building %s" % part.name)
            self._part(i, part)
        record = self._record(sheets)
        self.progress(0.7, "recomputing")
        doc.recompute()
        self._check(sheets)
        self._style()
        self.progress(1.0, "done")
        return model_of(record)

    def _bind_moves(self):
        """Each attached part's App::Part follows what carries it; contacts left free are reported."""
        for i, container in enumerate(self.containers):
            expression = self.plan.shift(i)
            if expression:
                container.setExpression("Placement", expression)
        for reason in self.plan.unbound:
            App.Console.PrintMessage("Img2CAD: contact not kept by a formula: %s\n" % reason)

    def _add(self, kind, name, parent=None):
        obj = self.doc.addObject(kind, name)
        obj.Label = name
        if parent is not None:
            parent.addObject(obj)
        return obj

    def _where(self, i, j):
        return "parts[%d] (%s).extrusions[%d]" % (i, self.prog.parts[i].name, j)

    def _part(self, i, part):
        """Sketch + Pad/Pocket per extrusion, grouped into bodies that each stay one solid; or,
        when a cut splits the part, Part workbench features. A cut that misses every body still
        goes into the first, so that editing its cells can bring it onto the part."""
        try:
            groups = body_groups(part)
        except _Splits as split:
            self._part_features(i, part, split.extrusion)
            return
        except Part.OCCError as e:
            raise BuildError("parts[%d] (%s): cannot build its solids to place them in bodies (%s)"
                             % (i, part.name, e)) from None
        bodies = []
        for j, (ext, targets) in enumerate(zip(part.extrusions, groups)):
            for k in targets:
                if k == len(bodies):
                    bodies.append(self._body(i, part, k))
                self._feature(i, j, bodies[k], "Pocket" if ext.operation == "cut" else "Pad")

    def _body(self, i, part, k):
        name = "%s_body" % part.name + ("_%d" % k if k else "")
        body = self._add("PartDesign::Body", name, self.containers[i])
        self._result(i, body)
        return body

    def _result(self, i, obj):
        self.bodies.append(obj)
        self.body_parts.append(i)
        self.layout[i]["bodies"].append(obj.Name)

    def _generated(self, i, j, obj, kind):
        self.checks.append((obj, self._where(i, j), kind))
        self.layout[i]["features"].append([obj.Name, j])

    def _feature(self, i, j, body, kind):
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
        self.sketches[sketch.Name] = _draw(sketch, ext.profile, self.plan, i, self.plan.parts[i].extrusions[j])
        suffix = "_pocket" if kind == "Pocket" else "_pad"
        feature = body.newObject("PartDesign::" + kind, base + suffix)
        feature.Label = base + suffix
        feature.Profile = sketch
        _set_extent(feature, ext.extent, kind == "Pocket", self.plan, i, self.plan.parts[i].extrusions[j].aliases)
        self._generated(i, j, sketch, "Sketch")
        self._generated(i, j, feature, kind)

    def _part_features(self, i, part, split):
        """The part as sketches, Part::Extrusions and Part::Fuse / Part::Cut in program order,
        all bound to the part's cells: the cut `split` leaves it in pieces (or removes a body)."""
        shape = _solid_of(part)
        if shape is None or not shape.Solids:
            raise BuildError("%s: the cut removes everything left of the part" % self._where(i, split))
        container = self.containers[i]
        container.Label2 = PART_FEATURES_NOTE % ("e%d" % split)
        App.Console.PrintMessage("Img2CAD: %s is %s.\n" % (part.name, container.Label2))
        result = None
        for j, ext in enumerate(part.extrusions):
            cells = self.plan.parts[i].extrusions[j]
            base = "%s_e%d" % (part.name, j)
            sketch = self._add("Sketcher::SketchObject", base + "_sketch", container)
            sketch.MapMode = "Deactivated"
            sketch.Placement = App.Placement(App.Vector(*ext.plane.origin), App.Rotation(*ext.plane.rotation))
            sketch.setExpression("Placement", self.plan.placement(i, j))
            self.sketches[sketch.Name] = _draw(sketch, ext.profile, self.plan, i, cells)
            solid = self._add("Part::Extrusion", base + "_extrusion", container)
            solid.Base = sketch
            _set_extrusion(solid, ext.extent, self.plan, i, cells.aliases)
            self._generated(i, j, sketch, "Sketch")
            self._generated(i, j, solid, "Extrusion")
            if result is not None:
                cut = ext.operation == "cut"
                kind, suffix = ("Part::Cut", "_cut") if cut else ("Part::Fuse", "_fuse")
                boolean = self._add(kind, base + suffix, container)
                boolean.Base, boolean.Tool = result, solid
                self._generated(i, j, boolean, "Cut" if cut else "Fuse")
                solid = boolean
            result = solid
        self._result(i, result)

    def _record(self, sheets):
        record = provenance.create(self.doc)
        record.Label = "Img2CAD_provenance"
        self.root.addObject(record)
        record.Program = program.dumps(replace(self.prog, attachments=tuple(self.contacts)))
        record.Bindings = json.dumps({"model_sheet": self.model_sheet.Name, "scale": parameters.SCALE_ALIAS,
                                      "cells": self.plan.bindings(), "parts": self.layout,
                                      "sketches": self.sketches,
                                      "rectangles": parameters.rectangle_followers(self.prog, self.plan)})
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
            pieces = len(shape.Solids) if not shape.isNull() else 0
            if not shape.isValid() or pieces < 1 or (pieces > 1 and body.TypeId == "PartDesign::Body"):
                raise BuildError("parts[%d] (%s): body %s is not one valid solid"
                                 % (i, self.prog.parts[i].name, body.Name))

    def _style(self):
        """Colours by label and only each body's result visible (GUI only: headless objects have no view)."""
        for body, i in zip(self.bodies, self.body_parts):
            color = palette.label_colour(self.prog.parts[i].label)
            shown = body.Tip if body.TypeId == "PartDesign::Body" else body
            members = list(body.Group) if body.TypeId == "PartDesign::Body" else \
                [o for o in self.containers[i].Group if o.TypeId != "Spreadsheet::Sheet"]
            for obj in [body] + members:
                view = getattr(obj, "ViewObject", None)
                if view is None:
                    continue
                if hasattr(view, "ShapeColor"):
                    view.ShapeColor = color
                if obj is not body and obj.TypeId != "App::Origin":
                    view.Visibility = obj is shown


def _remove_new_objects(doc, before):
    for obj in reversed(doc.Objects):
        if obj.Name not in before and doc.getObject(obj.Name) is not None:
            doc.removeObject(obj.Name)


def _failed(obj):
    return "Invalid" in obj.State or "Error" in obj.State


def contacts_of(prog):
    """The program's attachments, or those its geometry shows when it states none."""
    return prog.attachments if getattr(prog, "attachments", None) else attachments.derive(prog)


def _fill_sheet(sheet, title, cells):
    """Column A a readable label, column B the value or formula under its alias, column C what a
    formula follows (its cell tinted). Every alias is set before any content: FreeCAD 0.20 never
    updates a formula naming an alias of its own sheet that did not exist yet (a rectangle's corners)."""
    sheet.set("A1", "parameter (%s)" % title)
    sheet.set("B1", "value")
    sheet.set("C1", "follows")
    sheet.setColumnWidth("A", 320)
    sheet.setColumnWidth("C", 220)
    for cell in cells:
        try:
            sheet.setAlias(cell.address, cell.alias)
        except ValueError as e:
            raise BuildError("%s.%s: FreeCAD rejects the alias (%s)" % (sheet.Name, cell.alias, e)) from None
    for cell in cells:
        sheet.set("A%d" % cell.row, cell.label)
        sheet.set(cell.address, cell.content)
        if cell.note:
            sheet.set("C%d" % cell.row, cell.note)
        if cell.formula:
            sheet.setBackground(cell.address, FORMULA_COLOUR)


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
    """Geometry plus a full-constraint scheme (see _rectangle, _circle, _polygon); every constraint bound
    to cells is named after them. Returns [[name, expression, cells an edit moves]] per bound
    constraint, for the watcher to write Sketcher edits back to the cells."""
    scheme = _Scheme(plan, i)
    geometry = []
    for loop, loop_cells in zip(profile.loops, cells.loops):
        first = len(geometry)
        geometry += [curve_geometry(s, c) for s, c in loop.segments()]
        if loop.is_circle:
            _circle(scheme, first, loop.curves[0], loop_cells[0].aliases)
        elif parameters.is_rectangle(loop):
            _rectangle(scheme, first, loop, loop_cells)
        else:
            _polygon(scheme, first, loop, loop_cells)
    sketch.addGeometry(geometry, False)
    sketch.addConstraint(scheme.constraints)
    for index, _, expression, _ in scheme.bound:
        sketch.setExpression("Constraints[%d]" % index, expression)
    return [[name, expression, moves] for _, name, expression, moves in scheme.bound]


class _Scheme:
    """The constraints of one sketch, and which of them are bound to which cells."""

    def __init__(self, plan, i):
        self.plan, self.i = plan, i
        self.constraints = []
        self.bound = []  # (constraint index, name, expression, ["Sheet.alias" an edit moves, the first its own])

    def add(self, constraint):
        self.constraints.append(constraint)

    def bind(self, constraint, name, expression, moves):
        """A constraint named `name`, its value `expression`; an edit of it moves the cells `moves` alike."""
        constraint.Name = name
        self.bound.append((len(self.constraints), name, expression, [self.plan.ref(self.i, a) for a in moves]))
        self.constraints.append(constraint)

    def length(self, constraint, alias, moves=None):
        """A constraint equal to one length cell (times the scale), named after it."""
        self.bind(constraint, alias, self.plan.length(self.i, alias), moves or [alias])

    def chain(self, first, loop_cells):
        """Coincident consecutive curves; a reversed (clockwise) arc ends at the sketcher's start point."""
        n = len(loop_cells)
        for k, cc in enumerate(loop_cells):
            self.add(Sketcher.Constraint("Coincident", first + k, _end(cc), first + (k + 1) % n,
                                         3 - _end(loop_cells[(k + 1) % n])))


def _end(curve_cells):
    """The sketcher point id where a program curve ends."""
    return 1 if curve_cells.reversed else 2


def _circle(scheme, g, circle, names):
    """Centre by DistanceX/Y from the origin, and a Radius."""
    scheme.length(Sketcher.Constraint("DistanceX", -1, 1, g, 3, circle.center[0]), names["cx"])
    scheme.length(Sketcher.Constraint("DistanceY", -1, 1, g, 3, circle.center[1]), names["cy"])
    scheme.length(Sketcher.Constraint("Radius", g, circle.radius), names["r"])


def _polygon(scheme, first, loop, loop_cells):
    """Each end point by DistanceX/Y from the origin, each arc by its sweep angle."""
    scheme.chain(first, loop_cells)
    for k, (curve, cc) in enumerate(zip(loop.curves, loop_cells)):
        g, end = first + k, _end(cc)
        scheme.length(Sketcher.Constraint("DistanceX", -1, 1, g, end, curve.end[0]), cc.aliases["x"])
        scheme.length(Sketcher.Constraint("DistanceY", -1, 1, g, end, curve.end[1]), cc.aliases["y"])
        if cc.kind == "arc":
            scheme.bind(Sketcher.Constraint("Angle", g, math.radians(abs(curve.sweep))), cc.aliases["sweep"],
                        scheme.plan.angle(scheme.i, cc.aliases["sweep"], -1 if cc.reversed else 1),
                        [cc.aliases["sweep"]])


def _rectangle(scheme, first, loop, loop_cells):
    """Horizontal/Vertical edges, the start corner by DistanceX/Y from the origin (an edit moves the
    whole rectangle), and a width and height to the opposite corner (an edit moves that corner; one
    that changes sign fails the sketch). The other two corners' cells follow these
    (parameters.rectangle_twins)."""
    scheme.chain(first, loop_cells)
    for k, curve in enumerate(loop.curves):  # curve k runs from curve k - 1's end, as the cells say
        flat = loop.curves[k - 1].end[1] == curve.end[1]
        scheme.add(Sketcher.Constraint("Horizontal" if flat else "Vertical", first + k))
    c, o = parameters.RECTANGLE_CORNERS
    corner, opposite = loop.curves[c].end, loop.curves[o].end
    near, far = loop_cells[c].aliases, loop_cells[o].aliases
    g, h = first + c, first + o
    scheme.length(Sketcher.Constraint("DistanceX", -1, 1, g, 2, corner[0]), near["x"], [near["x"], far["x"]])
    scheme.length(Sketcher.Constraint("DistanceY", -1, 1, g, 2, corner[1]), near["y"], [near["y"], far["y"]])
    stem = parameters.loop_stem(loop_cells)
    for kind, axis, name in (("DistanceX", 0, "width"), ("DistanceY", 1, "height")):
        key, size = "xy"[axis], opposite[axis] - corner[axis]
        scheme.bind(Sketcher.Constraint(kind, g, 2, h, 2, size), "%s_%s" % (stem, name),
                    scheme.plan.difference(scheme.i, far[key], near[key], size), [far[key]])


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


def _set_extrusion(solid, extent, plan, i, aliases):
    """A Part::Extrusion along the sketch normal over the program's span [-d2, d] (symmetric: [-d, d])."""
    solid.DirMode = "Normal"
    solid.Solid = True
    solid.FaceMakerClass = "Part::FaceMakerBullseye"
    solid.LengthFwd = extent.distance
    solid.setExpression("LengthFwd", plan.length(i, aliases["d1"]))
    if extent.type == "one_sided":
        solid.LengthRev = 0.0
        return
    back = "d1" if extent.type == "symmetric" else "d2"
    solid.LengthRev = extent.distance if extent.type == "symmetric" else extent.distance2
    solid.setExpression("LengthRev", plan.length(i, aliases[back]))
