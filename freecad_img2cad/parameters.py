"""Spreadsheet plan of a program: which cell holds which number, under which alias.

Standard library only, so the planner is tested without FreeCAD. The builder
writes the cells this module plans and binds every sketch, pad and pocket to
them with the expressions it formats; the read-back writes cell values back
into the program along each cell's `paths`.

Every continuous attribute gets one cell on its part's sheet (``Params_leg_1``),
named ``<part>_e<j>_<attribute>``: plane origin ``ox oy oz``, rotation ``yaw pitch
roll``, extent ``d1`` (and ``d2`` for two-sided), and per loop ``l<k>`` (0 = outer,
1.. = holes) and curve ``c<i>`` the end point ``x y``, an arc's ``sweep``, a circle's
``cx cy r``. A loop's start is the previous curve's end, so it has no cell.
A rectangle (four lines, edges horizontal and vertical by turns) has two free corners, the
loop's start (its last curve's end) and the opposite one (curve 1's end): the other two end points'
cells are formulas of theirs, so no edit of a cell can bend it (see `rectangle_twins`).
Cells hold unscaled program numbers; every length expression multiplies by the
model sheet's ``positive_scale``, which is the user's ``scale`` while that is above
zero and an error otherwise: a zero scale would let every sketch solve into one point,
from which no later scale brings it back.

Repeated parts are linked when the whole copy is an image of its part's first
instance (see `links`): mirrored about the object's middle planes, repeated with
a shift, or turned about a vertical axis (spokes 72 degrees apart; the angle sits
in the copy's ``<part>_turn`` cell). Its cells then become formulas of the first
instance's cells that keep it that image whatever is edited there; a part of the
same label that is no such image keeps its own numbers.
"""

import collections
import math
import re
from dataclasses import dataclass, replace
from typing import Optional

from . import attachments, dimensions, program

MODEL_SHEET = "Params_model"
SCALE_ALIAS = "scale"
GUARDED_SCALE_ALIAS = "positive_scale"
SHEET_PREFIX = "Params_"
LINK_TOL = 1e-6  # relative (to max(1, |value|)) tolerance for detecting linked values
CONSTANT_DIGITS = 6  # a formula's constant is written to the nanometre (1e-6 mm), as attachment offsets are
CENTRE_DIGITS = 9  # a turn centre is written to 1e-9 mm: float noise (2.8e-14) reads 0, copies stay images
FIRST_ROW = 2  # row 1 holds the column headers
RECTANGLE_CORNERS = (3, 1)  # the curves whose end cells hold a rectangle: its start corner, the opposite one
RECTANGLE_NOTE = "follows its rectangle's corner"

# FreeCAD rejects aliases that read as units, constants or cell addresses.
_RESERVED = frozenset("""
nm um mm cm dm m km mi yd ft in thou mil l ml s min h hz mg g kg t lb oz st cwt a ma ka k mk uk mol cd
n kn mn pa kpa mpa gpa psi ksi w mw kw va j kj ws ev kev mev kwh cal kcal c f wb v mv kv ohm deg rad
gon ms us nf uf mf pf lbf e pi
""".split())  # compared in lower case
_IDENTIFIER = re.compile(r"^[a-z][a-z0-9_]*$")
_CELL_LIKE = re.compile(r"^[a-z]{1,3}[0-9]+$", re.IGNORECASE)
_PATH_TOKEN = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")
_PATH = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*|\[\d+\])*")


def is_safe_alias(name):
    """True when FreeCAD 0.20 accepts `name` as a spreadsheet alias."""
    return bool(_IDENTIFIER.match(name)) and not _CELL_LIKE.match(name) and name.lower() not in _RESERVED


@dataclass(frozen=True)
class Cell:
    """One row of a sheet: column A `label`, column B the value or a link formula."""

    alias: str
    label: str
    value: float  # the program's number (unscaled)
    paths: tuple  # program-dict fields this cell sets on read-back (empty for helper cells)
    formula: Optional[str] = None  # "=..." when the cell is linked to another part's cell
    row: int = 0
    note: str = ""  # column C: why the cell is a formula ("follows leg_0", "spans leg_0 to leg_2")

    @property
    def content(self):
        return self.formula if self.formula else number_text(self.value)

    @property
    def address(self):
        return "B%d" % self.row


@dataclass(frozen=True)
class CurveCells:
    kind: str  # "line", "arc" or "circle"
    aliases: dict  # attribute -> alias: x y (end), sweep (arcs); cx cy r (circles)
    reversed: bool = False  # a clockwise arc: FreeCAD stores it from its end to its start


@dataclass(frozen=True)
class ExtrusionCells:
    aliases: dict  # ox oy oz yaw pitch roll d1 [d2] -> alias
    loops: tuple  # tuple (per loop) of tuples of CurveCells


@dataclass(frozen=True)
class PartSheet:
    part: str  # e.g. "leg_1"
    sheet: str  # spreadsheet object name
    cells: tuple
    extrusions: tuple  # ExtrusionCells per extrusion
    master: Optional[str] = None  # the part whose cells this one's formulas read


