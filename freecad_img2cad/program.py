"""The CAD program: the one object every stage of Img2CAD produces or consumes.

Standard library only, so FreeCAD's Python and the inference venv share it.
A program is a list of semantic parts (label + instance); each part is a list
of extrusions; each extrusion is a sketch plane, a profile (one outer loop and
optional holes, every loop counter-clockwise), an extent and an operation.
Frame: z-up, millimetres, origin at the centre of the footprint, front faces -Y.

`loads`/`load` parse *and* validate; every rejection is a `ProgramError` whose
message starts with the path of the offending field (``parts[3].extrusions[0]…``).
Hostile input (duplicate keys, huge numbers, NaN, programs too big to build, features
too thin for a CAD kernel) is refused the same way; docs/program-format.md lists the rules.
"""

import dataclasses
import json
import math
import os
import reprlib
from dataclasses import dataclass, field
from typing import Optional, Union

from . import attachments as contacts, files, frames, planar

FORMAT = "img2cad-program"
VERSION = 1
SUFFIX = ".img2cad.json"

CATEGORIES = ("chair", "table", "storagefurniture")
VOCABULARY = {
    "chair": (
        "seat", "seat_frame", "back", "back_frame", "back_slat", "leg", "arm", "arm_support",
        "stretcher", "bar", "headrest", "swivel_column", "spoke", "caster", "foot", "foot_ring",
    ),
    "table": (
        "top", "leg", "apron", "stretcher", "pedestal", "base", "foot", "shelf", "drawer_front",
        "handle", "bar",
    ),
    "storagefurniture": (
        "side_panel", "top", "bottom", "back_panel", "shelf", "divider", "door", "door_panel",
        "drawer_front", "handle", "plinth", "leg", "frame",
    ),
}
OPERATIONS = ("new", "join", "cut")
EXTENT_TYPES = ("one_sided", "symmetric", "two_sided")
SYMMETRY_TYPES = ("none", "reflection", "rotational")

# Hostile-size limits: the largest program they allow still builds within the builders' time
# limits (CadQuery's 60 s, FreeCAD's 300 s; measured in docs/program-format.md). Furniture
# needs far less: the generator's largest programs have 32 parts, 6 extrusions a part, 42 in
# all, 2 loops a profile, 8 curves a loop and 192 curves in all.
MAX_FILE_BYTES = 8 * 1024 * 1024
MAX_PARTS = 48
MAX_EXTRUSIONS_PER_PART = 16
MAX_EXTRUSIONS_TOTAL = 96
MAX_LOOPS_PER_PROFILE = 16
MAX_CURVES_PER_LOOP = 64
MAX_CURVES_TOTAL = 1536
MAX_LOOP_VERTICES = 1024  # of the loop's polygon (arcs sampled every planar.ARC_SAMPLE_DEG)
MAX_VERTICES_TOTAL = 16384  # the validator's and the rasteriser's work grows with them
MAX_INT_DIGITS = 1000  # longer JSON integers are read as floats (int() of millions of digits is slow)
# Sanity limits. Furniture is metres, not kilometres.
MAX_COORD = 1.0e5  # mm: 100 m
MIN_LENGTH = 1.0e-3  # mm: shorter curves, radii and extents are degenerate
# Thinner loops, and corners nearer than this to a curve they do not end, are slivers: at
# 1e-7 mm OCCT makes invalid faces of them or FreeCAD invalid bodies, and the two disagree.
MIN_FEATURE = MIN_LENGTH / 2
# degrees: FreeCAD's sketcher refuses flatter arcs of large radius ("redundant constraints";
# seen up to 0.06 degrees at radius 99 m), which CadQuery builds. Real arcs sweep 0.5 degrees or more.
MIN_SWEEP = 0.25
MAX_ANGLE = 360.0
# Where a predicted program came from and how well it fits its photo (metadata.candidate, .fit).
CANDIDATE_FIELDS = {"source": str, "id": str, "rank": float}
FIT_FIELDS = {"status": str, "mode": str, "iou": float, "start_iou": float, "camera": list, "evaluations": float}
REGULARISED_FIELDS = {"status": str, "copies": float, "values": float, "gaps": float, "iou": float, "iou_before": float}
MAX_ORDER = 64
UNIT_TOL = 1.0e-12  # a direction this close to unit length is one
CLOSE_TOL = 1.0e-6  # loop closure tolerance, relative to the loop's size; the reader closes such gaps exactly


class ProgramError(ValueError):
    """A program is malformed. `path` names the field, `reason` says why."""

    def __init__(self, path, reason):
        self.path = path
        self.reason = reason
        super().__init__("%s: %s" % (path, reason) if path else reason)


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True)
class Line:
    end: tuple


@dataclass(frozen=True)
class Arc:
    end: tuple
    sweep: float  # degrees, positive = counter-clockwise


@dataclass(frozen=True)
class Circle:
    center: tuple
    radius: float


