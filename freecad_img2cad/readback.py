"""Edited FreeCAD model -> program: the model as it now is, written in the program format.

The numbers come from the spreadsheet cells, written back into the structure stored in
the model's provenance record. Each bound cell is found by its alias (so moved rows still
work) or, when the user renamed the alias, by its address. Lengths are multiplied by the
model sheet's ``scale``; plane angles beyond a full turn are wrapped into (-180, 180].

Beyond the cells, what the user did in the tree is carried over where a program can say it,
and refused by name where it cannot, so nothing is dropped silently:
- a deleted part (no body left) is left out, with a warning;
- a deleted Pad or Pocket drops its extrusion;
- a moved Body or App::Part moves the part's sketch planes (so do the moves that keep an attached
  part on its support);
- the attachments between the parts left are kept, with their offsets, where they still hold (a
  part moved by hand leaves its attachments behind);
- a Pad or Pocket added to a body becomes a join or cut in its place in the part's order;
- any other added feature or object, a part whose bodies moved apart, and a generated feature
  that no longer follows its cells (a length typed in by hand) raise ProgramError naming it.
"""

import dataclasses
import json
import math

import FreeCAD as App
import Part

from . import attachments, builder, frames, parameters, planar, program, provenance

MATCH_RTOL = 1e-6  # relative volume difference between a feature's tool solid and the program's prism
MATCH_TOL = 1e-3  # mm, on bounding boxes
PLACEMENT_TOL = 1e-7  # mm and radians: a body placement this close to identity has not moved
ADDED_KINDS = ("PartDesign::Pad", "PartDesign::Pocket")
IGNORED_KINDS = ("Sketcher::SketchObject", "App::Origin", "App::Line", "App::Plane", "PartDesign::Plane",
                 "PartDesign::Line", "PartDesign::Point", "PartDesign::CoordinateSystem", "PartDesign::ShapeBinder",
                 "PartDesign::SubShapeBinder", "Spreadsheet::Sheet")


def read_program(doc, name=None, warn=None):
    """The program of the model in `doc` as it now is (see the module docstring; `name` as in
    builder.find_model). `warn(text)` hears about what was left out (default: the report view)."""
    return model_program(builder.find_model(doc, name), warn)


def model_program(model, warn=None):
    """The program of `model` as it now is."""
    warn = warn or (lambda text: App.Console.PrintWarning(text + "\n"))
    present = model.present
    if not present:
        raise program.ProgramError(_root(model), "every part of the model was deleted")
    for name in model.missing:
        warn("%s: the part %s was deleted and is left out of the program" % (_root(model), name))
    prog = _from_cells(model, present)
    data = program.to_dict(prog)
    kept = []
    for part in present:
        entry = data["parts"][part.index]
        _check_features_follow(part, prog.parts[part.index])
        extrusions = _remaining(part, entry["extrusions"])
        extrusions = _with_added(part, extrusions)
        _move(extrusions, _placement(part))
        entry["extrusions"] = extrusions
        kept.append(entry)
    data["parts"] = kept
    if "attachments" in data:
        data["attachments"] = _attachments_left(data["attachments"], {p.name for p in present})
    try:
        prog = program.from_dict(data)
    except program.ProgramError as e:
        raise program.ProgramError(_root(model), "the edited model is no valid program: %s" % e) from None
    return dataclasses.replace(prog, attachments=tuple(a for a in prog.attachments if attachments.holds(prog, a)))


def _attachments_left(items, names):
    """The attachments among the parts left: a deleted support drops out of `on` (the next one,
    touched at the same offset, drives), and an attachment whose part, every support or a span's
    end was deleted drops out of the list."""
    names = names | {attachments.FLOOR}
    out = []
    for a in items:
        on = [s for s in a["on"] if s["part"] in names]
        whole = a["kind"] != "spans" or len(on) == len(a["on"])
        if a["part"] in names and on and whole:
            out.append(dict(a, on=on))
    return out


def _root(model):
    return builder.root_label(model.provenance)


# ----------------------------------------------------------------------------- cells