@dataclass(frozen=True)
class Plan:
    model_sheet: str
    parts: tuple  # PartSheet, aligned with program.parts
    shifts: tuple = ()  # per part: (x, y, z) expressions of its move in program mm, or None when it stays
    unbound: tuple = ()  # the attachments no formula keeps, and why
    named: tuple = ()  # dimensions.Dimension: the model sheet's named inputs (seat_height, top_width)

    @property
    def model_cells(self):
        named = tuple(Cell(d.name, d.label, d.value, (), row=FIRST_ROW + 2 + k, note=_drives_note(self, d))
                      for k, d in enumerate(self.named))
        return (Cell(SCALE_ALIAS, "scale (multiplies every length; must be above 0)", 1.0, (), row=FIRST_ROW),
                Cell(GUARDED_SCALE_ALIAS, "scale used by the sketches and extrusions (an error unless scale > 0)",
                     1.0, (), formula="=%s > 0 ? %s : 1 / 0" % (SCALE_ALIAS, SCALE_ALIAS), row=FIRST_ROW + 1)) + named

    def shift(self, part_index):
        """The placement expression that moves a part's App::Part to keep its contacts, or None."""
        move = self.shifts[part_index] if self.shifts else None
        if move is None:
            return None
        scaled = "; ".join("(%s) * %s.%s" % (m, self.model_sheet, GUARDED_SCALE_ALIAS) for m in move)
        return "create(<<placement>>; create(<<vector>>; %s); create(<<rotation>>; 0; 0; 0))" % scaled

    def ref(self, part_index, alias):
        return "%s.%s" % (self.parts[part_index].sheet, alias)

    def length(self, part_index, alias, factor=1):
        """Expression of a length cell in mm, times the model scale (and `factor`)."""
        term = "%s * %s.%s" % (self.ref(part_index, alias), self.model_sheet, GUARDED_SCALE_ALIAS)
        if factor == 1:
            return term
        if factor == -1:
            return "-" + term
        return "%s * %s" % (number_text(factor), term)

    def difference(self, part_index, alias, minus, sign):
        """Expression of cell `alias` minus cell `minus` in mm, times the model scale: a rectangle's width
        or height, an error once it loses its `sign` (the rectangle would turn inside out silently)."""
        d = "%s - %s" % (self.ref(part_index, alias), self.ref(part_index, minus))
        return "%s %s 0 ? (%s) * %s.%s : 1 / 0" % (d, ">" if sign > 0 else "<", d, self.model_sheet,
                                                  GUARDED_SCALE_ALIAS)

    def angle(self, part_index, alias, sign=1):
        """Expression of an angle cell in degrees."""
        return ("-" if sign < 0 else "") + self.ref(part_index, alias)

    def placement(self, part_index, extrusion_index):
        """One whole-placement expression for a sketch (0.20 needs create(<<...>>))."""
        a = self.parts[part_index].extrusions[extrusion_index].aliases
        origin = "; ".join(self.length(part_index, a[k]) for k in ("ox", "oy", "oz"))
        rotation = "; ".join(self.ref(part_index, a[k]) for k in ("yaw", "pitch", "roll"))
        return "create(<<placement>>; create(<<vector>>; %s); create(<<rotation>>; %s))" % (origin, rotation)

    def bindings(self):
        """[sheet, alias, address, paths] of every cell that holds a program attribute."""
        return [[p.sheet, c.alias, c.address, list(c.paths)] for p in self.parts for c in p.cells if c.paths]


def number_text(value):
    """Shortest exact text of a number as a spreadsheet reads it ("12.5", "0", "-3")."""
    value = float(value)
    if value == 0.0:
        return "0"
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


def sheet_name(part_name):
    return SHEET_PREFIX + part_name


def plan(prog, sheet_names=None, model_sheet=MODEL_SHEET, tol=LINK_TOL, contacts=None):
    """The cells of every part, copies linked to their first instance (see `links`).

    `sheet_names` maps part names to the spreadsheet object names FreeCAD gave
    (it renames on clashes); missing entries default to ``Params_<part>``. `contacts`, a
    list of attachments (attachments.derive), adds the formulas that keep them.
    """
    sheet_names = sheet_names or {}
    sheets = [sheet_names.get(p.name, sheet_name(p.name)) for p in prog.parts]
    own = [_part_cells(i, p) for i, p in enumerate(prog.parts)]
    cells_by_part = {i: (sheets[i], extrusions) for i, (_, extrusions) in enumerate(own)}
    linked = links(prog, cells_by_part, tol)
    kept = _Contacts(prog, sheets, [e for _, e in own], linked, contacts or (), _rectangles(prog, sheets, own, linked))
    kept.spans()
    kept.flatten()
    shifts = tuple(_shift_texts(kept, i, sheets[i]) for i in range(len(prog.parts)))
    formed = []
    for i, (part, (cells, _)) in enumerate(zip(prog.parts, own)):
        if i in linked:
            cells = _linked(cells, linked[i], part, prog.parts[linked[i].master])
        formed.append([_kept(c, i, kept) for c in cells])
    named, driven = _named(prog, formed, own, contacts or (), linked, model_sheet)
    parts = []
    for i, (part, cells, (_, extrusions)) in enumerate(zip(prog.parts, formed, own)):
        master = prog.parts[linked[i].master] if i in linked else None
        cells = [replace(c, formula=driven[(i, c.alias)][0], note=driven[(i, c.alias)][1])
                 if (i, c.alias) in driven else c for c in cells]
        cells = tuple(replace(c, row=FIRST_ROW + k) for k, c in enumerate(cells))
        parts.append(PartSheet(part.name, sheets[i], cells, extrusions, master.name if master else None))
    aliases = [c.alias for p in parts for c in p.cells] + [d.name for d in named]
    bad = [a for a in aliases if not is_safe_alias(a)]
    if bad:
        raise ValueError("planned aliases FreeCAD would reject: %s" % ", ".join(bad[:5]))
    return Plan(model_sheet, tuple(parts), shifts, tuple(kept.unbound), tuple(named))


def _named(prog, formed, own, contacts, linked, model_sheet):
    """(dimensions, (part, alias) -> (formula, note)): the named inputs and the part cells they drive
    (a cell two names drive sums their terms)."""
    parts = [dimensions.PartCells(e, frozenset(c.alias for c in cells if c.formula))
             for cells, (_, e) in zip(formed, own)]
    turned = {link.master: link.centre for link in linked.values() if link.turn is not None}
    named = dimensions.derive(prog, parts, contacts, {i: link.master for i, link in linked.items()}, turned)
    merged = {}
    for d in named:
        for i, alias, coefficients, value in d.drives:
            terms = merged.setdefault((i, alias), ({}, value))[0]
            for name, k in coefficients.items():
                terms[name] = terms.get(name, 0.0) + k
    driven = {key: (dimensions.formula((key[0], key[1], terms, value), named, model_sheet),
                    "follows %s" % ", ".join(sorted(terms)))
              for key, (terms, value) in merged.items()}
    return named, driven


def _drives_note(plan, dimension):
    """Column C of a named cell: the parts it drives (their copies follow them)."""
    return "drives %s" % ", ".join(dict.fromkeys(plan.parts[i].part for i, _, _, _ in dimension.drives))


def _kept(cell, i, kept):
    """The cell with the formula a contact gives it, and the note saying so."""
    key = (i, cell.alias)
    if key in kept.formulas:
        return replace(cell, formula=kept.formulas[key], note=kept.notes[key])
    return cell


