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
Cells hold unscaled program numbers; every length expression multiplies by the
model sheet's ``scale``.

Repeated parts (same label, same structure) are linked: a copy's cell becomes a
formula of the first instance's cell when the values say so: equal, negated
(mirrored), or the origin turned about the z axis with the yaw turned alike
(spokes 72 degrees apart; the angle sits in the copy's ``<part>_turn`` cell).
"""

import math
import re
from dataclasses import dataclass, replace
from typing import Optional

from . import program

MODEL_SHEET = "Params_model"
SCALE_ALIAS = "scale"
SHEET_PREFIX = "Params_"
LINK_TOL = 1e-6  # relative (to max(1, |value|)) tolerance for detecting linked values
FIRST_ROW = 2  # row 1 holds the column headers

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

    @property
    def model_cells(self):
        return (Cell(SCALE_ALIAS, "scale (multiplies every length)", 1.0, (), row=FIRST_ROW),)

    def ref(self, part_index, alias):
        return "%s.%s" % (self.parts[part_index].sheet, alias)

    def length(self, part_index, alias, factor=1):
        """Expression of a length cell in mm, times the model scale (and `factor`)."""
        term = "%s * %s.%s" % (self.ref(part_index, alias), self.model_sheet, SCALE_ALIAS)
        if factor == 1:
            return term
        if factor == -1:
            return "-" + term
        return "%s * %s" % (number_text(factor), term)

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


def plan(prog, sheet_names=None, model_sheet=MODEL_SHEET, tol=LINK_TOL):
    """The cells of every part, copies linked to their first instance.

    `sheet_names` maps part names to the spreadsheet object names FreeCAD gave
    (it renames on clashes); missing entries default to ``Params_<part>``.
    """
    sheet_names = sheet_names or {}
    masters = _masters(prog)
    centre = _rotation_centre(prog.symmetry)
    parts = []
    for i, part in enumerate(prog.parts):
        cells, extrusions = _part_cells(i, part)
        sheet = sheet_names.get(part.name, sheet_name(part.name))
        master = None
        if i in masters:
            m = masters[i]
            master = prog.parts[m].name
            cells = _linked(cells, extrusions, parts[m], prog.parts[m], part, centre, tol)
        cells = tuple(replace(c, row=FIRST_ROW + k) for k, c in enumerate(cells))
        parts.append(PartSheet(part.name, sheet, cells, extrusions, master))
    aliases = [c.alias for p in parts for c in p.cells]
    bad = [a for a in aliases if not is_safe_alias(a)]
    if bad:
        raise ValueError("planned aliases FreeCAD would reject: %s" % ", ".join(bad[:5]))
    return Plan(model_sheet, tuple(parts))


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


# ----------------------------------------------------------------------------- links between copies


def structure_key(part):
    """Parts with the same label and key can share cells: same operations, extents, curve kinds."""
    return (part.label, tuple(
        (e.operation, e.extent.type, tuple(tuple(_curve_kind(c) for c in loop.curves) for loop in e.profile.loops))
        for e in part.extrusions))


def _masters(prog):
    """copy part index -> index of the first part with the same structure key."""
    first, out = {}, {}
    for i, part in enumerate(prog.parts):
        key = structure_key(part)
        if key in first:
            out[i] = first[key]
        else:
            first[key] = i
    return out


def _rotation_centre(symmetry):
    """The z axis the copies turn about: the program's rotational axis when vertical, else the origin."""
    if symmetry.type == "rotational" and abs(abs(symmetry.vector[2]) - 1.0) < 1e-9:
        return (symmetry.origin[0], symmetry.origin[1])
    return (0.0, 0.0)


def _close(a, b, tol):
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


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
    if centre == (0.0, 0.0):
        x = "=%s * %s - %s * %s" % (ox, cos, oy, sin)
        y = "=%s * %s + %s * %s" % (ox, sin, oy, cos)
    else:
        cx, cy = (number_text(v) for v in centre)
        x = "=%s + (%s - %s) * %s - (%s - %s) * %s" % (cx, ox, cx, cos, oy, cy, sin)
        y = "=%s + (%s - %s) * %s + (%s - %s) * %s" % (cy, ox, cx, sin, oy, cy, cos)
    wrap = " %+d" % (360 * yaw_wraps) if yaw_wraps else ""
    return {ca["ox"]: x, ca["oy"]: y, ca["yaw"]: "=%s + %s%s" % (yaw, turn_alias, wrap)}


def _linked(cells, extrusions, master_sheet, master, copy, centre, tol):
    """The copy's cells with link formulas wherever its values follow the master's."""
    formulas = {}
    turn = _turn(master, copy, tol)
    turn_alias = "%s_turn" % copy.name
    if turn is not None:
        for em, ec, mcells, ccells in zip(master.extrusions, copy.extrusions, master_sheet.extrusions, extrusions):
            if _turned(em, ec, turn, centre, tol):
                wraps = round((ec.plane.rotation[0] - em.plane.rotation[0] - turn) / 360.0)
                formulas.update(_turn_formulas(master_sheet.sheet, mcells.aliases, ccells.aliases, turn_alias,
                                               centre, wraps))
    out = []
    for mc, cc in zip(master_sheet.cells, cells):  # same structure: the same cells in the same order
        formula = formulas.get(cc.alias)
        if formula is None:
            ref = "%s.%s" % (master_sheet.sheet, mc.alias)
            if _close(cc.value, mc.value, tol):
                formula = "=" + ref
            elif _close(cc.value, -mc.value, tol) and not _close(mc.value, 0.0, tol):
                formula = "=-" + ref
        out.append(replace(cc, formula=formula))
    if formulas:
        out.insert(0, Cell(turn_alias, "turn about the z axis from %s (deg)" % master.name, turn, ()))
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