def _from_cells(model, present):
    """The program with every present part's cell values (validated, scaled), all parts kept."""
    data = json.loads(model.provenance.Program)
    binding = provenance.bindings(model.provenance)
    for part in present:
        if part.sheet is None:
            raise program.ProgramError(part.name, "its spreadsheet was deleted, so its numbers are gone; undo that, "
                                                  "or delete the part's bodies too")
    sheets = {p.sheet.Name: p.sheet for p in present}
    sheets[model.model_sheet.Name] = model.model_sheet
    if any("Touched" in s.State for s in sheets.values()):
        model.model_sheet.Document.recompute()  # cells edited but not yet evaluated
    where = {}  # program field path -> "Sheet.alias", for error messages
    for sheet_name, alias, address, paths in binding["cells"]:
        if sheet_name not in sheets:
            continue  # a deleted part's cells
        value = _cell_number(sheets[sheet_name], alias, address)
        if any(".plane.rotation[" in path for path in paths) and abs(value) > 360.0:
            value = math.remainder(value, 360.0)  # turned copies can pass a full turn
        for path in paths:
            parameters.assign(data, path, value)
            where[path] = "%s.%s" % (sheet_name, alias)
    scale_place = "%s.%s" % (model.model_sheet.Name, binding["scale"])
    scale = _cell_number(model.model_sheet, binding["scale"], "B%d" % parameters.FIRST_ROW)
    try:
        prog = program.from_dict(data)
        if scale == 1.0:
            return prog
        return dataclasses.replace(program.scaled(prog, scale),
                                   attachments=tuple(attachments.scaled(a, scale) for a in prog.attachments))
    except program.ProgramError as e:
        place = scale_place if e.path == "scale" else _cells_at(where, e.path)
        if not place:
            raise
        raise program.ProgramError("%s (%s)" % (place, e.path), e.reason) from None


def _cells_at(where, path):
    """The cell holding field `path`, or the cells of the fields under it (a loop, an extrusion)."""
    if path in where:
        return where[path]
    inside = sorted({cell for p, cell in where.items() if p.startswith(path + ".") or p.startswith(path + "[")})
    return ", ".join(inside[:4]) + (", ..." if len(inside) > 4 else "")


def _cell_number(sheet, alias, address):
    """The number in a cell, by alias or else by address; a clear error when it is not a number."""
    cell = sheet.getCellFromAlias(alias) or address
    place = "%s.%s" % (sheet.Name, alias)
    try:
        value = sheet.get(cell)
    except (ValueError, RuntimeError) as e:
        raise program.ProgramError(place, "cannot read cell %s (%s)" % (cell, e)) from None
    value = getattr(value, "Value", value)  # a Quantity when the user typed a unit
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise program.ProgramError(place, "cell %s holds %r, not a number" % (cell, value))
    return float(value)


# ----------------------------------------------------------------------------- the tree


def _features(part, kinds):
    """(object, extrusion index) of the part's generated features of `kinds` that are left."""
    doc = part.bodies[0].Document
    return [(doc.getObject(n), j) for n, j in part.features.items() if doc.getObject(n).TypeId in kinds]


def _check_features_follow(part, read):
    """Every generated Pad, Pocket and Part::Extrusion still makes the prism its cells describe."""
    for feature, j in _features(part, ("PartDesign::Pad", "PartDesign::Pocket", "Part::Extrusion")):
        if builder._failed(feature) or "Touched" in feature.State:
            continue  # it cannot follow its cells now; the cells still say what is meant
        tool = feature.Shape if feature.TypeId == "Part::Extrusion" else feature.AddSubShape
        if not _same_solid(tool, builder.extrusion_prism(read.extrusions[j])):
            raise program.ProgramError(feature.Label, "it no longer follows its cells in %s (a property changed by "
                                                      "hand?); undo that, or edit the cells instead"
                                       % part.sheet.Label)


def _same_solid(a, b):
    if abs(a.Volume - b.Volume) > MATCH_RTOL * max(abs(b.Volume), 1.0):
        return False
    boxes = [(s.BoundBox.XMin, s.BoundBox.YMin, s.BoundBox.ZMin, s.BoundBox.XMax, s.BoundBox.YMax, s.BoundBox.ZMax)
             for s in (a, b)]
    return all(abs(x - y) <= MATCH_TOL for x, y in zip(*boxes))


def _remaining(part, extrusions):
    """The part's extrusions whose features were not all deleted, the first of them a `new`."""
    kept_indices = {j for _, j in _features(part, ("PartDesign::Pad", "PartDesign::Pocket", "Part::Extrusion"))}
    kept = [dict(e, index=j) for j, e in enumerate(extrusions) if j in kept_indices]
    if kept and kept[0]["operation"] == "cut":
        raise program.ProgramError(part.name, "its first Pad was deleted, which leaves its cut e%d nothing to cut"
                                   % kept[0]["index"])
    if kept:
        kept[0]["operation"] = "new"
    return kept