def _shift_texts(kept, i, sheet):
    """(x, y, z) texts of part i's move, or None when it does not move; a turned copy turns its first's move."""
    link = kept.linked.get(i)
    if link is not None and link.turn is not None:
        mx, my, mz = (kept.shift(link.master, axis) for axis in range(3))
        if mx.is_zero and my.is_zero:
            move = ("0", "0", mz.text())
        else:
            turn = _ref(sheet, "%s_turn" % kept.prog.parts[i].name)
            move = ("(%s) * cos(%s) - (%s) * sin(%s)" % (mx.text(), turn, my.text(), turn),
                    "(%s) * sin(%s) + (%s) * cos(%s)" % (mx.text(), turn, my.text(), turn), mz.text())
    else:
        move = tuple((kept.shift(i, axis) or Sum()).text() for axis in range(3))
    return None if all(m == "0" for m in move) else move


# ----------------------------------------------------------------------------- cells of one part


def _part_cells(i, part):
    cells, extrusions = [], []
    for j, ext in enumerate(part.extrusions):
        prefix = "%s_e%d" % (part.name, j)
        epath = "parts[%d].extrusions[%d]" % (i, j)
        names = {}

        def add(key, label, value, *paths):
            names[key] = "%s_%s" % (prefix, key)
            cells.append(Cell(names[key], "e%d %s" % (j, label), value, paths))

        for axis, key in enumerate(("ox", "oy", "oz")):
            add(key, "plane origin %s (mm)" % "xyz"[axis], ext.plane.origin[axis], "%s.plane.origin[%d]" % (epath, axis))
        for axis, key in enumerate(("yaw", "pitch", "roll")):
            add(key, "plane %s (deg)" % key, ext.plane.rotation[axis], "%s.plane.rotation[%d]" % (epath, axis))
        add("d1", _DISTANCE_LABELS[ext.extent.type], ext.extent.distance, epath + ".extent.distance")
        if ext.extent.type == "two_sided":
            add("d2", "distance against the normal (mm)", ext.extent.distance2, epath + ".extent.distance2")
        loops = tuple(_loop_cells(cells, prefix, j, k, loop, _loop_path(epath, k))
                      for k, loop in enumerate(ext.profile.loops))
        extrusions.append(ExtrusionCells(names, loops))
    return cells, tuple(extrusions)


_DISTANCE_LABELS = {
    "one_sided": "distance along the normal (mm)",
    "symmetric": "distance on each side (mm)",
    "two_sided": "distance along the normal (mm)",
}


def _loop_path(epath, k):
    return epath + (".profile.outer" if k == 0 else ".profile.holes[%d]" % (k - 1))


def _loop_cells(cells, prefix, j, k, loop, lpath):
    where = "outer loop" if k == 0 else "hole %d" % k
    out = []
    last = len(loop.curves) - 1
    for c, curve in enumerate(loop.curves):
        stem = "%s_l%d_c%d" % (prefix, k, c)
        cpath = "%s.curves[%d]" % (lpath, c)
        label = "e%d %s curve %d" % (j, where, c)
        if isinstance(curve, program.Circle):
            values = (("cx", "circle centre x (mm)", curve.center[0], cpath + ".center[0]"),
                      ("cy", "circle centre y (mm)", curve.center[1], cpath + ".center[1]"),
                      ("r", "circle radius (mm)", curve.radius, cpath + ".radius"))
        else:
            values = [(axis, "end %s (mm)" % axis, curve.end[n], "%s.end[%d]" % (cpath, n)) for n, axis in enumerate("xy")]
            if isinstance(curve, program.Arc):
                values.append(("sweep", "arc sweep (deg, + = counter-clockwise)", curve.sweep, cpath + ".sweep"))
        aliases = {}
        for key, text, value, path in values:
            aliases[key] = "%s_%s" % (stem, key)
            paths = (path,)
            if c == last and key in ("x", "y"):  # the loop closes: its start is this end point
                paths += ("%s.start[%d]" % (lpath, "xy".index(key)),)
            cells.append(Cell(aliases[key], "%s %s" % (label, text), value, paths))
        kind = _curve_kind(curve)
        out.append(CurveCells(kind.rstrip("+-"), aliases, kind == "arc-"))
    return tuple(out)


def _curve_kind(curve):
    if isinstance(curve, program.Circle):
        return "circle"
    if isinstance(curve, program.Arc):
        return "arc+" if curve.sweep > 0 else "arc-"
    return "line"


def is_rectangle(loop):
    """True for four lines whose edges are exactly horizontal and vertical by turns."""
    if len(loop.curves) != 4 or not all(isinstance(c, program.Line) for c in loop.curves):
        return False
    ends = [c.end for c in loop.curves]  # the last one is the start, as the cells read it
    edges = [_edge_axis(a, b) for a, b in zip(ends[-1:] + ends, ends)]
    return edges in (["x", "y", "x", "y"], ["y", "x", "y", "x"])


def _edge_axis(a, b):
    """The axis an edge runs along ("x" or "y"), or None when it is slanted (or no edge)."""
    if a[1] == b[1] and a[0] != b[0]:
        return "x"
    return "y" if a[0] == b[0] and a[1] != b[1] else None


def rectangle_twins(loop):
    """{(curve, "x" or "y"): corner curve} for a rectangle's end cells that equal a corner's
    (RECTANGLE_CORNERS): curves 0 and 2 end where one corner's x meets the other's y."""
    start, opposite = RECTANGLE_CORNERS
    a, b = (opposite, start) if loop.curves[start].end[1] == loop.curves[0].end[1] else (start, opposite)
    return {(0, "x"): a, (0, "y"): b, (2, "x"): b, (2, "y"): a}


def loop_stem(loop_cells):
    """The alias stem a loop's cells share ("leg_0_e0_l0"), for the names of what it has beyond cells."""
    return next(iter(loop_cells[0].aliases.values())).rsplit("_", 2)[0]


def _rectangles(prog, sheets, own, linked):
    """(part, alias) -> formula of every rectangle end cell that follows a corner's (copies follow
    their first instance instead)."""
    out = {}
    for i, part in enumerate(prog.parts):
        if i not in linked:
            for follower, corner in _rectangle_pairs(part, own[i][1]):
                out[(i, follower)] = "=" + _ref(sheets[i], corner)
    return out


def rectangle_followers(prog, plan):
    """[sheet, follower alias, corner alias, the follower's formula as built, whether the part is a copy] of
    every rectangle end cell that stands for a corner's: no sketch reads it, so only its formula keeps it true."""
    out = []
    for part, sheet in zip(prog.parts, plan.parts):
        formulas = {c.alias: c.formula for c in sheet.cells}
        for follower, corner in _rectangle_pairs(part, sheet.extrusions):
            out.append([sheet.sheet, follower, corner, formulas[follower], sheet.master is not None])
    return out