Curve = Union[Line, Arc, Circle]


@dataclass(frozen=True)
class Loop:
    """A closed loop. A circle loop has `start` None and one Circle curve."""

    start: Optional[tuple]
    curves: tuple

    @property
    def is_circle(self):
        return len(self.curves) == 1 and isinstance(self.curves[0], Circle)

    def segments(self):
        """(start point, curve) for every curve; circles give (None, circle)."""
        if self.is_circle:
            return [(None, self.curves[0])]
        out, p = [], self.start
        for c in self.curves:
            out.append((p, c))
            p = c.end
        return out

    def mapped(self, point, length=lambda r: r):
        """The loop with every sketch point passed through `point` and every radius through `length`."""
        curves = []
        for c in self.curves:
            if isinstance(c, Line):
                curves.append(Line(point(c.end)))
            elif isinstance(c, Arc):
                curves.append(Arc(point(c.end), c.sweep))
            else:
                curves.append(Circle(point(c.center), length(c.radius)))
        return Loop(None if self.start is None else point(self.start), tuple(curves))

    def vertex_count(self, step_deg=planar.ARC_SAMPLE_DEG):
        """len(self.polygon(step_deg)), without sampling it."""
        if self.is_circle:
            return planar.circle_steps(step_deg)
        return sum(planar.arc_steps(c.sweep, step_deg) if isinstance(c, Arc) else 1 for c in self.curves)

    def polygon(self, step_deg=planar.ARC_SAMPLE_DEG):
        """The loop as a closed polygon (arcs and circles sampled)."""
        if self.is_circle:
            c = self.curves[0]
            return planar.circle_polygon(c.center, c.radius, step_deg)
        pts = []
        for start, c in self.segments():
            pts.append(start)
            if isinstance(c, Arc):
                pts.extend(planar.arc_polyline(start, c.end, c.sweep, step_deg))
        return pts


@dataclass(frozen=True)
class Profile:
    outer: Loop
    holes: tuple = ()

    @property
    def loops(self):
        return (self.outer,) + tuple(self.holes)


@dataclass(frozen=True)
class Plane:
    origin: tuple = (0.0, 0.0, 0.0)
    rotation: tuple = (0.0, 0.0, 0.0)  # FreeCAD yaw, pitch, roll in degrees

    @property
    def matrix(self):
        return frames.ypr_matrix(*self.rotation)

    @property
    def x_axis(self):
        return frames.column(self.matrix, 0)

    @property
    def y_axis(self):
        return frames.column(self.matrix, 1)

    @property
    def normal(self):
        return frames.column(self.matrix, 2)

    def to_world(self, uv):
        m, o = self.matrix, self.origin
        return tuple(o[i] + m[i][0] * uv[0] + m[i][1] * uv[1] for i in range(3))


@dataclass(frozen=True)
class Extent:
    type: str = "one_sided"
    distance: float = 1.0
    distance2: float = 0.0  # two_sided only: against the normal

    def span(self):
        """(low, high) offsets along the plane normal covered by the extrusion."""
        if self.type == "one_sided":
            return (0.0, self.distance)
        if self.type == "symmetric":
            return (-self.distance, self.distance)
        return (-self.distance2, self.distance)


@dataclass(frozen=True)
class Extrusion:
    plane: Plane
    profile: Profile
    extent: Extent
    operation: str = "new"


@dataclass(frozen=True)
class Part:
    label: str
    instance: int
    extrusions: tuple

    @property
    def name(self):
        """Readable, alias-safe name such as ``leg_2``."""
        return "%s_%d" % (self.label, self.instance)


@dataclass(frozen=True)
class Symmetry:
    type: str = "none"
    origin: tuple = (0.0, 0.0, 0.0)
    vector: tuple = (0.0, 0.0, 1.0)  # plane normal (reflection) or axis direction (rotational)
    order: int = 0  # rotational only


@dataclass(frozen=True)
class Program:
    category: str
    parts: tuple
    symmetry: Symmetry = Symmetry()
    metadata: dict = field(default_factory=dict, compare=False, hash=False)
    attachments: tuple = ()  # attachments.Attachment: which parts carry which

    def part(self, label, instance=0):
        for p in self.parts:
            if p.label == label and p.instance == instance:
                return p
        raise KeyError("%s_%d" % (label, instance))


# ----------------------------------------------------------------------------- parsing


def loads(text, source="program"):
    """Parse and validate a program from JSON text."""
    if isinstance(text, bytes):
        if len(text) > MAX_FILE_BYTES:
            raise ProgramError(source, "file is larger than %d bytes" % MAX_FILE_BYTES)
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise ProgramError(source, "not UTF-8 text (%s)" % e.reason) from None
    if len(text) > MAX_FILE_BYTES:
        raise ProgramError(source, "file is larger than %d bytes" % MAX_FILE_BYTES)
    data = decode_json(text, source)
    try:
        return from_dict(data)
    except ProgramError as e:
        if e.path:
            raise
        raise ProgramError(source, e.reason) from None  # the document as a whole is wrong: name it