def _with_added(part, extrusions):
    """The extrusions with the Pads and Pockets the user added to the part's bodies, each
    after the extrusion of the generated feature before it; anything else added is refused."""
    known = set(part.features) | {b.Name for b in part.bodies} | {part.sheet.Name}
    if part.container is not None:
        for obj in part.container.Group:
            if obj.Name not in known and obj.TypeId not in IGNORED_KINDS:
                raise program.ProgramError(obj.Label, "added to %s, but a CAD program can only hold the Img2CAD "
                                                      "features; move it out of the part, or export STEP instead"
                                           % part.container.Label)
    out = list(extrusions)
    for body in part.bodies:
        if body.TypeId != "PartDesign::Body":
            continue
        after = None  # the program index of the last generated extrusion met in this body
        for obj in body.Group:
            if obj.Name in part.features:
                after = part.features[obj.Name]
            elif obj.TypeId in ADDED_KINDS:
                added = _added_extrusion(obj, body, part)
                position = next((k + 1 for k in range(len(out) - 1, -1, -1) if out[k]["index"] == after), 0)
                out.insert(position, dict(added, index=after, added=obj.Label))
            elif obj.TypeId not in IGNORED_KINDS:
                raise program.ProgramError(obj.Label, "a %s cannot be written to a CAD program (only Pads and "
                                                      "Pockets can); delete it, or export STEP instead" % obj.TypeId)
    if out and out[0]["operation"] == "cut":
        raise program.ProgramError(out[0]["added"], "a Pocket cannot come before the part's first Pad")
    return [{k: v for k, v in e.items() if k not in ("index", "added")} for e in out]


def _placement(part):
    """The one placement of all the part's bodies (relative to the model), or ProgramError."""
    placements = [b.getGlobalPlacement() for b in part.bodies]
    for other, body in zip(placements[1:], part.bodies[1:]):
        if not _same_placement(other, placements[0]):
            raise program.ProgramError(body.Label, "moved apart from %s; a CAD program moves a part as a whole, so "
                                                   "give both the same placement" % part.bodies[0].Label)
    return placements[0]


def _same_placement(a, b):
    return (a.Base - b.Base).Length <= PLACEMENT_TOL and a.Rotation.isSame(b.Rotation, PLACEMENT_TOL)


def _move(extrusions, placement):
    """Move every sketch plane of an extrusion list (program dicts) by `placement`."""
    if _same_placement(placement, App.Placement()):
        return
    turn = frames.ypr_matrix(*placement.Rotation.toEuler())
    for e in extrusions:
        origin = placement.multVec(App.Vector(*e["plane"]["origin"]))
        e["plane"]["origin"] = [origin.x, origin.y, origin.z]
        rotation = frames.matmul(turn, frames.ypr_matrix(*e["plane"]["rotation"]))
        e["plane"]["rotation"] = list(frames.matrix_ypr(rotation))


# ----------------------------------------------------------------------------- added Pads and Pockets


def _added_extrusion(feature, body, part):
    """A Pad or Pocket the user added, as a program extrusion dict in body coordinates.

    Its span along the sketch normal is read off the solid the feature adds or removes (its
    AddSubShape), whatever its type; the program extrusion made of it must give that very
    solid, which rules out tapers, slanted directions and faces that are not parallel."""
    cut = feature.TypeId == "PartDesign::Pocket"

    def refuse(reason):
        return program.ProgramError(feature.Label, "added to %s, but %s; delete it, or export STEP instead"
                                    % (body.Label, reason))

    if builder._failed(feature) or feature.AddSubShape.isNull():
        raise refuse("it failed to recompute")
    sketch = feature.Profile[0] if isinstance(feature.Profile, tuple) else feature.Profile
    if sketch is None or sketch.TypeId != "Sketcher::SketchObject":
        raise refuse("its profile is no sketch")
    low, high = _span(feature.AddSubShape, sketch.Placement)
    flip = high <= PLACEMENT_TOL  # all of it behind the sketch: sketch it from the other side
    plane = sketch.Placement.multiply(App.Placement(App.Vector(), App.Rotation(0, 0, 180))) if flip \
        else sketch.Placement
    if flip:
        low, high = -high, -low
    extent = _extent(low, high)
    if extent is None:
        raise refuse("its solid does not start at its sketch")
    try:
        profiles = _profiles(sketch, flip)
    except ValueError as e:
        raise refuse(str(e)) from None
    if len(profiles) != 1:
        raise refuse("its sketch holds %d separate outlines; a program extrusion has one outline "
                     "(with holes)" % len(profiles))
    ext = {"plane": {"origin": [plane.Base.x, plane.Base.y, plane.Base.z],
                     "rotation": list(plane.Rotation.toEuler())},
           "profile": profiles[0], "extent": extent, "operation": "cut" if cut else "join"}
    try:
        prism = builder.extrusion_prism(program.from_dict(_one_extrusion(ext)).parts[0].extrusions[0])
    except program.ProgramError as e:
        raise refuse("its sketch is no valid program profile (%s)" % e.reason) from None
    if not _same_solid(feature.AddSubShape, prism):
        raise refuse("its solid is no straight extrusion of its sketch along the sketch's normal")
    others = [b for b in part.bodies if b is not body]
    if cut and any(builder._overlap(b.Shape, prism) > builder.MIN_OVERLAP for b in others):
        raise refuse("it would also cut the part's other bodies in a program, where a cut removes from the whole part")
    return ext