def _rectangle_pairs(part, extrusions):
    """(follower alias, corner alias) of each rectangle end cell that equals a corner's (`rectangle_twins`)."""
    for ext, cells in zip(part.extrusions, extrusions):
        for loop, loop_cells in zip(ext.profile.loops, cells.loops):
            if is_rectangle(loop):
                for (c, key), corner in rectangle_twins(loop).items():
                    yield loop_cells[c].aliases[key], loop_cells[corner].aliases[key]


# ----------------------------------------------------------------------------- links between copies
#
# A copy is linked only when the whole part is an image of an earlier first instance under one
# map of the object: itself, mirrored about the object's middle planes x = c / y = c (the
# program's reflection plane, else x = 0 and y = 0), or turned about a vertical axis (see
# `_TurnAxes`), with an optional shift along the axes the map leaves alone. The formulas then
# follow from the map, so any edit of the first instance gives the map's image of it again: a
# mirrored copy's profile is the first's profile mirrored (its vertices in reverse order), not
# the same one.

WORLD_MAPS = ((1, 1, 1), (-1, 1, 1), (1, -1, 1), (-1, -1, 1))  # axis signs: itself, mirror in x, in y, both
LOCAL_FLIPS = ((1, 1, 1), (-1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1), (-1, -1, -1))


@dataclass(frozen=True)
class Link:
    """How a copy follows its first instance: formulas by alias, and the turn cell's angle if turned."""

    master: int  # part index of the first instance
    formulas: dict  # copy alias -> "=..." formula
    turn: Optional[float] = None
    shifted: int = 0  # how many world axes the copy is moved along (unlinked origin cells)
    signs: tuple = (1, 1, 1)  # the world axis signs of a mirrored copy's map
    centre: Optional[tuple] = None  # (x, y) of the vertical axis a turned copy turns about


def links(prog, cells, tol=LINK_TOL):
    """copy part index -> Link, for every part that is an image of an earlier first instance.

    `cells`: part index -> (sheet name, its ExtrusionCells), for the aliases of the formulas."""
    axes = _TurnAxes(prog)
    planes = _mirror_planes(prog.symmetry)
    out, roots = {}, []
    for i, part in enumerate(prog.parts):
        for m in roots:
            link = _image(m, prog.parts[m], part, cells[m], cells[i], axes, planes, tol)
            if link is not None:
                out[i] = link
                axes.found(link)
                break
        else:
            roots.append(i)
    return out


def _masters(prog, tol=LINK_TOL):
    """copy part index -> index of its first instance (the parts `plan` links)."""
    cells = {i: (sheet_name(p.name), _part_cells(i, p)[1]) for i, p in enumerate(prog.parts)}
    return {i: link.master for i, link in links(prog, cells, tol).items()}


def _rotation_centre(symmetry):
    """The object's vertical axis: the program's rotational axis when vertical, else the one through the origin."""
    if symmetry.type == "rotational" and abs(abs(symmetry.vector[2]) - 1.0) < 1e-9:
        return (symmetry.origin[0], symmetry.origin[1])
    return (0.0, 0.0)


def _mirror_planes(symmetry):
    """(c_x, c_y): the object's middle planes x = c_x and y = c_y, moved to the program's
    reflection plane when it is one of them."""
    planes = [0.0, 0.0]
    if symmetry.type == "reflection":
        for axis in range(2):
            if abs(abs(symmetry.vector[axis]) - 1.0) < 1e-9:
                planes[axis] = symmetry.origin[axis]
    return tuple(planes)


def _close(a, b, tol):
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


def _image(m, master, copy, mcells, ccells, axes, planes, tol):
    """The Link of `copy` to `master` under the map that moves it least, or None."""
    if master.label != copy.label or len(master.extrusions) != len(copy.extrusions) \
            or any(em.operation != ec.operation for em, ec in zip(master.extrusions, copy.extrusions)):
        return None
    found = [link for link in (_mirrored(m, master, copy, mcells, ccells, signs, planes, tol) for signs in WORLD_MAPS)
             if link is not None]
    turned = _turned_link(m, master, copy, mcells, ccells, axes, tol)
    if turned is not None:
        found.append(turned)
    return min(found, key=lambda link: link.shifted) if found else None


def _mirrored(m, master, copy, mcells, ccells, signs, planes, tol):
    """The Link when `copy` is p -> S p + t of `master` (S = diag(signs)), t = 2c on mirrored axes."""
    em0, ec0 = master.extrusions[0], copy.extrusions[0]
    shift = [2.0 * planes[a] if signs[a] < 0 else ec0.plane.origin[a] - em0.plane.origin[a] for a in range(3)]
    moved = [signs[a] > 0 and not _close(shift[a], 0.0, tol) for a in range(3)]
    sheet, formulas = mcells[0], {}
    for em, ec, me, ce in zip(master.extrusions, copy.extrusions, mcells[1], ccells[1]):
        for a, key in enumerate(("ox", "oy", "oz")):
            m_value, c_value = em.plane.origin[a], ec.plane.origin[a]
            if not _close(c_value, signs[a] * m_value + shift[a], tol):
                return None
            if not moved[a]:
                formulas[ce.aliases[key]] = _follow(sheet, me.aliases[key], signs[a], shift[a] if signs[a] < 0 else 0.0)
        follows = _flipped(em, ec, me, ce, signs, tol)
        if follows is None:
            return None
        formulas.update({alias: _follow(sheet, *rest) for alias, rest in follows.items()})
    return Link(m, formulas, shifted=sum(moved), signs=tuple(signs))


def _flipped(em, ec, me, ce, signs, tol):
    """copy alias -> (master alias, sign, offset) when extrusion ec is em under the world axis
    signs, with the sketch's own axes flipped as the plane needs; None when no flip fits."""
    det = signs[0] * signs[1] * signs[2]
    for flip in LOCAL_FLIPS:
        if flip[0] * flip[1] * flip[2] != det:
            continue
        for form in _rotation_forms(signs, flip):
            angles = _angles_follow(em, ec, me, ce, form, tol)
            if angles is None:
                continue
            rest = _shape_follows(em, ec, me, ce, flip, tol)
            if rest is not None:
                return dict(angles, **rest)
    return None


