"""Programs <-> the official Img2CAD / DeepCAD row representation.

Each part is a list of 17-column rows [command, 16 arguments], unused slots -1:

    Line   [0, x, y, -1, ...]                   end point
    Arc    [1, x, y, alpha, f, -1, ...]         end point, sweep in degrees, f 1 = counter-clockwise
    Circle [2, x, y, -1, -1, r, -1, ...]        centre, radius (a whole loop)
    EOS 3, SOL 4 (start of a loop)
    Ext    [5, -1 x5, theta, phi, gamma, px, py, pz, s, e1, e2, b, u]
           plane angles in radians (R = Rz(phi)·Ry(theta)·Rz(gamma), columns x, y, normal),
           plane origin, s = 1 (ignored), extents, b 0 NewBody 1 Join 2 Cut (3 Intersect is
           rejected), u 0 OneSide 1 Symmetric 2 TwoSides.

A curve stores only its end; the first curve of a loop starts at the loop's last end.
Sketch coordinates are relative to the plane origin, in the official units.

Frames. Official: y-up, the object scaled so its largest side is 0.75 units; we assume
its front faces +z. Ours: z-up millimetres, front -Y, origin at the footprint centre on
the floor. So (X, Y, Z)_ours = (x, -z, y)_theirs, a proper rotation, plus a uniform scale
(mm per unit) and a translation. Export puts the centre of the bounding box at their
origin and returns that Normalisation; import undoes a Normalisation exactly when it has
one, else rescales to a real size, re-centres on the footprint and puts the floor at z = 0.

Part keys are "<label with spaces> <instance + 1>" ("leg 1", "arm support 2"), kept in
natural order ("leg 2" before "leg 10"). Unlike the official code, operations and extent
types are kept, a cut stays a cut of its own part, and loops are made counter-clockwise.

Standard library only.
"""

import math
import numbers
import re
from dataclasses import dataclass

from . import frames, planar, program
from .program import Arc, Circle, Extent, Extrusion, Line, Loop, Part, Plane, Profile, Program, ProgramError, Symmetry

LINE, ARC, CIRCLE, EOS, SOL, EXT = range(6)
COMMAND_NAMES = ("Line", "Arc", "Circle", "EOS", "SOL", "Ext")
N_COLUMNS = 17
PAD = -1.0
NORMALISED_SIZE = 0.75  # official units of the largest side of an object
DEFAULT_SIZE_MM = {"chair": 900.0, "table": 750.0, "storagefurniture": 1200.0}
OPERATION_CODES = ("new", "join", "cut")  # index = b; 3 (Intersect) has no equivalent
EXTENT_CODES = ("one_sided", "symmetric", "two_sided")  # index = u
MAX_ROWS = 4 * program.MAX_CURVES_TOTAL + program.MAX_PARTS * program.MAX_EXTRUSIONS_PER_PART
MAX_VALUE = 1.0e6  # official units; anything larger is not furniture and would overflow

THEIRS_FROM_OURS = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))  # (x, y, z) = (X, Z, -Y)
OURS_FROM_THEIRS = frames.transpose(THEIRS_FROM_OURS)

_PROVISIONAL_MM_PER_UNIT = 1000.0  # import scale before the real size is known
_KEY = re.compile(r"(.+?)\s+([0-9]{1,6})\Z")


@dataclass(frozen=True)
class Normalisation:
    """Where a program sits in the official frame:
    p_theirs = THEIRS_FROM_OURS · (p_ours - origin) / mm_per_unit."""

    mm_per_unit: float
    origin: tuple  # our point (mm) at their origin: the centre of the bounding box
    symmetry: Symmetry = Symmetry()  # the program's symmetry in the official frame


def part_key(part):
    """The official dataset name of a part: leg_0 -> "leg 1", arm_support_1 -> "arm support 2"."""
    return "%s %d" % (part.label.replace("_", " "), part.instance + 1)


# ----------------------------------------------------------------------------- plane angles