def load(path):
    """Read, parse and validate a program file. It is read as files.read_user_file allows (a
    FIFO, a device or a folder is refused, not read); every error starts with the file name."""
    try:
        raw = files.read_user_file(path, MAX_FILE_BYTES)
    except files.UnreadableFile as e:
        raise ProgramError(str(path), e.reason) from None
    try:
        return loads(raw, source=str(path))
    except ProgramError as e:
        if e.path.startswith(str(path)):
            raise
        raise ProgramError("%s: %s" % (path, e.path), e.reason) from None


class _Duplicated(dict):
    """A decoded JSON object that had `key` twice: two JSON readers could see two programs."""

    key = None


def decode_json(text, source="program"):
    """JSON text -> Python values, refusing a duplicated key with its path (ProgramError). NaN
    and Infinity decode to floats, so the reader names their field. For any JSON that carries
    a program (a file, a request line)."""
    duplicated = []

    def make_object(pairs):
        obj = dict(pairs)
        if len(obj) == len(pairs):
            return obj
        obj = _Duplicated(obj)
        obj.key = first_repeat([k for k, _ in pairs])
        duplicated.append(obj)
        return obj

    try:
        data = json.loads(text, object_pairs_hook=make_object, parse_constant=float, parse_int=_parse_int)
    except (ValueError, RecursionError) as e:
        raise ProgramError(source, "not valid JSON (%s)" % e) from None
    if duplicated:
        raise ProgramError(_path_of_duplicate(data) or source, "duplicate key: an object may name each field once")
    return data


def _parse_int(text):
    return int(text) if len(text) <= MAX_INT_DIGITS else float(text)


def first_repeat(keys):
    """The first key that `keys` names a second time, or None (JSON members named twice)."""
    seen = set()
    for k in keys:
        if k in seen:
            return k
        seen.add(k)
    return None


def _path_of_duplicate(data):
    """The path of the first duplicated key in document order (iterative: JSON nests deep)."""
    stack = [("", data)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, _Duplicated):
            return _join(path, value.key)
        if isinstance(value, dict):
            children = [(_join(path, k), v) for k, v in value.items()]
        elif isinstance(value, list):
            children = [("%s[%d]" % (path, i), v) for i, v in enumerate(value)]
        else:
            continue
        stack.extend(reversed(children))
    return None


def from_dict(data):
    """Build and validate a Program from decoded JSON."""
    prog = _Reader().program(data)
    _check_geometry(prog)
    return prog