def _rotation_forms(signs, flip):
    """The two (sign, offset) triples for yaw, pitch, roll that turn a plane's rotation R into
    S·R·D for every R (S = diag(signs) in the world, D = diag(flip) in the sketch).

    S·R·S negates the angles about the axes S does not keep; S·D is a half turn (or none)
    about one sketch axis, which shifts or negates angles; (y + 180, 180 - p, r + 180) is the
    same rotation as (y, p, r)."""
    det = signs[0] * signs[1] * signs[2]
    (ay, by), (ap, bp), (ar, br) = (det * signs[2], 0.0), (det * signs[1], 0.0), (det * signs[0], 0.0)
    half_turn = tuple(s * f for s, f in zip(signs, flip))
    if half_turn == (1, -1, -1):  # about x
        br += 180.0
    elif half_turn == (-1, 1, -1):  # about y
        bp, ar, br = bp + 180.0, -ar, -br
    elif half_turn == (-1, -1, 1):  # about z
        by, ap, bp, ar, br = by + 180.0, -ap, -bp, -ar, -br
    return (((ay, by), (ap, bp), (ar, br)), ((ay, by + 180.0), (-ap, 180.0 - bp), (ar, br + 180.0)))


def _angles_follow(em, ec, me, ce, form, tol):
    """copy angle alias -> (master alias, sign, offset) when ec's yaw/pitch/roll are `form` of em's."""
    out = {}
    for k, key in enumerate(("yaw", "pitch", "roll")):
        sign, offset = form[k]
        value = sign * em.plane.rotation[k] + offset
        wraps = round((ec.plane.rotation[k] - value) / 360.0)
        if not _close(ec.plane.rotation[k], value + 360.0 * wraps, tol):
            return None
        out[ce.aliases[key]] = (me.aliases[key], sign, offset + 360.0 * wraps)
    return out


def _shape_follows(em, ec, me, ce, flip, tol):
    """copy alias -> (master alias, sign, 0) for the extent and profile of ec, which is em seen
    with its sketch axes flipped by `flip` (a flipped normal swaps the two sides of the extent)."""
    out = _extent_follows(em.extent, ec.extent, me.aliases, ce.aliases, flip[2] < 0, tol)
    if out is None:
        return None
    mloops, cloops = em.profile.loops, ec.profile.loops
    if len(mloops) != len(cloops):
        return None
    unused = list(range(1, len(mloops)))
    pairs = [(0, 0)]
    for k in range(1, len(cloops)):  # holes may come in any order
        match = next((h for h in unused if _loop_follows(mloops[h], cloops[k], flip, tol) is not None), None)
        if match is None:
            return None
        unused.remove(match)
        pairs.append((match, k))
    for mk, ck in pairs:
        follows = _loop_follows(mloops[mk], cloops[ck], flip, tol)
        if follows is None:
            return None
        for c, key, mc, mkey, sign in follows:
            out[ce.loops[ck][c].aliases[key]] = (me.loops[mk][mc].aliases[mkey], sign, 0.0)
    return out


def _extent_follows(me, ce, maliases, caliases, flipped, tol):
    pairs = [("d1", "d1")] + ([("d2", "d2")] if me.type == "two_sided" else [])
    if flipped and me.type == "one_sided":
        return None  # [0, d] seen from behind is [-d, 0]: not a one-sided extent
    if flipped and me.type == "two_sided":
        pairs = [("d1", "d2"), ("d2", "d1")]
    values = {"d1": me.distance, "d2": me.distance2}
    cvalues = {"d1": ce.distance, "d2": ce.distance2}
    if ce.type != me.type or not all(_close(cvalues[c], values[m], tol) for c, m in pairs):
        return None
    return {caliases[c]: (maliases[m], 1, 0.0) for c, m in pairs}


def _loop_follows(ml, cl, flip, tol):
    """[(copy curve, key, master curve, key, sign)] when loop cl is loop ml with (u, v) -> (du u, dv v),
    else None. A flip that mirrors the sketch reverses the loop to keep it counter-clockwise:
    the copy's curve i is then the master's curve j run backwards (same sweep), ending where
    master curve j starts."""
    du, dv = flip[0], flip[1]
    if ml.is_circle or cl.is_circle:
        if not (ml.is_circle and cl.is_circle):
            return None
        mc, cc = ml.curves[0], cl.curves[0]
        if _close(cc.center[0], du * mc.center[0], tol) and _close(cc.center[1], dv * mc.center[1], tol) \
                and _close(cc.radius, mc.radius, tol):
            return [(0, "cx", 0, "cx", du), (0, "cy", 0, "cy", dv), (0, "r", 0, "r", 1)]
        return None
    n = len(ml.curves)
    if len(cl.curves) != n:
        return None
    for start in range(n):
        out = []
        for i, cc in enumerate(cl.curves):
            j = (i + start) % n if du * dv > 0 else (start - i) % n  # the master curve copy curve i runs along
            end = j if du * dv > 0 else (j - 1) % n  # the master curve that ends where copy curve i ends
            mj, me = ml.curves[j], ml.curves[end]
            if type(mj) is not type(cc) or not (_close(cc.end[0], du * me.end[0], tol)
                                                and _close(cc.end[1], dv * me.end[1], tol)):
                break
            out += [(i, "x", end, "x", du), (i, "y", end, "y", dv)]
            if isinstance(cc, program.Arc):
                if not _close(cc.sweep, mj.sweep, tol):
                    break
                out.append((i, "sweep", j, "sweep", 1))
        else:
            return out
    return None


def _turned_link(m, master, copy, mcells, ccells, axes, tol):
    """The Link when every extrusion of `copy` is `master`'s turned about one of the vertical `axes`."""
    turn = _turn(master, copy, tol)
    if turn is None:
        return None
    for centre in axes.candidates(master, copy, turn, tol):
        link = _turned_about(m, master, copy, mcells, ccells, turn, centre, tol)
        if link is not None:
            return link
    return None


class _TurnAxes:
    """The (x, y) of the vertical axes copies may turn about: the object's (`_rotation_centre`), those other
    copies were found turned about (a star base's casters turn about its spokes' axis), and the vertical line
    through the plane origin a copy shares with its first instance when its turn is a share of the full circle
    among its label's parts (a generated star base draws every spoke on a plane through the column axis and
    turns only its yaw; two parts that only share an origin are no star)."""

    def __init__(self, prog):
        self.known = [_rotation_centre(prog.symmetry)]
        self.counts = collections.Counter(p.label for p in prog.parts)

    def candidates(self, master, copy, turn, tol):
        """The centres to try for `copy` turned by `turn` degrees from `master`, in order."""
        a, b = master.extrusions[0].plane.origin, copy.extrusions[0].plane.origin
        share = 360.0 / self.counts[copy.label]
        if _close(a[0], b[0], tol) and _close(a[1], b[1], tol) and _close(math.remainder(turn, share), 0.0, tol):
            return self.known + [tuple(round(v, CENTRE_DIGITS) + 0.0 for v in a[:2])]
        return self.known

    def found(self, link):
        """Remember the axis a turned copy was found about, for the copies of other labels."""
        if link.centre is not None and link.centre not in self.known:
            self.known.append(link.centre)