def polar_frame(theta, phi, gamma):
    """The official sketch frame Rz(phi)·Ry(theta)·Rz(gamma) (radians): columns x, y, normal."""
    d = math.degrees
    return frames.matmul(frames.rot_z(d(phi)), frames.matmul(frames.rot_y(d(theta)), frames.rot_z(d(gamma))))


def polar_angles(m):
    """(theta, phi, gamma) in radians with polar_frame(theta, phi, gamma) == m; phi = 0 when the
    normal is vertical (the in-plane turn then sits in gamma)."""
    n, x = frames.column(m, 2), frames.column(m, 0)
    sin_theta = math.hypot(n[0], n[1])
    theta = math.atan2(sin_theta, n[2])
    phi = math.atan2(n[1], n[0]) if sin_theta > 1e-12 else 0.0
    ref = polar_frame(theta, phi, 0.0)
    gamma = math.atan2(frames.dot(x, frames.column(ref, 1)), frames.dot(x, frames.column(ref, 0)))
    return theta, phi, gamma


# ----------------------------------------------------------------------------- program -> rows


def to_rows(prog):
    """(rows per part key in natural order, Normalisation) of a valid program."""
    program.validate(prog)
    lo, hi = program.bounding_box(prog)
    mm_per_unit = max(hi[i] - lo[i] for i in range(3)) / NORMALISED_SIZE
    origin = tuple((lo[i] + hi[i]) / 2.0 for i in range(3))
    sym = prog.symmetry
    if sym.type != "none":
        sym = Symmetry(sym.type, _point_to_theirs(sym.origin, origin, mm_per_unit),
                       frames.apply(THEIRS_FROM_OURS, sym.vector), sym.order)
    norm = Normalisation(mm_per_unit, origin, sym)
    rows = {}
    for part in sorted(prog.parts, key=lambda p: (p.label, p.instance)):
        rows[part_key(part)] = [row for e in part.extrusions for row in _extrusion_rows(e, norm)]
    return rows, norm


def part_boxes(part, norm):
    """The part's boxes in the official frame (cuts ignored, arcs sampled):
    oriented (12 floats: centre, size, x axis, y axis; axes of its first sketch plane, so the
    box's z is the extrusion normal) and axis-aligned (6 floats: centre, size)."""
    corners = [_point_to_theirs(c, norm.origin, norm.mm_per_unit)
               for e in part.extrusions if e.operation != "cut" for c in program.extrusion_corners(e)]
    frame = frames.matmul(THEIRS_FROM_OURS, part.extrusions[0].plane.matrix)
    axes = [frames.column(frame, j) for j in range(3)]
    lo = [min(frames.dot(p, a) for p in corners) for a in axes]
    hi = [max(frames.dot(p, a) for p in corners) for a in axes]
    centre = tuple(sum(axes[j][i] * (lo[j] + hi[j]) / 2.0 for j in range(3)) for i in range(3))
    oriented = list(centre) + [hi[j] - lo[j] for j in range(3)] + list(axes[0]) + list(axes[1])
    box_lo = [min(p[i] for p in corners) for i in range(3)]
    box_hi = [max(p[i] for p in corners) for i in range(3)]
    aligned = [(box_lo[i] + box_hi[i]) / 2.0 for i in range(3)] + [box_hi[i] - box_lo[i] for i in range(3)]
    return oriented, aligned


def _point_to_theirs(p, origin, mm_per_unit):
    return frames.apply(THEIRS_FROM_OURS, tuple((p[i] - origin[i]) / mm_per_unit for i in range(3)))


def _row(command, values=()):
    return [float(command)] + [float(v) for v in values] + [PAD] * (16 - len(values))


