"""Named dimensions: the few numbers an engineer edits (``seat_height``, ``top_width``) in ``Params_model``.

Standard library only, so the plan is tested without FreeCAD. Each name is a plain input cell
of the model sheet (inputs only: part sheets already read the model sheet, so a model cell that
read a part sheet would close a cycle). It drives free part cells (those no link or contact
already computes) through formulas ``coefficient * name + constant``, the constant chosen so the
built model is unchanged (to a nanometre: constants are written on that grid, without a fit's
float noise); copies follow their first instance's cells, and the contact formulas
carry what sits on a moved face. A name whose parts are absent is left out.

Per category (first instances by label):

- chair: ``seat_height`` (seat top above the floor: the seat's carriers get longer),
  ``seat_width`` / ``seat_depth`` (the seat grows about the middle planes, the parts beside it
  move out by half), ``back_height`` (back top above the seat top), ``leg_section`` (square legs),
  ``spoke_length`` (a star base of turned spokes: how far the first spoke's tip reaches from the
  column axis; the caster it rests on at its tip moves out with it, the turned copies follow);
- table: ``height`` (top's top above the floor), ``top_thickness``, ``top_width`` / ``top_depth``
  (``top_diameter`` for a round top);
- storagefurniture: ``width`` / ``depth`` (the side panels' outer size), ``height`` (top's top),
  ``panel_thickness`` (side panels and the bottom and shelves as thick), ``shelf_<k>_height``
  (a shelf's bottom above the floor).
"""

from dataclasses import dataclass, replace

from . import attachments, program

TOL = 1e-6  # mm


@dataclass(frozen=True)
class Dimension:
    """A named input cell and the part cells it drives: (part index, alias, {name: coefficient}, built value)."""

    name: str
    label: str
    value: float
    drives: tuple


@dataclass(frozen=True)
class PartCells:
    """What `derive` reads of one part's plan: its extrusions' ExtrusionCells and which aliases are formulas."""

    extrusions: tuple
    formulas: frozenset


def derive(prog, parts, contacts, linked, turned=None):
    """The named dimensions of `prog` (a list of Dimension), for its category.

    `parts`: PartCells per part; `contacts`: its attachments; `linked`: copy index -> master index;
    `turned`: first instance -> the (x, y) of the vertical axis its turned copies turn about (a star base,
    which no width moves)."""
    found = _CATEGORIES.get(prog.category)
    if found is None:
        return []
    model = _Model(prog, parts, contacts, linked, turned or {})
    return [replace(d, value=round(d.value, 6) + 0.0) for d in found(model) if d is not None and d.drives]


def formula(drive, dimensions, model_sheet):
    """The "=..." text of one drive, its constant keeping the cell's value at the names' values."""
    from .parameters import Sum  # parameters imports this module

    _, _, coefficients, value = drive
    values = {d.name: d.value for d in dimensions}
    const = value - sum(k * values[name] for name, k in coefficients.items())
    return "=" + (Sum({"%s.%s" % (model_sheet, n): k for n, k in coefficients.items()}, const)).text()