class _Reader:
    """Turns decoded JSON into dataclasses, checking fields, types and ranges."""

    def program(self, d):
        self.curves = self.extrusions = 0
        self._fields(d, "", {"format", "version", "category", "units", "symmetry", "metadata", "parts", "attachments"},
                     required={"format", "version", "category", "parts"})
        if d["format"] != FORMAT:
            raise ProgramError("format", "expected %r, got %s" % (FORMAT, _shown(d["format"])))
        if d["version"] != VERSION or isinstance(d["version"], bool):
            raise ProgramError("version", "unsupported version %s (this reader knows %d)" % (_shown(d["version"]), VERSION))
        if d.get("units", "mm") != "mm":
            raise ProgramError("units", "only 'mm' is supported, got %s" % _shown(d.get("units")))
        category = self._choice(d["category"], CATEGORIES, "category")
        parts_raw = self._list(d["parts"], "parts", MAX_PARTS)
        if not parts_raw:
            raise ProgramError("parts", "a program needs at least one part")
        parts = tuple(self.part(p, "parts[%d]" % i, category) for i, p in enumerate(parts_raw))
        symmetry = self.symmetry(d.get("symmetry", {"type": "none"}), "symmetry")
        metadata = self.metadata(d.get("metadata", {}), "metadata")
        try:
            attached = contacts.from_dicts(d.get("attachments", []), [p.name for p in parts])
        except contacts.AttachmentError as e:
            raise ProgramError(e.path, e.reason) from None
        return Program(category, parts, symmetry, metadata, attached)

    def part(self, d, path, category):
        self._fields(d, path, {"label", "instance", "extrusions"})
        label = d["label"]
        if not isinstance(label, str):
            raise ProgramError(path + ".label", "must be a string")
        if label not in VOCABULARY[category]:
            raise ProgramError(path + ".label", "unknown label %s for category %s (known: %s)"
                               % (_shown(label), category, ", ".join(VOCABULARY[category])))
        instance = d["instance"]
        if not isinstance(instance, int) or isinstance(instance, bool) or not 0 <= instance < MAX_PARTS:
            raise ProgramError(path + ".instance", "must be an integer from 0 to %d, got %s" % (MAX_PARTS - 1, _shown(instance)))
        ext_raw = self._list(d["extrusions"], path + ".extrusions", MAX_EXTRUSIONS_PER_PART)
        if not ext_raw:
            raise ProgramError(path + ".extrusions", "a part needs at least one extrusion")
        self.extrusions += len(ext_raw)
        if self.extrusions > MAX_EXTRUSIONS_TOTAL:
            raise ProgramError(path + ".extrusions", "the program has more than %d extrusions" % MAX_EXTRUSIONS_TOTAL)
        exts = tuple(self.extrusion(e, "%s.extrusions[%d]" % (path, i)) for i, e in enumerate(ext_raw))
        return Part(label, instance, exts)

    def extrusion(self, d, path):
        self._fields(d, path, {"plane", "profile", "extent", "operation"})
        plane = self.plane(d["plane"], path + ".plane")
        profile = self.profile(d["profile"], path + ".profile")
        extent = self.extent(d["extent"], path + ".extent")
        op = self._choice(d["operation"], OPERATIONS, path + ".operation")
        return Extrusion(plane, profile, extent, op)

    def plane(self, d, path):
        self._fields(d, path, {"origin", "rotation"})
        origin = self._vec(d["origin"], 3, path + ".origin", MAX_COORD)
        rotation = self._vec(d["rotation"], 3, path + ".rotation", MAX_ANGLE)
        return Plane(origin, rotation)

    def profile(self, d, path):
        self._fields(d, path, {"outer", "holes"}, required={"outer"})
        outer = self.loop(d["outer"], path + ".outer")
        holes_raw = self._list(d.get("holes", []), path + ".holes", MAX_LOOPS_PER_PROFILE - 1)
        holes = tuple(self.loop(h, "%s.holes[%d]" % (path, i)) for i, h in enumerate(holes_raw))
        return Profile(outer, holes)

    def loop(self, d, path):
        self._fields(d, path, {"start", "curves"}, required={"curves"})
        curves_raw = self._list(d["curves"], path + ".curves", MAX_CURVES_PER_LOOP)
        self.curves += len(curves_raw)
        if self.curves > MAX_CURVES_TOTAL:
            raise ProgramError(path + ".curves", "the program has more than %d curves" % MAX_CURVES_TOTAL)
        if not curves_raw:
            raise ProgramError(path + ".curves", "a loop needs at least one curve")
        curves = tuple(self.curve(c, "%s.curves[%d]" % (path, i)) for i, c in enumerate(curves_raw))
        has_circle = any(isinstance(c, Circle) for c in curves)
        if has_circle:
            if len(curves) != 1:
                raise ProgramError(path + ".curves", "a circle must be the only curve of its loop")
            if "start" in d:
                raise ProgramError(path + ".start", "a circle loop has no start point")
            return Loop(None, curves)
        if "start" not in d:
            raise ProgramError(path + ".start", "missing field (loops of lines and arcs need a start point)")
        start = self._vec(d["start"], 2, path + ".start", MAX_COORD)
        return Loop(start, _closed(start, curves))

    def curve(self, d, path):
        if not isinstance(d, dict):
            raise ProgramError(path, "must be an object")
        kind = d.get("type")
        if kind == "line":
            self._fields(d, path, {"type", "end"})
            return Line(self._vec(d["end"], 2, path + ".end", MAX_COORD))
        if kind == "arc":
            self._fields(d, path, {"type", "end", "sweep"})
            return Arc(self._vec(d["end"], 2, path + ".end", MAX_COORD),
                       self._num(d["sweep"], path + ".sweep", MAX_ANGLE))
        if kind == "circle":
            self._fields(d, path, {"type", "center", "radius"})
            return Circle(self._vec(d["center"], 2, path + ".center", MAX_COORD),
                          self._num(d["radius"], path + ".radius", MAX_COORD))
        raise ProgramError(path + ".type", "unknown curve type %s (line, arc, circle)" % _shown(kind))

    def extent(self, d, path):
        self._fields(d, path, {"type", "distance", "distance2"}, required={"type", "distance"})
        kind = self._choice(d["type"], EXTENT_TYPES, path + ".type")
        distance = self._num(d["distance"], path + ".distance", MAX_COORD)
        if kind == "two_sided":
            if "distance2" not in d:
                raise ProgramError(path + ".distance2", "missing field (two_sided extents need it)")
            distance2 = self._num(d["distance2"], path + ".distance2", MAX_COORD)
        else:
            if "distance2" in d:
                raise ProgramError(path + ".distance2", "only two_sided extents have a second distance")
            distance2 = 0.0
        return Extent(kind, distance, distance2)

    def symmetry(self, d, path):
        if not isinstance(d, dict):
            raise ProgramError(path, "must be an object")
        kind = self._choice(d.get("type"), SYMMETRY_TYPES, path + ".type")
        if kind == "none":
            self._fields(d, path, {"type"})
            return Symmetry()
        if kind == "reflection":
            self._fields(d, path, {"type", "origin", "normal"})
            return Symmetry(kind, self._vec(d["origin"], 3, path + ".origin", MAX_COORD),
                            self._direction(d["normal"], path + ".normal"))
        self._fields(d, path, {"type", "origin", "axis", "order"})
        order = d["order"]
        if not isinstance(order, int) or isinstance(order, bool) or not 2 <= order <= MAX_ORDER:
            raise ProgramError(path + ".order", "must be an integer from 2 to %d, got %s" % (MAX_ORDER, _shown(order)))
        return Symmetry(kind, self._vec(d["origin"], 3, path + ".origin", MAX_COORD),
                        self._direction(d["axis"], path + ".axis"), order)

    def metadata(self, d, path):
        if not isinstance(d, dict):
            raise ProgramError(path, "must be an object")
        self._fields(d, path, {"source_image", "models", "uncertainty", "note", "candidate", "fit", "regularised"},
                     required=set())
        out = {}
        for key in ("source_image", "note"):
            if key in d:
                if not isinstance(d[key], str) or len(d[key]) > 4096:
                    raise ProgramError("%s.%s" % (path, key), "must be a string of at most 4096 characters")
                out[key] = d[key]
        if "models" in d:
            models = d["models"]
            if not isinstance(models, dict) or not all(
                    isinstance(k, str) and isinstance(v, str) and len(v) <= 4096 for k, v in models.items()):
                raise ProgramError(path + ".models", "must map model roles to version strings")
            out["models"] = dict(models)
        if "uncertainty" in d:
            unc = d["uncertainty"]
            if not isinstance(unc, dict) or len(unc) > MAX_CURVES_TOTAL * 4:
                raise ProgramError(path + ".uncertainty", "must map attribute paths to standard deviations")
            clean = {}
            for k, v in unc.items():
                if not isinstance(k, str):
                    raise ProgramError(path + ".uncertainty", "keys must be attribute paths")
                where = "%s.uncertainty[%s]" % (path, _shown(k))
                clean[k] = self._num(v, where, MAX_COORD)
                if clean[k] < 0:
                    raise ProgramError(where, "a standard deviation cannot be negative")
            out["uncertainty"] = clean
        if "candidate" in d:
            out["candidate"] = self._record(d["candidate"], path + ".candidate", CANDIDATE_FIELDS)
        if "fit" in d:
            out["fit"] = self._record(d["fit"], path + ".fit", FIT_FIELDS)
        if "regularised" in d:
            out["regularised"] = self._record(d["regularised"], path + ".regularised", REGULARISED_FIELDS)
        return out

    def _record(self, d, path, fields):
        """A flat object of known fields, each a string, a number or a short list of numbers."""
        self._fields(d, path, set(fields), required=set())
        out = {}
        for key, kind in fields.items():
            if key not in d:
                continue
            v, where = d[key], "%s.%s" % (path, key)
            if kind is str:
                if not isinstance(v, str) or len(v) > 4096:
                    raise ProgramError(where, "must be a string of at most 4096 characters")
                out[key] = v
            elif kind is list:
                if not isinstance(v, list) or len(v) > 16:
                    raise ProgramError(where, "must be a list of at most 16 numbers")
                out[key] = [self._num(x, "%s[%d]" % (where, i), MAX_COORD) for i, x in enumerate(v)]
            else:
                out[key] = self._num(v, where, MAX_COORD)
        return out

    # -- primitives

    @staticmethod
    def _fields(d, path, allowed, required=None):
        if not isinstance(d, dict):
            raise ProgramError(path, "must be an object, got %s" % type(d).__name__)
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise ProgramError(_join(path, unknown[0]), "unknown field (allowed: %s)" % ", ".join(sorted(allowed)))
        for key in sorted(allowed if required is None else required):
            if key not in d:
                raise ProgramError(_join(path, key), "missing field")

    @staticmethod
    def _list(v, path, limit):
        if not isinstance(v, list):
            raise ProgramError(path, "must be a list, got %s" % type(v).__name__)
        if len(v) > limit:
            raise ProgramError(path, "has %d entries, the limit is %d" % (len(v), limit))
        return v

    @staticmethod
    def _choice(v, options, path):
        if v not in options:
            raise ProgramError(path, "unknown value %s (expected one of: %s)" % (_shown(v), ", ".join(options)))
        return v

    @staticmethod
    def _num(v, path, limit):
        """A finite float within ±limit. Compared before conversion: float() of a 400-digit
        integer overflows."""
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ProgramError(path, "must be a number, got %s" % type(v).__name__)
        if isinstance(v, float) and not math.isfinite(v):
            raise ProgramError(path, "must be finite, got %s" % _shown(v))
        if abs(v) > limit:
            raise ProgramError(path, "%s is out of range (|value| <= %g)" % (_shown(v), limit))
        return float(v)

    def _vec(self, v, n, path, limit):
        if not isinstance(v, list) or len(v) != n:
            raise ProgramError(path, "must be a list of %d numbers" % n)
        return tuple(self._num(x, "%s[%d]" % (path, i), limit) for i, x in enumerate(v))

    def _direction(self, v, path):
        """The unit vector along v; one already of unit length (to rounding) is kept as it is,
        so a program read, written and read again is the same program."""
        vec = self._vec(v, 3, path, MAX_COORD)
        length = frames.norm(vec)
        if length < 1e-9:
            raise ProgramError(path, "must be a non-zero vector")
        return vec if abs(length - 1.0) <= UNIT_TOL else frames.normalized(vec)