def _extrusion_rows(ext, norm):
    s = norm.mm_per_unit
    rows = []
    for loop in ext.profile.loops:
        rows.append(_row(SOL))
        for c in loop.curves:
            if isinstance(c, Line):
                rows.append(_row(LINE, (c.end[0] / s, c.end[1] / s)))
            elif isinstance(c, Arc):
                rows.append(_row(ARC, (c.end[0] / s, c.end[1] / s, abs(c.sweep), 1.0 if c.sweep > 0 else 0.0)))
            else:
                rows.append(_row(CIRCLE, (c.center[0] / s, c.center[1] / s, PAD, PAD, c.radius / s)))
    angles = polar_angles(frames.matmul(THEIRS_FROM_OURS, ext.plane.matrix))
    origin = _point_to_theirs(ext.plane.origin, norm.origin, s)
    e2 = ext.extent.distance2 / s if ext.extent.type == "two_sided" else 0.0
    args = (PAD,) * 5 + angles + origin + (1.0, ext.extent.distance / s, e2,
                                           OPERATION_CODES.index(ext.operation), EXTENT_CODES.index(ext.extent.type))
    rows.append(_row(EXT, args))
    return rows


# ----------------------------------------------------------------------------- rows -> program


def from_rows(rows, category, size_mm=None, normalisation=None):
    """A valid Program from rows per part key ("leg 1": [[17 numbers], ...]).

    With `normalisation` (what `to_rows` returned) and no `size_mm`, this is the exact
    inverse of `to_rows`: scale, position and symmetry come back. Otherwise the object is
    rescaled so its largest side is `size_mm` (default: the category's typical size),
    re-centred on its footprint and put on the floor (z = 0); the official files carry no
    symmetry, so it is 'none' unless `normalisation` has one. Raises ProgramError naming
    the part key and the row."""
    if category not in program.CATEGORIES:
        raise ProgramError("category", "unknown category %r (expected one of: %s)"
                           % (category, ", ".join(program.CATEGORIES)))
    if size_mm is not None and not (isinstance(size_mm, numbers.Real) and math.isfinite(size_mm) and size_mm > 0):
        raise ProgramError("size", "must be a positive number of millimetres, got %r" % (size_mm,))
    if normalisation is not None and not (math.isfinite(normalisation.mm_per_unit) and normalisation.mm_per_unit > 0):
        raise ProgramError("normalisation.mm_per_unit", "must be a positive number, got %r" % (normalisation.mm_per_unit,))
    keys = _sorted_keys(rows, category)
    total = sum(_row_count(key, rows[key]) for key, _, _ in keys)
    if total > MAX_ROWS:
        raise ProgramError("rows", "%d rows in all, the limit is %d" % (total, MAX_ROWS))
    factor = normalisation.mm_per_unit if normalisation is not None else _PROVISIONAL_MM_PER_UNIT
    parts = tuple(Part(label, instance, _extrusions(key, rows[key], factor)) for key, label, instance in keys)
    symmetry = Symmetry()
    if normalisation is not None and normalisation.symmetry.type != "none":
        s = normalisation.symmetry
        symmetry = Symmetry(s.type, frames.apply(OURS_FROM_THEIRS, tuple(v * factor for v in s.origin)),
                            frames.apply(OURS_FROM_THEIRS, s.vector), s.order)
    prog = Program(category, parts, symmetry)
    try:
        program.validate(prog)
        if normalisation is not None and size_mm is None:
            prog = program.transformed(prog, translation=normalisation.origin)
        else:
            prog = _resized(prog, size_mm or DEFAULT_SIZE_MM[category])
        return program.from_dict(program.to_dict(prog))  # every check a saved file will meet on loading
    except ProgramError as e:
        raise _name_part(e, [key for key, _, _ in keys]) from None


def _resized(prog, size_mm):
    """The program scaled so its largest side is size_mm, centred on its footprint, floor at z = 0."""
    lo, hi = program.bounding_box(prog)
    k = size_mm / max(hi[i] - lo[i] for i in range(3))
    shift = (-(lo[0] + hi[0]) / 2.0 * k, -(lo[1] + hi[1]) / 2.0 * k, -lo[2] * k)
    return program.transformed(program.scaled(prog, k), translation=shift)