def _turned_about(m, master, copy, mcells, ccells, turn, centre, tol):
    """The Link when every extrusion of `copy` is `master`'s turned by `turn` degrees about the vertical axis
    at `centre`."""
    sheet, turn_alias, formulas = mcells[0], "%s_turn" % copy.name, {}
    for em, ec, me, ce in zip(master.extrusions, copy.extrusions, mcells[1], ccells[1]):
        if not _turned(em, ec, turn, centre, tol):
            return None
        rest = _shape_follows(em, ec, me, ce, (1, 1, 1), tol)
        if rest is None:
            return None
        wraps = round((ec.plane.rotation[0] - em.plane.rotation[0] - turn) / 360.0)
        formulas.update(_turn_formulas(sheet, me.aliases, ce.aliases, turn_alias, centre, wraps))
        for key in ("oz", "pitch", "roll"):
            formulas[ce.aliases[key]] = _follow(sheet, me.aliases[key])
        formulas.update({alias: _follow(sheet, *r) for alias, r in rest.items()})
    return Link(m, formulas, turn, centre=centre)


def _follow(sheet, alias, sign=1, offset=0.0):
    """A copy cell's formula: sign * the master's cell + offset."""
    ref = "%s.%s" % (sheet, alias)
    if offset == 0.0:
        return "=" + ("-" if sign < 0 else "") + ref
    if sign < 0:
        return "=%s - %s" % (number_text(offset), ref)
    return "=%s %s %s" % (ref, "+" if offset > 0 else "-", number_text(abs(offset)))


def _turn(master, copy, tol):
    """The yaw difference of the first extrusion pair that differs only by a turn about z, or None."""
    for em, ec in zip(master.extrusions, copy.extrusions):
        (ym, pm, rm), (yc, pc, rc) = em.plane.rotation, ec.plane.rotation
        if not (_close(pm, pc, tol) and _close(rm, rc, tol) and _close(em.plane.origin[2], ec.plane.origin[2], tol)):
            continue
        turn = yc - ym
        if not _close(math.remainder(turn, 360.0), 0.0, tol):
            return turn
    return None


def _turned(em, ec, turn, centre, tol):
    """True when extrusion ec is extrusion em turned by `turn` degrees about the vertical axis at `centre`."""
    (ym, pm, rm), (yc, pc, rc) = em.plane.rotation, ec.plane.rotation
    if not (_close(pm, pc, tol) and _close(rm, rc, tol) and _close(math.remainder(yc - ym - turn, 360.0), 0.0, tol)):
        return False
    x, y = _rotate(em.plane.origin, turn, centre)
    return _close(x, ec.plane.origin[0], tol) and _close(y, ec.plane.origin[1], tol) \
        and _close(em.plane.origin[2], ec.plane.origin[2], tol)


def _rotate(origin, turn, centre):
    c, s = math.cos(math.radians(turn)), math.sin(math.radians(turn))
    dx, dy = origin[0] - centre[0], origin[1] - centre[1]
    return centre[0] + dx * c - dy * s, centre[1] + dx * s + dy * c


def _turn_formulas(master_sheet, ma, ca, turn_alias, centre, yaw_wraps):
    """copy alias -> formula for the origin x, y and yaw of a turned extrusion."""
    ox, oy, yaw = ("%s.%s" % (master_sheet, ma[k]) for k in ("ox", "oy", "yaw"))
    cos, sin = "cos(%s)" % turn_alias, "sin(%s)" % turn_alias
    (cx, dx), (cy, dy) = (_from_centre(ref, c) for ref, c in ((ox, centre[0]), (oy, centre[1])))
    x = "=%s%s * %s - %s * %s" % (cx, dx, cos, dy, sin)
    y = "=%s%s * %s + %s * %s" % (cy, dx, sin, dy, cos)
    wrap = " %+d" % (360 * yaw_wraps) if yaw_wraps else ""
    return {ca["ox"]: x, ca["oy"]: y, ca["yaw"]: "=%s + %s%s" % (yaw, turn_alias, wrap)}


def _from_centre(ref, c):
    """("c + " or "", the cell's offset from c): the texts of one coordinate of a turn about c."""
    if c == 0.0:
        return "", ref
    return "%s + " % number_text(c), "(%s %s %s)" % (ref, "-" if c > 0 else "+", number_text(abs(c)))


def _linked(cells, link, copy, master):
    """The copy's cells with the link's formulas, its turn cell first when it is turned."""
    note = "follows %s" % master.name
    out = [replace(c, formula=link.formulas.get(c.alias), note=note if c.alias in link.formulas else "")
           for c in cells]
    if link.turn is not None:
        out.insert(0, Cell("%s_turn" % copy.name, "turn about the z axis from %s (deg)" % master.name, link.turn, ()))
    return out


# ----------------------------------------------------------------------------- read-back


def assign(data, path, value):
    """Set the field at `path` ("parts[0].extrusions[1].extent.distance") of a program dict."""
    if not isinstance(path, str) or not _PATH.fullmatch(path):
        raise KeyError("malformed field path %r" % (path,))
    tokens = [name if name else int(index) for name, index in _PATH_TOKEN.findall(path)]
    target = data
    for token in tokens[:-1]:
        target = target[token]
    target[tokens[-1]] = value


# ----------------------------------------------------------------------------- contacts
#
# An attachment (see attachments.py) becomes formulas that keep it whatever is edited: a part
# carried along an axis is moved there, by its App::Part's placement, by where its support's
# face is now minus where its own face is now (both expressions of cells), plus the offset; a
# span's end cells become expressions of its supports' faces, and across the span it is moved
# the same way to keep its face or middle on its first support's (attachments.across). Only
# first instances get their own formulas: a copy is moved by the image of its first instance's move.