def _join(path, key):
    return "%s.%s" % (path, key) if path else key


def _quoter():
    quoter = reprlib.Repr()
    quoter.maxstring = quoter.maxother = 40
    quoter.maxlevel = 2  # JSON nests deeper than repr() can recurse
    return quoter


_QUOTER = _quoter()


def _shown(value):
    """A value as an error message quotes it: JSON's names for non-finite numbers, the
    digit count of a huge integer, long text and deep nesting cut short."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if value != value else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return "a %d-digit integer" % (int(value.bit_length() * math.log10(2)) + 1)
    if isinstance(value, float):
        return "%g" % value
    return _QUOTER.repr(value)


# ----------------------------------------------------------------------------- validation


def validate(prog):
    """Every check of the JSON reader plus the geometric ones, for programs built in code."""
    _Reader().program(to_dict(prog))
    _check_geometry(prog)


def _closed(start, curves):
    """The curves with the last one ending exactly at `start` when it ends within the closure
    tolerance: FreeCAD's wires do not close over gaps of 1e-7 mm that CadQuery closes."""
    last = curves[-1]
    if last.end == start or _gap(last.end, start) > CLOSE_TOL * _loop_size(start, curves):
        return curves
    return curves[:-1] + (dataclasses.replace(last, end=start),)