def _sorted_keys(rows, category):
    """[(key, label, instance)] in natural order; rejects malformed keys and unknown labels."""
    if not isinstance(rows, dict) or not rows:
        raise ProgramError("rows", "expected a non-empty mapping of part keys to rows")
    if len(rows) > program.MAX_PARTS:
        raise ProgramError("rows", "%d parts, the limit is %d" % (len(rows), program.MAX_PARTS))
    seen, out = {}, []
    for key in rows:
        m = _KEY.match(key.strip()) if isinstance(key, str) else None
        if m is None:
            raise ProgramError(_where(key), "expected a key '<label> <number>' such as 'leg 1'")
        label, number = "_".join(m.group(1).lower().split()), int(m.group(2))
        if label not in program.VOCABULARY[category]:
            raise ProgramError(_where(key), "unknown label %r for category %s (known: %s)"
                               % (label, category, ", ".join(program.VOCABULARY[category])))
        if not 1 <= number <= program.MAX_PARTS:
            raise ProgramError(_where(key), "part number must be from 1 to %d" % program.MAX_PARTS)
        if (label, number) in seen:
            raise ProgramError(_where(key), "the same part as %r" % seen[(label, number)])
        seen[(label, number)] = key
        out.append((key, label, number - 1))
    return sorted(out, key=lambda k: (k[1], k[2]))


def _row_count(key, part_rows):
    if isinstance(part_rows, (str, bytes, dict)) or not hasattr(part_rows, "__len__"):
        raise ProgramError(_where(key), "rows must be a list of rows, got %s" % type(part_rows).__name__)
    return len(part_rows)


def _where(key, row=None):
    return "part %r" % (key,) if row is None else "part %r row %d" % (key, row)


def _name_part(error, keys):
    """A ProgramError about parts[i] reworded to name the part key the user knows."""
    m = re.match(r"parts\[(\d+)\]", error.path)
    if not m:
        return error
    rest = error.path[m.end():]
    return ProgramError(_where(keys[int(m.group(1))]) + (" " + rest.lstrip(".") if rest else ""), error.reason)


def _check_row(key, i, row):
    """(command, 16 arguments) of a well-formed row."""
    try:
        width = len(row)
    except TypeError:
        width = None
    if width != N_COLUMNS or isinstance(row, (str, bytes)):
        raise ProgramError(_where(key, i), "expected %d columns, got %s" % (N_COLUMNS, width))
    values = []
    for j, v in enumerate(row):
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise ProgramError(_where(key, i), "column %d is not a number (%r)" % (j, v))
        v = float(v)
        if not math.isfinite(v) or abs(v) > MAX_VALUE:
            raise ProgramError(_where(key, i), "column %d is %r (values must be finite, |v| <= %g)" % (j, v, MAX_VALUE))
        values.append(v)
    if values[0] not in (LINE, ARC, CIRCLE, EOS, SOL, EXT):
        raise ProgramError(_where(key, i), "unknown command id %g (%s)" % (
            values[0], ", ".join("%s %d" % (name, k) for k, name in enumerate(COMMAND_NAMES))))
    return int(values[0]), values[1:]


def _extrusions(key, rows, factor):
    """A part's rows as Extrusions: (SOL curves...)+ Ext, repeated; EOS ends the list."""
    if len(rows) == 0:
        raise ProgramError(_where(key), "has no rows")
    extrusions, loops, loop, loop_row, first_loop_row = [], [], None, None, None
    for i, row in enumerate(rows):
        command, a = _check_row(key, i, row)
        if command == EOS:
            for j in range(i + 1, len(rows)):
                if _check_row(key, j, rows[j])[0] != EOS:
                    raise ProgramError(_where(key, j), "rows after EOS (only EOS padding may follow it)")
            break
        if command in (SOL, EXT) and loop is not None and not loop:
            raise ProgramError(_where(key, loop_row), "SOL starts a loop with no curves")
        if command == SOL:
            loop, loop_row = [], i
            first_loop_row = i if not loops else first_loop_row
            loops.append(loop)
        elif command == EXT:
            if not loops:
                raise ProgramError(_where(key, i), "Ext without a SOL loop before it")
            extrusions.append(_extrusion(key, i, a, loops, factor, first=not extrusions))
            loops, loop = [], None
        else:
            if loop is None:
                raise ProgramError(_where(key, i), "%s before a SOL" % COMMAND_NAMES[command])
            if loop and (command == CIRCLE or isinstance(loop[0], Circle)):
                raise ProgramError(_where(key, i), "a circle must be the only curve of its loop")
            loop.append(_curve(key, i, command, a, factor))
    if loops:
        raise ProgramError(_where(key, first_loop_row), "the loops from here on have no Ext row")
    if not extrusions:
        raise ProgramError(_where(key), "has no Ext row")
    return tuple(extrusions)