class _Model:
    """The geometry and free cells `derive` measures and drives."""

    def __init__(self, prog, parts, contacts, linked, turned):
        self.prog, self.parts, self.contacts, self.linked, self.turned = prog, parts, tuple(contacts), linked, turned
        self.boxes = [attachments.part_box(p) for p in prog.parts]
        self.centre = _middle_planes(prog.symmetry)
        self.values = [_cell_values(p, c.extrusions) for p, c in zip(prog.parts, parts)]

    def first(self, label):
        """Index of the first part labelled `label`, or None."""
        return next((i for i, p in enumerate(self.prog.parts) if p.label == label and i not in self.linked), None)

    def all(self, label):
        return [i for i, p in enumerate(self.prog.parts) if p.label == label and i not in self.linked]

    def size(self, i, axis):
        return self.boxes[i].hi[axis] - self.boxes[i].lo[axis]

    def free(self, i, alias):
        return alias not in self.parts[i].formulas

    def drives(self, cells, coefficients):
        """Drive tuples for (part, alias, scale) cells: the cell moves `scale` times the names' `coefficients`."""
        return tuple((i, alias, {n: k * scale for n, k in coefficients.items()}, self.values[i][alias])
                     for i, alias, scale in cells if self.free(i, alias))

    def attached_along(self, i, axis):
        name = self.prog.parts[i].name
        return any(a.part == name and a.axis_index == axis for a in self.contacts)

    def carriers(self, i):
        """First instances of the parts that `i` rests on (a copy's master stands in for it)."""
        name, index = self.prog.parts[i].name, {p.name: k for k, p in enumerate(self.prog.parts)}
        out = []
        for a in self.contacts:
            if a.part == name and a.kind == "rests_on":
                for s in a.on:
                    k = index.get(s.part)
                    if k is not None:
                        k = self.linked.get(k, k)
                        if k not in out:
                            out.append(k)
        return out

    def _solid_extrusions(self, i, axis):
        """(extrusion, its cells, column, sign) of part i's joined extrusions with a frame axis along
        `axis` (`_axis_column`); cuts never carry a face the dimensions move."""
        for ext, cells in zip(self.prog.parts[i].extrusions, self.parts[i].extrusions):
            found = _axis_column(ext, axis)
            if ext.operation != "cut" and found is not None:
                yield (ext, cells) + tuple(found)

    def face_cells(self, i, axis, side):
        """(part, alias, scale) of the cells that move part i's face `side` along `axis` by one mm
        (the extent cell at that end, or the profile's end points on the face)."""
        face = _face(self.boxes[i], axis, side)
        out = []
        for ext, cells, col, sign in self._solid_extrusions(i, axis):
            if col == 2:
                out += [(i, a, k) for a, k in _extent_cells(ext, cells, sign, side, face, axis)]
            elif not ext.profile.outer.is_circle:
                for curve, names in zip(ext.profile.outer.curves, cells.loops[0]):
                    if abs(ext.plane.origin[axis] + sign * curve.end[col] - face) <= TOL:
                        out.append((i, names.aliases["xy"[col]], sign))
        return out

    def origin_cells(self, i, axis, scale):
        """(part, alias, scale) of every origin cell of part i along `axis` (moving the whole part)."""
        key = "ox oy oz".split()[axis]
        return [(i, cells.aliases[key], scale) for cells in self.parts[i].extrusions]

    def spread(self, axis, size):
        """Cells for the object's size along `axis`: parts as wide as half of it grow about the middle plane,
        parts off it move out by half the change (a copy's cells that follow its first instance stay so);
        parts a contact holds along `axis` follow that contact instead."""
        cells = []
        c = self.centre[axis]
        for i, box in enumerate(self.boxes):
            if i in self.turned or self.attached_along(self.linked.get(i, i), axis):
                continue
            if box.lo[axis] > c + TOL or box.hi[axis] < c - TOL:  # a copy moves its own cells (a shifted one)
                cells += self.origin_cells(i, axis, 0.5 if box.lo[axis] > c else -0.5)
            elif box.hi[axis] - box.lo[axis] >= size / 2.0 - TOL:
                cells += self._grown(i, axis)
        return cells

    def _grown(self, i, axis):
        """(part, alias, scale) that widen part i about the middle plane by one mm along `axis`."""
        c = self.centre[axis]
        out = []
        for ext, cells, col, sign in self._solid_extrusions(i, axis):
            a = cells.aliases
            if col == 2:
                kind = ext.extent.type
                if kind == "symmetric":
                    out.append((i, a["d1"], 0.5))
                elif kind == "two_sided":
                    out += [(i, a["d1"], 0.5), (i, a["d2"], 0.5)]
                else:
                    out += [(i, a["ox oy oz".split()[axis]], -0.5 * sign), (i, a["d1"], 1.0)]
            elif not ext.profile.outer.is_circle:
                for curve, names in zip(ext.profile.outer.curves, cells.loops[0]):
                    where = ext.plane.origin[axis] + sign * curve.end[col] - c
                    if abs(where) > TOL:
                        out.append((i, names.aliases["xy"[col]], 0.5 * sign * (1 if where > 0 else -1)))
        return out


def _extent_cells(ext, cells, sign, side, face, axis):
    """(alias, scale) of the extent cell whose end is the face `side` (none for a symmetric extent)."""
    ends = [c[axis] for c in program.extrusion_corners(ext)]
    if abs((max(ends) if side > 0 else min(ends)) - face) > TOL:
        return []
    kind, a = ext.extent.type, cells.aliases
    if kind == "symmetric":
        return []
    if side * sign > 0:
        return [(a["d1"], sign)]
    return [(a["d2"], -sign)] if kind == "two_sided" else []