def _one_extrusion(ext):
    return {"format": program.FORMAT, "version": program.VERSION, "category": "chair",
            "parts": [{"label": "seat", "instance": 0, "extrusions": [dict(ext, operation="new")]}]}


def _span(solid, placement):
    """(low, high) of a solid's vertices along the normal of the sketch at `placement`."""
    normal = placement.Rotation.multVec(App.Vector(0, 0, 1))
    heights = [(v.Point - placement.Base).dot(normal) for v in solid.Vertexes]
    return min(heights), max(heights)


def _extent(low, high):
    """The program extent covering [low, high] along the normal, given high > 0 (None if low > 0)."""
    if abs(low) <= PLACEMENT_TOL:
        return {"type": "one_sided", "distance": high}
    if abs(low + high) <= PLACEMENT_TOL * max(1.0, high):
        return {"type": "symmetric", "distance": high}
    if low < 0.0:
        return {"type": "two_sided", "distance": high, "distance2": -low}
    return None


def _profiles(sketch, flip):
    """The sketch's closed wires as program profiles (outline + holes), in sketch coordinates,
    mirrored in v when the plane was turned over; ValueError naming what does not fit."""
    shape = sketch.Shape.copy()
    shape.Placement = App.Placement()
    if not shape.Wires or any(not w.isClosed() for w in shape.Wires):
        raise ValueError("its sketch is not made of closed outlines")
    face = Part.makeFace(shape.Wires, "Part::FaceMakerBullseye")
    out = []
    for f in face.Faces:
        outer = f.OuterWire
        holes = [w for w in f.Wires if not w.isSame(outer)]
        out.append({"outer": _loop(outer, flip), "holes": [_loop(h, flip) for h in holes]})
    return out


def _loop(wire, flip):
    """A closed wire as a counter-clockwise program loop (lines, arcs, or one circle)."""
    sign = -1.0 if flip else 1.0

    def uv(v):
        return [v.x, sign * v.y]

    edges = wire.OrderedEdges
    if len(edges) == 1 and isinstance(edges[0].Curve, Part.Circle) and edges[0].isClosed():
        circle = edges[0].Curve
        return {"curves": [{"type": "circle", "center": uv(circle.Center), "radius": circle.Radius}]}
    points = wire.OrderedVertexes
    curves = []
    for k, edge in enumerate(edges):
        start, end = points[k].Point, points[(k + 1) % len(points)].Point
        if isinstance(edge.Curve, (Part.Line, Part.LineSegment)):
            curves.append({"type": "line", "end": uv(end)})
        elif isinstance(edge.Curve, Part.Circle):
            middle = edge.valueAt((edge.FirstParameter + edge.LastParameter) / 2.0)
            turn = (middle - start).cross(end - middle).z * sign
            sweep = math.degrees(edge.LastParameter - edge.FirstParameter)
            curves.append({"type": "arc", "end": uv(end), "sweep": sweep if turn > 0 else -sweep})
        else:
            raise ValueError("its sketch has a %s, and a program has only lines, arcs and circles"
                             % type(edge.Curve).__name__)
    loop = {"start": uv(points[0].Point), "curves": curves}
    return loop if _loop_area(loop) > 0 else _reversed(loop)


def _loop_area(loop):
    pts, p = [], loop["start"]
    for c in loop["curves"]:
        pts.append(p)
        if c["type"] == "arc":
            pts.append(planar.arc_mid(p, c["end"], c["sweep"]))
        p = c["end"]
    return planar.signed_area(pts)


def _reversed(loop):
    """The same loop run the other way round (each arc then turns the other way)."""
    ends = [loop["start"]] + [c["end"] for c in loop["curves"]]
    curves = []
    for k in range(len(loop["curves"]) - 1, -1, -1):
        c = dict(loop["curves"][k], end=ends[k])
        if c["type"] == "arc":
            c["sweep"] = -c["sweep"]
        curves.append(c)
    return {"start": ends[-1], "curves": curves}