def _loop_size(start, curves):
    return max([abs(v) for v in start] + [abs(v) for c in curves for v in c.end] + [1.0])


def _gap(p, q):
    return math.hypot(p[0] - q[0], p[1] - q[1])


def _check_geometry(prog):
    _check_vertex_counts(prog)
    seen = {}
    for i, part in enumerate(prog.parts):
        path = "parts[%d]" % i
        if part.label not in VOCABULARY[prog.category]:
            raise ProgramError(path + ".label", "unknown label %r for category %s" % (part.label, prog.category))
        key = (part.label, part.instance)
        if key in seen:
            raise ProgramError(path + ".instance", "duplicate part %s_%d (also parts[%d])" % (part.label, part.instance, seen[key]))
        seen[key] = i
        for j, ext in enumerate(part.extrusions):
            epath = "%s.extrusions[%d]" % (path, j)
            if j == 0 and ext.operation != "new":
                raise ProgramError(epath + ".operation", "the first extrusion of a part must be 'new', got %r" % ext.operation)
            if j > 0 and ext.operation == "new":
                raise ProgramError(epath + ".operation", "only a part's first extrusion is 'new'; use 'join' or 'cut'")
            _check_extent(ext.extent, epath + ".extent")
            _check_profile(ext.profile, epath + ".profile")


def _check_vertex_counts(prog):
    """Refuse loops too finely sampled for the quadratic checks below, before running them."""
    total = 0
    for i, part in enumerate(prog.parts):
        for j, ext in enumerate(part.extrusions):
            for k, loop in enumerate(ext.profile.loops):
                path = "parts[%d].extrusions[%d].profile.%s" % (i, j, "outer" if k == 0 else "holes[%d]" % (k - 1))
                count = loop.vertex_count()
                if count > MAX_LOOP_VERTICES:
                    raise ProgramError(path, "has %d vertices (arcs sampled every %g degrees), the limit is %d"
                                       % (count, planar.ARC_SAMPLE_DEG, MAX_LOOP_VERTICES))
                total += count
                if total > MAX_VERTICES_TOTAL:
                    raise ProgramError(path, "the program's loops have more than %d vertices (arcs sampled every "
                                       "%g degrees)" % (MAX_VERTICES_TOTAL, planar.ARC_SAMPLE_DEG))


def _check_extent(extent, path):
    if extent.distance < MIN_LENGTH:
        raise ProgramError(path + ".distance", "must be positive (>= %g mm), got %g" % (MIN_LENGTH, extent.distance))
    if extent.type == "two_sided" and extent.distance2 < MIN_LENGTH:
        raise ProgramError(path + ".distance2", "must be positive (>= %g mm), got %g" % (MIN_LENGTH, extent.distance2))