class Sum:
    """A linear expression of cells: coefficient * "Sheet.alias" terms plus a constant."""

    def __init__(self, terms=None, const=0.0):
        self.terms = {ref: c for ref, c in (terms or {}).items() if abs(c) > 1e-12}
        self.const = float(const)

    def __add__(self, other):
        if not isinstance(other, Sum):
            return Sum(self.terms, self.const + other)
        terms = dict(self.terms)
        for ref, c in other.terms.items():
            terms[ref] = terms.get(ref, 0.0) + c
        return Sum(terms, self.const + other.const)

    def __sub__(self, other):
        return self + (other * -1 if isinstance(other, Sum) else -other)

    def __mul__(self, k):
        return Sum({ref: c * k for ref, c in self.terms.items()}, self.const * k)

    @property
    def is_zero(self):
        return not self.terms and abs(self.const) < 1e-9

    def text(self):
        """The expression as FreeCAD reads it ("Params_leg_0.leg_0_e0_d1 - 17.5"); the constant on the
        nanometre grid, so a fit's float noise reads "- 30", not "- 29.999999923" or "+ 7.7e-08"."""
        out = ""
        for ref, c in self.terms.items():
            size = "" if abs(abs(c) - 1.0) < 1e-12 else number_text(abs(c)) + " * "
            out += ("-" if c < 0 else "") + size + ref if not out else (" - " if c < 0 else " + ") + size + ref
        const = round(self.const, CONSTANT_DIGITS) + 0.0
        if not out:
            return number_text(const)
        if const:
            out += (" - " if const < 0 else " + ") + number_text(abs(const))
        return out


def _ref(sheet, alias):
    return "%s.%s" % (sheet, alias)


def _extent_ends(ext, aliases, sheet):
    """(low, high) of an extrusion's span along its normal, as Sums of its extent cells."""
    d1 = Sum({_ref(sheet, aliases["d1"]): 1})
    if ext.extent.type == "one_sided":
        return Sum(), d1
    if ext.extent.type == "symmetric":
        return d1 * -1, d1
    return Sum({_ref(sheet, aliases["d2"]): -1}), d1


def _axis_column(ext, axis):
    """(sketch column 0 u / 1 v / 2 normal, sign) lying along world `axis`, or None."""
    m = ext.plane.matrix
    for col in range(3):
        if abs(abs(m[axis][col]) - 1.0) <= 1e-9:
            return col, (1 if m[axis][col] > 0 else -1)
    return None


def _extrusion_face(ext, cells, sheet, axis, side):
    """(where, Sum or None): the extrusion's face `side` along world `axis`, and its expression of the
    extrusion's cells when the face is a cell's (not an arc bulging past its end points)."""
    value = side * max(side * c[axis] for c in program.extrusion_corners(ext))
    found = _axis_column(ext, axis)
    if found is None:
        return value, None
    col, sign = found
    origin = Sum({_ref(sheet, cells.aliases["ox oy oz".split()[axis]]): 1})
    if col == 2:
        low, high = _extent_ends(ext, cells.aliases, sheet)
        return value, origin + (high if side * sign > 0 else low) * sign
    outer, loop = ext.profile.outer, cells.loops[0]
    if outer.is_circle:
        names = loop[0].aliases
        return value, origin + Sum({_ref(sheet, names["c" + "xy"[col]]): sign, _ref(sheet, names["r"]): side})
    k = max(range(len(outer.curves)), key=lambda n: (side * sign * outer.curves[n].end[col], -n))
    if abs(ext.plane.origin[axis] + sign * outer.curves[k].end[col] - value) > 1e-6:
        return value, None
    return value, origin + Sum({_ref(sheet, loop[k].aliases["xy"[col]]): sign})


def face_sum(part, cells, sheet, axis, side):
    """(where, Sum or None): the part's face `side` (-1 low, +1 high) along world `axis`, from its cells."""
    best = None
    for ext, ec in zip(part.extrusions, cells):
        if ext.operation != "cut":
            found = _extrusion_face(ext, ec, sheet, axis, side)
            if best is None or side * (found[0] - best[0]) > 1e-9:
                best = found
    return best