def _curve(key, i, command, a, factor):
    end = (a[0] * factor, a[1] * factor)
    if command == LINE:
        return Line(end)
    if command == CIRCLE:
        return Circle(end, a[4] * factor)
    alpha, flag = a[2], a[3]
    if flag not in (0.0, 1.0):
        raise ProgramError(_where(key, i), "arc flag f must be 0 (clockwise) or 1 (counter-clockwise), got %g" % flag)
    return Arc(end, alpha if flag == 1.0 else -alpha)


def _extrusion(key, i, a, loops, factor, first):
    theta, phi, gamma, px, py, pz, _scale, e1, e2, b, u = a[5:16]
    if b == 3:
        raise ProgramError(_where(key, i), "Intersect (b = 3) is not supported: programs only add and cut material")
    if b not in (0.0, 1.0, 2.0):
        raise ProgramError(_where(key, i), "unknown operation b = %g (0 NewBody, 1 Join, 2 Cut)" % b)
    if u not in (0.0, 1.0, 2.0):
        raise ProgramError(_where(key, i), "unknown extent type u = %g (0 OneSide, 1 Symmetric, 2 TwoSides)" % u)
    operation = OPERATION_CODES[int(b)]
    if first and operation == "cut":
        raise ProgramError(_where(key, i), "a part cannot start with a Cut: its first extrusion must add material")
    operation = "new" if first else ("join" if operation == "new" else operation)
    matrix = frames.matmul(OURS_FROM_THEIRS, polar_frame(theta, phi, gamma))
    offset, extent = _extent(EXTENT_CODES[int(u)], e1 * factor, e2 * factor)
    origin = frames.apply(OURS_FROM_THEIRS, (px * factor, py * factor, pz * factor))
    normal = frames.column(matrix, 2)
    origin = tuple(origin[k] + offset * normal[k] for k in range(3))
    ccw = [_counter_clockwise(_loop(curves)) for curves in loops]
    return Extrusion(Plane(origin, frames.matrix_ypr(matrix)), Profile(ccw[0], tuple(ccw[1:])), extent, operation)


def _extent(kind, e1, e2):
    """(plane offset along the normal, Extent) covering what the official builder covers,
    also for the negative distances some data holds."""
    if kind == "symmetric":
        return 0.0, Extent("symmetric", abs(e1))
    lo, hi = min(0.0, e1), max(0.0, e1)
    if kind == "two_sided":
        lo, hi = min(lo, -e2), max(hi, -e2)
        if lo < 0.0 < hi:
            return 0.0, Extent("two_sided", hi, -lo)
    return lo, Extent("one_sided", hi - lo)


def _loop(curves):
    if isinstance(curves[0], Circle):
        return Loop(None, tuple(curves))
    return Loop(curves[-1].end, tuple(curves))


def _counter_clockwise(loop):
    """The loop, reversed when it runs clockwise (the official data does not promise CCW).
    Degenerate loops are left for validation to name."""
    if loop.is_circle or not _measurable(loop):
        return loop
    if planar.signed_area(loop.polygon()) >= 0:
        return loop
    points = [loop.start] + [c.end for c in loop.curves]
    curves = tuple(Arc(points[j], -c.sweep) if isinstance(c, Arc) else Line(points[j])
                   for j, c in reversed(list(enumerate(loop.curves))))
    return Loop(points[-1], curves)


def _measurable(loop):
    for start, c in loop.segments():
        if math.hypot(c.end[0] - start[0], c.end[1] - start[1]) < program.MIN_LENGTH:
            return False
        if isinstance(c, Arc) and not program.MIN_SWEEP <= abs(c.sweep) <= program.MAX_ANGLE - program.MIN_SWEEP:
            return False
    return True