def _check_profile(profile, path):
    polys = []
    for k, loop in enumerate(profile.loops):
        lpath = path + (".outer" if k == 0 else ".holes[%d]" % (k - 1))
        _check_loop(loop, lpath)
        poly = loop.polygon()
        if planar.polygon_self_intersects(poly):
            raise ProgramError(lpath, "loop intersects itself")
        if planar.signed_area(poly) <= 0:
            raise ProgramError(lpath, "loop is clockwise; loops must run counter-clockwise")
        if not loop.is_circle:
            _check_thickness(poly, lpath)
            _check_corners(loop, lpath)
        polys.append((lpath, poly))
    outer_path, outer = polys[0]
    for k, (hpath, hole) in enumerate(polys[1:]):
        # Boundaries that do not meet leave a hole wholly inside or wholly outside: one point tells.
        if planar.polygons_cross(outer, hole) or not planar.point_in_polygon(hole[0], outer):
            raise ProgramError(hpath, "hole is not strictly inside the outer loop")
        for opath, other in polys[1:k + 1]:
            if planar.polygons_cross(hole, other) or planar.point_in_polygon(hole[0], other) \
                    or planar.point_in_polygon(other[0], hole):
                raise ProgramError(hpath, "hole overlaps %s" % opath.rsplit(".", 1)[-1])


def _check_loop(loop, path):
    if loop.is_circle:
        c = loop.curves[0]
        if c.radius < MIN_LENGTH:
            raise ProgramError(path + ".curves[0].radius", "must be positive (>= %g mm), got %g" % (MIN_LENGTH, c.radius))
        return
    size = _loop_size(loop.start, loop.curves)
    for i, (start, c) in enumerate(loop.segments()):
        cpath = "%s.curves[%d]" % (path, i)
        chord = math.hypot(c.end[0] - start[0], c.end[1] - start[1])
        if chord < MIN_LENGTH:
            raise ProgramError(cpath, "zero-length %s (its end equals its start)" % ("arc" if isinstance(c, Arc) else "line"))
        if isinstance(c, Arc):
            if abs(c.sweep) < MIN_SWEEP or abs(c.sweep) > MAX_ANGLE - MIN_SWEEP:
                raise ProgramError(cpath + ".sweep", "degenerate arc: sweep %g degrees (needs %g < |sweep| < %g)"
                                   % (c.sweep, MIN_SWEEP, MAX_ANGLE - MIN_SWEEP))
            if planar.arc_radius(start, c.end, c.sweep) > MAX_COORD:
                raise ProgramError(cpath + ".sweep", "arc radius is absurdly large (a near-zero sweep)")
    last = loop.curves[-1].end
    if math.hypot(last[0] - loop.start[0], last[1] - loop.start[1]) > CLOSE_TOL * size:
        raise ProgramError(path, "open loop: the last curve ends at (%g, %g), not at the start (%g, %g)"
                           % (last[0], last[1], loop.start[0], loop.start[1]))
    if len(loop.curves) < 2 or (len(loop.curves) == 2 and not any(isinstance(c, Arc) for c in loop.curves)):
        raise ProgramError(path + ".curves", "a loop of lines needs at least three curves")


def _check_thickness(poly, path):
    """Refuse a sliver of a loop: a needle, a hair-thin strip or lens (2 x area / perimeter is
    its mean thickness; a strip's thickness, a disc's radius)."""
    thickness = 2.0 * planar.signed_area(poly) / planar.perimeter(poly)
    if thickness < MIN_FEATURE:
        raise ProgramError(path, "sliver: the loop is %.3g mm thick on average (2 x area / perimeter); "
                           "CAD kernels need at least %g mm" % (thickness, MIN_FEATURE))


def _check_corners(loop, path):
    """Refuse a pinch or a spike: a corner nearer than MIN_FEATURE to a curve that does not end
    there. OCCT and FreeCAD disagree on such loops, or both make invalid solids."""
    segments = loop.segments()
    n = len(segments)
    for i, (corner, _) in enumerate(segments):  # corner i: where curve i starts and curve i - 1 ends
        for k, (start, curve) in enumerate(segments):
            if k in (i, (i - 1) % n):
                continue
            if isinstance(curve, Arc):
                gap = planar.point_arc_distance(corner, start, curve.end, curve.sweep)
            else:
                gap = planar.point_segment_distance(corner, start, curve.end)
            if gap < MIN_FEATURE:
                raise ProgramError("%s.curves[%d]" % (path, k), "sliver: it passes %.3g mm from the corner (%.9g, %.9g) "
                                   "where curves[%d] starts; CAD kernels need at least %g mm"
                                   % (gap, corner[0], corner[1], i, MIN_FEATURE))


# ----------------------------------------------------------------------------- writing