class _Contacts:
    """The formulas of a program's attachments over the cells `plan` laid out."""

    def __init__(self, prog, sheets, own, linked, attached, rectangles):
        self.prog, self.sheets, self.own, self.linked = prog, sheets, own, linked
        self.index = {p.name: i for i, p in enumerate(prog.parts)}
        self.index[attachments.FLOOR] = None
        self.driven, self.unbound = {}, []
        self.rectangles = frozenset(rectangles)  # the cells that follow a rectangle's corners
        self.formulas, self.notes = dict(rectangles), dict.fromkeys(rectangles, RECTANGLE_NOTE)
        self._shifts = {}
        for a in attached:
            i = self.index[a.part]
            if i in linked:
                continue  # a copy moves with its first instance
            self.driven[(i, a.axis_index)] = a
        self.across = {(self.index[h.part], h.axis): h for h in attachments.across(prog, attached)
                       if self.index[h.part] not in linked}

    def face(self, i, axis, side):
        return face_sum(self.prog.parts[i], self.own[i], self.sheets[i], axis, side)

    def world_face(self, i, axis, side):
        """Sum of where part i's face is in the world now (its cells plus its move), or None."""
        if i is None:
            return Sum()  # the floor
        _, local = self.face(i, axis, side)
        shift = self.shift(i, axis)
        return None if local is None or shift is None else local + shift

    def level(self, i, axis, side, world=False):
        """Sum of part i's face `side` along `axis`, or of its middle for side 0 (`world`: plus its
        move), or None when a face is no Sum."""
        faces = [self.world_face(i, axis, s) if world else self.face(i, axis, s)[1]
                 for s in ((-1, 1) if side == 0 else (side,))]
        if any(f is None for f in faces):
            return None
        return faces[0] if len(faces) == 1 else (faces[0] + faces[1]) * 0.5

    def shift(self, i, axis):
        """Sum of how far part i is moved along `axis`, or None when that is no Sum (a turned copy)."""
        key = (i, axis)
        if key not in self._shifts:
            self._shifts[key] = Sum()  # a cycle reads no move (attachments.validate rules cycles out)
            self._shifts[key] = self._shift(i, axis)
        return self._shifts[key]

    def _shift(self, i, axis):
        if i in self.linked:
            link = self.linked[i]
            master = self.shift(link.master, axis)
            if link.turn is not None:
                return master if axis == 2 else (None if master is None or not master.is_zero else Sum())
            return None if master is None else master * link.signs[axis]
        a = self.driven.get((i, axis))
        if a is None:
            h = self.across.get((i, axis))
            return Sum() if h is None else self._kept_on(i, axis, self.index[h.support], (h.side, h.side), h.offset,
                                                          "%s across its span on %s" % (h.part, h.support))
        if a.kind == "spans":
            return Sum()
        sides = (attachments.FACES[a.on[0].face][1], attachments.FACES[a.face][1])
        return self._kept_on(i, axis, self.index[a.on[0].part], sides, a.offset[0],
                             "%s %s %s" % (a.part, a.kind, a.on[0].part))

    def _kept_on(self, i, axis, support, sides, offset, what):
        """Sum of the move that puts part i's level sides[1] at its support's level sides[0] plus `offset`."""
        there, here = self.level(support, axis, sides[0], world=True), self.level(i, axis, sides[1])
        if there is None or here is None:
            self.unbound.append("%s: a face is no expression of cells" % what)
            return Sum()
        return there + offset - here

    def flatten(self):
        """Keep every face an attachment meets flat: the other end points at that face follow the
        one the face's expression reads (else an edit of one of them would tilt it off its support)."""
        for (i, axis), a in list(self.driven.items()):
            faces = [(self.index[s.part], s.face) for s in a.on]
            if a.kind != "spans":
                faces.append((i, a.face))
            for part, face in faces:
                if part is not None and part not in self.linked:
                    self._flatten(part, axis, attachments.FACES[face][1], "keeps %s's %s face flat"
                                  % (self.prog.parts[part].name, face))

    def _flatten(self, i, axis, side, note):
        part, sheet = self.prog.parts[i], self.sheets[i]
        end = self.face(i, axis, side)[0]
        for ext, cells in zip(part.extrusions, self.own[i]):
            found = _axis_column(ext, axis)
            if ext.operation == "cut" or found is None or found[0] == 2 or ext.profile.outer.is_circle \
                    or abs(_extrusion_face(ext, cells, sheet, axis, side)[0] - end) > 1e-6:
                continue
            col, sign = found
            curves, loop = ext.profile.outer.curves, cells.loops[0]
            at = [k for k, c in enumerate(curves)
                  if abs(ext.plane.origin[axis] + sign * c.end[col] - end) <= 1e-6]
            if not at:
                continue  # an arc bulges past its end points: the face is no cell's
            first = next(loop[k].aliases["xy"[col]] for k in at  # a rectangle's face: its corner's cell
                         if (i, loop[k].aliases["xy"[col]]) not in self.rectangles)
            for k in at:
                alias = loop[k].aliases["xy"[col]]
                if alias != first and (i, alias) not in self.formulas:
                    self.formulas[(i, alias)] = "=" + _ref(sheet, first)
                    self.notes[(i, alias)] = note

    def spans(self):
        for (i, axis), a in self.driven.items():
            if a.kind != "spans":
                continue
            ends = [self.world_face(self.index[s.part], axis, attachments.FACES[s.face][1]) for s in a.on]
            if any(e is None for e in ends):
                self.unbound.append("%s spans %s: a face is no expression of cells" % (a.part, " and ".join(a.supports)))
                continue
            low, high = ends[0] + a.offset[0], ends[1] + a.offset[1]
            note = "spans %s to %s" % a.supports
            if not self._stretch(i, axis, low, high, note):
                self.unbound.append("%s spans %s: its ends are no cells along %s" % (a.part, " and ".join(a.supports),
                                                                                      attachments.AXES[axis]))

    def _stretch(self, i, axis, low, high, note):
        """Bind part i's end cells along `axis` to the Sums `low` and `high`; False when none can be."""
        part, sheet = self.prog.parts[i], self.sheets[i]
        ends = {side: self.face(i, axis, side)[0] for side in (-1, 1)}
        bound = False
        for ext, cells in zip(part.extrusions, self.own[i]):
            found = _axis_column(ext, axis)
            if ext.operation == "cut" or found is None:
                continue
            at = {side: abs(_extrusion_face(ext, cells, sheet, axis, side)[0] - ends[side]) <= 1e-6 for side in (-1, 1)}
            targets = {-1: low if at[-1] else None, 1: high if at[1] else None}
            set_cells = _normal_ends if found[0] == 2 else _profile_ends
            formulas = set_cells(ext, cells, sheet, axis, found, targets)
            for alias, expr in formulas.items():
                self.formulas[(i, alias)] = "=" + expr.text()
                self.notes[(i, alias)] = note
                bound = True
        return bound


def _normal_ends(ext, cells, sheet, axis, found, targets):
    """alias -> Sum for the origin/extent cells that put the extrusion's ends along its normal at `targets`."""
    _, sign = found
    a = cells.aliases
    o_key = "ox oy oz".split()[axis]
    o = Sum({_ref(sheet, a[o_key]): 1})
    built = {side: side * max(side * c[axis] for c in program.extrusion_corners(ext)) for side in (-1, 1)}
    low, high = (targets[s] if targets[s] is not None else Sum(const=built[s]) for s in (-1, 1))
    if targets[-1] is None and targets[1] is None:
        return {}
    kind = ext.extent.type
    if kind == "symmetric":
        return {a[o_key]: (low + high) * 0.5, a["d1"]: (high - low) * 0.5}
    near_side, far_side = (-1, 1) if sign > 0 else (1, -1)  # the end at the origin's side, the other
    near, far = (low, high) if sign > 0 else (high, low)
    out = {}
    if kind == "one_sided":
        if targets[near_side] is not None:
            out[a[o_key]] = near
        out[a["d1"]] = (far - o) * sign
        return out
    if targets[far_side] is not None:
        out[a["d1"]] = (far - o) * sign
    if targets[near_side] is not None:
        out[a["d2"]] = (o - near) * sign
    return out


def _profile_ends(ext, cells, sheet, axis, found, targets):
    """alias -> Sum for the profile cells at the extrusion's ends along sketch axis `found`."""
    col, sign = found
    o = Sum({_ref(sheet, cells.aliases["ox oy oz".split()[axis]]): 1})
    outer, loop = ext.profile.outer, cells.loops[0]
    if outer.is_circle:
        if targets[-1] is None or targets[1] is None:
            return {}
        names = loop[0].aliases
        return {names["c" + "xy"[col]]: ((targets[-1] + targets[1]) * 0.5 - o) * sign,
                names["r"]: (targets[1] - targets[-1]) * 0.5}
    out = {}
    for side, target in targets.items():
        if target is None:
            continue
        extreme = max(side * sign * c.end[col] for c in outer.curves)
        for k, curve in enumerate(outer.curves):
            if abs(side * sign * curve.end[col] - extreme) <= 1e-6:
                out[loop[k].aliases["xy"[col]]] = (target - o) * sign
    return out