def _axis_column(ext, axis):
    from .parameters import _axis_column as column  # parameters imports this module

    return column(ext, axis)


def _cell_values(part, extrusions):
    """alias -> the program number of every cell of a part (what its cells hold as built)."""
    out = {}
    for ext, cells in zip(part.extrusions, extrusions):
        a = cells.aliases
        for k, key in enumerate(("ox", "oy", "oz")):
            out[a[key]] = ext.plane.origin[k]
        for k, key in enumerate(("yaw", "pitch", "roll")):
            out[a[key]] = ext.plane.rotation[k]
        out[a["d1"]] = ext.extent.distance
        if "d2" in a:
            out[a["d2"]] = ext.extent.distance2
        for loop, loop_cells in zip(ext.profile.loops, cells.loops):
            for curve, names in zip(loop.curves, loop_cells):
                for key, alias in names.aliases.items():
                    out[alias] = _curve_value(curve, key)
    return out


def _curve_value(curve, key):
    if key in ("x", "y"):
        return curve.end["xy".index(key)]
    if key in ("cx", "cy"):
        return curve.center["xy".index(key[1])]
    return curve.radius if key == "r" else curve.sweep


def _face(box, axis, side):
    return box.hi[axis] if side > 0 else box.lo[axis]


def _middle_planes(symmetry):
    from .parameters import _mirror_planes  # parameters imports this module

    return tuple(_mirror_planes(symmetry)) + (0.0,)


# ----------------------------------------------------------------------------- categories


def _chair(m):
    seat, back, leg = m.first("seat"), m.first("back"), m.first("leg")
    if seat is None:
        return []
    top = m.boxes[seat].hi[2]
    out = [
        Dimension("seat_height", "seat top above the floor (mm)", top,
                  m.drives([c for k in m.carriers(seat) for c in m.face_cells(k, 2, 1)], {"seat_height": 1})),
        Dimension("seat_width", "seat width, left to right (mm)", m.size(seat, 0),
                  m.drives(m.spread(0, m.size(seat, 0)), {"seat_width": 1})),
        Dimension("seat_depth", "seat depth, front to back (mm)", m.size(seat, 1),
                  m.drives(m.spread(1, m.size(seat, 1)), {"seat_depth": 1})),
    ]
    if back is not None:
        out.append(Dimension("back_height", "backrest top above the seat top (mm)", m.boxes[back].hi[2] - top,
                             m.drives(m.face_cells(back, 2, 1), {"back_height": 1})))
    if leg is not None:
        out.append(_section(m, leg, "leg_section", "leg section, a square's side (mm)"))
    spoke = m.first("spoke")
    if spoke in m.turned:
        out.append(_spoke_length(m, spoke))
    return out


def _spoke_length(m, spoke):
    """How far a star base reaches from the column axis: the first spoke's tip moves out, and what it
    rests on beyond its middle (its caster) with it; the turned copies follow both."""
    centre, box = m.turned[spoke], m.boxes[spoke]
    reach = {(k, s): s * (_face(box, k, s) - centre[k]) for k in (0, 1) for s in (-1, 1)}
    axis, side = max(reach, key=reach.get)  # the tip: the face farthest from the axis
    middle = attachments._centre(box, axis)
    tips = [k for k in m.carriers(spoke) if side * (attachments._centre(m.boxes[k], axis) - middle) > 0]
    cells = [(i, alias, scale * side) for i, alias, scale in m.face_cells(spoke, axis, side)]
    cells += [c for k in tips for c in m.origin_cells(k, axis, side)]
    return Dimension("spoke_length", "spoke reach from the column axis (mm)", reach[(axis, side)],
                     m.drives(cells, {"spoke_length": 1}))


def _section(m, i, name, label):
    """A square profile's side, driving its end points as +-side/2; None unless the part is a square prism."""
    ext = m.prog.parts[i].extrusions
    if len(ext) != 1 or ext[0].profile.holes or ext[0].profile.outer.is_circle:
        return None
    curves, loop = ext[0].profile.outer.curves, m.parts[i].extrusions[0].loops[0]
    half = abs(curves[0].end[0])
    if half <= TOL or not all(isinstance(c, program.Line) and abs(abs(c.end[0]) - half) <= TOL
                              and abs(abs(c.end[1]) - half) <= TOL for c in curves):
        return None
    cells = [(i, names.aliases[key], 0.5 if curve.end["xy".index(key)] > 0 else -0.5)
             for curve, names in zip(curves, loop) for key in "xy"]
    return Dimension(name, label, 2 * half, m.drives(cells, {name: 1}))