def to_dict(prog):
    """The JSON form of a program (inverse of from_dict)."""
    out = {"format": FORMAT, "version": VERSION, "category": prog.category, "units": "mm"}
    out["symmetry"] = _symmetry_dict(prog.symmetry)
    if prog.metadata:
        out["metadata"] = json.loads(json.dumps(prog.metadata))
    out["parts"] = [
        {"label": p.label, "instance": p.instance, "extrusions": [_extrusion_dict(e) for e in p.extrusions]}
        for p in prog.parts
    ]
    if prog.attachments:
        out["attachments"] = [contacts.to_dict(a) for a in prog.attachments]
    return out


def dumps(prog):
    return json.dumps(to_dict(prog), indent=1, allow_nan=False) + "\n"


def save(prog, path):
    """Validate, then write atomically: the file is either complete or untouched."""
    validate(prog)
    files.write_text(path, dumps(prog))


def _symmetry_dict(s):
    if s.type == "none":
        return {"type": "none"}
    if s.type == "reflection":
        return {"type": "reflection", "origin": list(s.origin), "normal": list(s.vector)}
    return {"type": "rotational", "origin": list(s.origin), "axis": list(s.vector), "order": s.order}


def _extrusion_dict(e):
    extent = {"type": e.extent.type, "distance": e.extent.distance}
    if e.extent.type == "two_sided":
        extent["distance2"] = e.extent.distance2
    return {
        "plane": {"origin": list(e.plane.origin), "rotation": list(e.plane.rotation)},
        "profile": {"outer": _loop_dict(e.profile.outer), "holes": [_loop_dict(h) for h in e.profile.holes]},
        "extent": extent,
        "operation": e.operation,
    }


def _loop_dict(loop):
    curves = []
    for c in loop.curves:
        if isinstance(c, Line):
            curves.append({"type": "line", "end": list(c.end)})
        elif isinstance(c, Arc):
            curves.append({"type": "arc", "end": list(c.end), "sweep": c.sweep})
        else:
            curves.append({"type": "circle", "center": list(c.center), "radius": c.radius})
    if loop.is_circle:
        return {"curves": curves}
    return {"start": list(loop.start), "curves": curves}


def stem(path):
    """File name without its suffixes: ``chair.img2cad.json`` -> ``chair``."""
    name = os.path.basename(str(path))
    return name.split(".", 1)[0] if not name.startswith(".") else name


# ----------------------------------------------------------------------------- transforms


def scaled(prog, factor):
    """The program scaled uniformly about the world origin (sets real-world size)."""
    if not (math.isfinite(factor) and factor > 0):
        raise ProgramError("scale", "must be a positive finite number, got %r" % (factor,))

    def s2(p):
        return tuple(v * factor for v in p)

    def loop(lp):
        return lp.mapped(s2, lambda r: r * factor)

    def ext(e):
        profile = Profile(loop(e.profile.outer), tuple(loop(h) for h in e.profile.holes))
        extent = Extent(e.extent.type, e.extent.distance * factor, e.extent.distance2 * factor)
        return Extrusion(Plane(s2(e.plane.origin), e.plane.rotation), profile, extent, e.operation)

    sym = dataclasses.replace(prog.symmetry, origin=s2(prog.symmetry.origin))
    out = _map_parts(prog, ext, sym)
    validate(out)
    return out


def transformed(prog, rotation=(0.0, 0.0, 0.0), translation=(0.0, 0.0, 0.0)):
    """The program moved rigidly: rotated by (yaw, pitch, roll) about the origin, then translated."""
    m = frames.ypr_matrix(*rotation)

    def point(p):
        q = frames.apply(m, p)
        return tuple(q[i] + translation[i] for i in range(3))

    def ext(e):
        rot = frames.matrix_ypr(frames.matmul(m, e.plane.matrix))
        return dataclasses.replace(e, plane=Plane(point(e.plane.origin), rot))

    s = prog.symmetry
    sym = dataclasses.replace(s, origin=point(s.origin), vector=frames.apply(m, s.vector))
    out = _map_parts(prog, ext, sym)
    validate(out)
    return out


def _map_parts(prog, fn, symmetry):
    parts = tuple(Part(p.label, p.instance, tuple(fn(e) for e in p.extrusions)) for p in prog.parts)
    return Program(prog.category, parts, symmetry, dict(prog.metadata))


# ----------------------------------------------------------------------------- measures


def extrusion_corners(ext):
    """World-space corners of the extrusion's bounding prism (arcs sampled)."""
    lo, hi = ext.extent.span()
    n = ext.plane.normal
    out = []
    for uv in ext.profile.outer.polygon():
        p = ext.plane.to_world(uv)
        for h in (lo, hi):
            out.append(tuple(p[i] + n[i] * h for i in range(3)))
    return out


def bounding_box(prog):
    """((xmin, ymin, zmin), (xmax, ymax, zmax)) of every new/join extrusion."""
    pts = [c for p in prog.parts for e in p.extrusions if e.operation != "cut" for c in extrusion_corners(e)]
    return (tuple(min(p[i] for p in pts) for i in range(3)), tuple(max(p[i] for p in pts) for i in range(3)))