def _table(m):
    top = m.first("top")
    if top is None:
        return []
    thickness = Dimension("top_thickness", "table top thickness (mm)", m.size(top, 2),
                          m.drives(m.face_cells(top, 2, 1), {"top_thickness": 1}))
    legs = {"height": 1, "top_thickness": -1} if thickness.drives else {"height": 1}  # the top keeps its height
    out = [thickness, Dimension("height", "table top above the floor (mm)", m.boxes[top].hi[2],
                                m.drives([c for k in m.carriers(top) for c in m.face_cells(k, 2, 1)], legs))]
    outer = m.prog.parts[top].extrusions[0].profile.outer
    if outer.is_circle:
        cells = m.parts[top].extrusions[0].loops[0][0].aliases
        out.append(Dimension("top_diameter", "round table top diameter (mm)", m.size(top, 0),
                             m.drives([(top, cells["r"], 0.5)], {"top_diameter": 1})))
        return out
    for name, axis, what in (("top_width", 0, "width, left to right"), ("top_depth", 1, "depth, front to back")):
        out.append(Dimension(name, "table top %s (mm)" % what, m.size(top, axis),
                             m.drives(m.spread(axis, m.size(top, axis)), {name: 1})))
    return out


def _cabinet(m):
    sides = [i for i, p in enumerate(m.prog.parts) if p.label == "side_panel"]
    top = m.first("top")
    out = []
    if sides:
        lo = [min(m.boxes[i].lo[k] for i in sides) for k in range(3)]
        hi = [max(m.boxes[i].hi[k] for i in sides) for k in range(3)]
        for name, axis, what in (("width", 0, "outside width, left to right"), ("depth", 1, "depth, front to back")):
            size = hi[axis] - lo[axis]
            out.append(Dimension(name, "carcass %s (mm)" % what, size,
                                 m.drives(m.spread(axis, size), {name: 1})))
        out.append(_panel_thickness(m, sides[0]))
    if top is not None:
        out.append(Dimension("height", "top's upper face above the floor (mm)", m.boxes[top].hi[2],
                             m.drives([c for k in m.carriers(top) for c in m.face_cells(k, 2, 1)], {"height": 1})))
    for i in m.all("shelf"):
        name = "%s_height" % m.prog.parts[i].name
        out.append(Dimension(name, "%s's bottom above the floor (mm)" % m.prog.parts[i].name, m.boxes[i].lo[2],
                             m.drives(m.origin_cells(i, 2, 1.0), {name: 1})))
    return out


def _panel_thickness(m, side):
    """The side panels' thickness, and the bottom's and shelves' where they are as thick (grown upwards)."""
    if side in m.linked or m.size(side, 0) <= TOL:
        return None
    thickness = m.size(side, 0)
    inner = 1 if m.boxes[side].lo[0] < m.centre[0] else -1
    cells = [(k, a, s * inner) for k, a, s in m.face_cells(side, 0, inner)] + _inner_origins(m, side)
    for i in m.all("bottom") + m.all("shelf"):
        if abs(m.size(i, 2) - thickness) <= TOL:
            cells += m.face_cells(i, 2, 1)
    return Dimension("panel_thickness", "side panel thickness (mm)", thickness, m.drives(cells, {"panel_thickness": 1}))


_CATEGORIES = {"chair": _chair, "table": _table, "storagefurniture": _cabinet}


def _inner_origins(m, side):
    """(part, alias, scale) moving the origin of each shifted copy of side panel `side` whose origin is on
    its inner face: its thickness follows the first's, so it would otherwise grow outwards."""
    out = []
    for k, master in m.linked.items():
        if master != side:
            continue
        inner = 1 if m.boxes[k].lo[0] < m.centre[0] else -1
        face = _face(m.boxes[k], 0, inner)
        for ext, cells in zip(m.prog.parts[k].extrusions, m.parts[k].extrusions):
            if abs(ext.plane.origin[0] - face) <= TOL:
                out.append((k, cells.aliases["ox"], inner))
    return out
