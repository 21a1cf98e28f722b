"""Which parts of a program touch, and how: the contacts an edit must keep.

Standard library only, so it is tested without FreeCAD. An attachment says that one face of
a part follows faces of other parts, at a fixed offset (negative when the parts overlap):

- ``rests_on``: the part's bottom on the top of what carries it (a seat on its legs, a top on
  its pedestal, a spoke on its caster); with several supports, the highest top carries it;
- ``hangs_from``: any other face against the opposite face of its support (a handle on a
  door's front, a rail under a top); with several supports, the nearest one carries it;
- ``spans``: the part reaches from one support to another along an axis (a stretcher between
  two legs, a shelf between the sides, a back panel from the plinth up to the top): each end
  follows the face of its support it is nearest to. Across the span it keeps its place on its
  first support (`across`: a stretcher on the middle of its legs moves in with them) unless
  other parts hold it there.

A part standing on the floor rests on ``floor``, whose top face is z = 0.

The first support of ``on`` drives the formulas; the others are the ones the part touches as
built. `derive` finds the attachments of a program from its geometry (axis-aligned boxes of
the parts, so only parts whose sketch planes are aligned with the world axes take part), and
`validate` checks a list of them against a program's part names.
"""

import math
from dataclasses import dataclass, replace

TOLERANCE = 0.5  # mm: parts this close touch
FLOOR = "floor"  # the support of the parts standing on z = 0 (its top face is z = 0)
MAX_OFFSET = 1.0e5  # mm, as program coordinates
AXES = "xyz"
FACES = {"left": (0, -1), "right": (0, 1), "front": (1, -1), "back": (1, 1), "bottom": (2, -1), "top": (2, 1)}
KINDS = ("rests_on", "hangs_from", "spans")
ALIGNED_TOL = 1e-9  # a rotation matrix entry this close to 0 or +-1 is one


class AttachmentError(ValueError):
    """An attachment list that does not fit its program; `path` names the field."""

    def __init__(self, path, reason):
        ValueError.__init__(self, "%s: %s" % (path, reason))
        self.path, self.reason = path, reason


@dataclass(frozen=True)
class Support:
    part: str
    face: str


@dataclass(frozen=True)
class Attachment:
    """`part`'s `face` follows the faces of `on` (spans: its two ends along `axis`) at `offset` mm."""

    kind: str
    part: str
    on: tuple  # Support, the driving one first; spans: the low end's support, then the high end's
    offset: tuple  # one offset; spans: one per end
    face: str = ""  # rests_on and hangs_from
    axis: str = ""  # spans

    @property
    def axis_index(self):
        return AXES.index(self.axis) if self.kind == "spans" else FACES[self.face][0]

    @property
    def supports(self):
        return tuple(s.part for s in self.on)


def face_of(axis, side):
    """The face name of an axis index and a side (-1 low, +1 high)."""
    return next(name for name, key in FACES.items() if key == (axis, side))


# ----------------------------------------------------------------------------- dicts


def to_dict(attachment):
    out = {"kind": attachment.kind, "part": attachment.part}
    if attachment.kind == "spans":
        out["axis"] = attachment.axis
    else:
        out["face"] = attachment.face
    out["on"] = [{"part": s.part, "face": s.face} for s in attachment.on]
    out["offset"] = list(attachment.offset) if attachment.kind == "spans" else attachment.offset[0]
    return out


def from_dicts(items, part_names, path="attachments"):
    """Attachments from their JSON form, validated against `part_names`; AttachmentError names the field."""
    if not isinstance(items, list):
        raise AttachmentError(path, "must be a list")
    out = tuple(_from_dict(d, "%s[%d]" % (path, i)) for i, d in enumerate(items))
    validate(out, part_names, path)
    return out


def _from_dict(d, path):
    if not isinstance(d, dict):
        raise AttachmentError(path, "must be an object")
    kind = d.get("kind")
    if kind not in KINDS:
        raise AttachmentError(path + ".kind", "unknown kind %r (known: %s)" % (kind, ", ".join(KINDS)))
    own = {"axis"} if kind == "spans" else {"face"}
    unknown = sorted(set(d) - {"kind", "part", "on", "offset"} - own)
    if unknown:
        raise AttachmentError("%s.%s" % (path, unknown[0]), "unknown field for %s" % kind)
    for key in sorted({"part", "on", "offset"} | own):
        if key not in d:
            raise AttachmentError("%s.%s" % (path, key), "missing")
    on = d["on"]
    if not isinstance(on, list) or not all(isinstance(s, dict) and set(s) == {"part", "face"} for s in on):
        raise AttachmentError(path + ".on", "must be a list of {part, face} objects")
    offsets = d["offset"] if kind == "spans" else [d["offset"]]
    if not isinstance(offsets, list) or not all(_is_number(v) for v in offsets):
        raise AttachmentError(path + ".offset", "must be %s" % ("a pair of numbers" if kind == "spans" else "a number"))
    return Attachment(kind, d["part"], tuple(Support(s["part"], s["face"]) for s in on),
                      tuple(float(v) for v in offsets), d.get("face", ""), d.get("axis", ""))


def _is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# ----------------------------------------------------------------------------- validation


def validate(attachments, part_names, path="attachments"):
    """Raise AttachmentError at the first attachment that names an unknown part or face, has
    faces that cannot meet, drives an axis of a part twice, or closes a cycle."""
    names = set(part_names)
    driven = {}  # (part, axis) -> index of the attachment driving it
    for i, a in enumerate(attachments):
        where = "%s[%d]" % (path, i)
        _check_one(a, names, where)
        key = (a.part, a.axis_index)
        if key in driven:
            raise AttachmentError(where, "%s's %s axis is already driven by %s[%d]"
                                  % (a.part, AXES[key[1]], path, driven[key]))
        driven[key] = i
    cycle = _cycle(attachments)
    if cycle:
        raise AttachmentError("%s[%d]" % (path, cycle[0]), "cycle %s" % " -> ".join(cycle[1]))


def _check_one(a, names, where):
    if a.part not in names:
        raise AttachmentError(where + ".part", "unknown part %s" % a.part)
    for value in a.offset:
        if not math.isfinite(value) or abs(value) > MAX_OFFSET:
            raise AttachmentError(where + ".offset", "must be finite and within %g mm" % MAX_OFFSET)
    if a.kind == "spans":
        if a.axis not in AXES:
            raise AttachmentError(where + ".axis", "unknown axis %r (known: x, y, z)" % (a.axis,))
        if len(a.on) != 2 or len(a.offset) != 2:
            raise AttachmentError(where + ".on", "a span needs two supports and two offsets")
    else:
        if a.face not in FACES:
            raise AttachmentError(where + ".face", "unknown face %r (known: %s)" % (a.face, ", ".join(FACES)))
        if (a.kind == "rests_on") != (a.face == "bottom"):
            raise AttachmentError(where + ".face", "rests_on is for the bottom face, hangs_from for the others")
        if not a.on or len(a.offset) != 1:
            raise AttachmentError(where + ".on", "needs at least one support and one offset")
    for k, s in enumerate(a.on):
        place = "%s.on[%d]" % (where, k)
        if s.part == FLOOR and (s.face != "top" or a.kind != "rests_on"):
            raise AttachmentError(place, "only a part's bottom can rest on the floor's top")
        if s.part not in names and s.part != FLOOR:
            raise AttachmentError(place, "unknown part %s" % s.part)
        if s.part == a.part:
            raise AttachmentError(place, "%s cannot carry itself" % s.part)
        if s.face not in FACES:
            raise AttachmentError(place + ".face", "unknown face %r" % (s.face,))
        if FACES[s.face][0] != a.axis_index:
            raise AttachmentError(place + ".face", "%s is not on the %s axis" % (s.face, AXES[a.axis_index]))
        if a.kind != "spans" and FACES[s.face][1] == FACES[a.face][1]:
            raise AttachmentError(place + ".face", "%s cannot meet %s's %s: faces must be opposite"
                                  % (s.face, a.part, a.face))


def _cycle(attachments):
    """(index of an attachment on it, [part, ..., part]) of the first cycle of supports, or None."""
    supports = {}
    for a in attachments:
        supports.setdefault(a.part, []).extend(a.supports)
    done = set()

    def visit(part, trail):
        if part in trail:
            return trail[trail.index(part):] + [part]
        if part in done:
            return None
        for support in supports.get(part, ()):
            found = visit(support, trail + [part])
            if found:
                return found
        done.add(part)
        return None

    for a in attachments:
        found = visit(a.part, [])
        if found:
            return next(i for i, b in enumerate(attachments) if b.part == found[0] and found[1] in b.supports), found
    return None


def scaled(attachment, factor):
    """The attachment of the program scaled by `factor` about the origin."""
    return replace(attachment, offset=tuple(v * factor for v in attachment.offset))


def holds(prog, attachment, tol=1e-6):
    """True when the program's geometry is where `attachment` puts it (its offsets, measured on
    the part boxes, within `tol` mm): a part the user moved by hand no longer is."""
    boxes = {p.name: part_box(p) for p in prog.parts}
    boxes[FLOOR] = Box((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    axis, part = attachment.axis_index, boxes[attachment.part]
    if attachment.kind == "spans":
        sides = (-1, 1)
    else:
        sides = (FACES[attachment.face][1],)
    for side, support, offset in zip(sides, attachment.on, attachment.offset):
        there = _face(boxes[support.part], axis, FACES[support.face][1])
        if abs(_face(part, axis, side) - there - offset) > tol:
            return False
    return True


# ----------------------------------------------------------------------------- derivation


@dataclass(frozen=True)
class Box:
    lo: tuple
    hi: tuple

    def gap(self, other, axis):
        """Distance between the two boxes along `axis` (negative: they overlap by that much)."""
        return max(self.lo[axis] - other.hi[axis], other.lo[axis] - self.hi[axis])

    def touches(self, other, tol):
        return all(self.gap(other, k) <= tol for k in range(3))

    def covered_by(self, other, axis, tol):
        """True when this box's cross-section across `axis` lies inside `other`'s."""
        return all(other.lo[k] - tol <= self.lo[k] and self.hi[k] <= other.hi[k] + tol for k in range(3) if k != axis)


def part_box(part):
    """The axis-aligned box of a part's new/join extrusions (arcs sampled)."""
    from . import program  # the program reader imports this module

    corners = [c for e in part.extrusions if e.operation != "cut" for c in program.extrusion_corners(e)]
    return Box(tuple(min(c[k] for c in corners) for k in range(3)), tuple(max(c[k] for c in corners) for k in range(3)))


def is_aligned(part):
    """True when every sketch plane of the part has its axes along the world axes."""
    return all(all(min(abs(v), abs(abs(v) - 1.0)) <= ALIGNED_TOL for row in e.plane.matrix for v in row)
               for e in part.extrusions)


def derive(prog, tol=TOLERANCE):
    """The attachments of `prog` found from its geometry.

    Parts on the floor rest on it and carry the rest: a part is attached, axis by axis, only to parts
    attached before it (so the result has no cycle): first a span, else a rest on what is
    under it, else a face against a part whose face covers it. When nothing more attaches,
    the lowest part left that touches the attached ones starts carrying too (an office chair's
    column, which only meets the spokes side by side)."""
    names = [p.name for p in prog.parts]
    boxes = {p.name: part_box(p) for p in prog.parts}
    aligned = {p.name for p in prog.parts if is_aligned(p)}
    carried = [n for n in names if abs(boxes[n].lo[2]) <= tol]
    out = [Attachment("rests_on", n, (Support(FLOOR, "top"),), (_rounded(boxes[n].lo[2]),), face="bottom")
           for n in carried if n in aligned]
    while True:
        progress = False
        for name in names:
            if name in carried or name not in aligned:
                continue
            found = _attach(name, [c for c in carried if c in aligned], boxes, tol)
            if found:
                out += found
                carried.append(name)
                progress = True
        if progress:
            continue
        left = [n for n in names if n not in carried and any(boxes[n].touches(boxes[c], tol) for c in carried)]
        if not left:
            return tuple(out)
        carried.append(min(left, key=lambda n: (boxes[n].lo[2], names.index(n))))


def _attach(name, carriers, boxes, tol):
    """The attachments of part `name` to `carriers`, at most one per axis. A face against parts
    that neither carry it nor hold its ends is dropped: following them could pull the part off
    what does (a back panel flush with a plinth, held between the sides)."""
    box = boxes[name]
    near = [c for c in carriers if box.touches(boxes[c], tol)]
    out = []
    for axis in range(3):
        found = _span(name, box, near, boxes, axis, tol) or _rest(name, box, near, boxes, axis, tol)
        if found:
            out.append(found)
    held = {s for a in out if a.kind != "hangs_from" for s in a.supports}
    return [a for a in out if a.kind != "hangs_from" or not held or set(a.supports) <= held]


def _rest(name, box, near, boxes, axis, tol):
    """`name` against the face of the parts beside it along `axis`: on top of them (z), or
    covered by their face (any axis, the part smaller than its support)."""
    for side in (-1, 1):  # -1: the part's low face meets its supports' high faces
        found = [c for c in near if _against(box, boxes[c], axis, side, tol)]
        if axis != 2 or side != -1:
            found = [c for c in found if box.covered_by(boxes[c], axis, tol) or _is_panel(box, axis)]
        if not found:
            continue
        faces = [_face(boxes[c], axis, -side) for c in found]
        best = max(faces) if side < 0 else min(faces)
        on = tuple(Support(c, face_of(axis, -side)) for c, f in zip(found, faces) if abs(f - best) <= tol)
        kind = "rests_on" if (axis, side) == (2, -1) else "hangs_from"
        return Attachment(kind, name, on, (_rounded(_face(box, axis, side) - best),), face=face_of(axis, side))
    return None


def _is_panel(box, axis):
    """True when the box is a panel across `axis`: at most half as thick as its narrower side (a door)."""
    sizes = [box.hi[k] - box.lo[k] for k in range(3)]
    return sizes[axis] * 2 <= min(sizes[k] for k in range(3) if k != axis)


def _against(box, other, axis, side, tol):
    """True when `box` sits on `other`'s side `-side` along `axis`: its face `side` inside or at `other`'s far face."""
    lo, hi = box.lo[axis], box.hi[axis]
    if side < 0:
        return other.lo[axis] < lo - tol and lo <= other.hi[axis] + tol and hi > other.hi[axis] + tol
    return other.hi[axis] > hi + tol and hi >= other.lo[axis] - tol and lo < other.lo[axis] - tol


def _face(box, axis, side):
    return box.hi[axis] if side > 0 else box.lo[axis]


def _span(name, box, near, boxes, axis, tol):
    """`name` reaching from one carrier to another along `axis`, each end inside or at its carrier."""
    ends = []
    for side in (-1, 1):
        end = _face(box, axis, side)
        holding = [c for c in near if boxes[c].lo[axis] - tol <= end <= boxes[c].hi[axis] + tol
                   and side * (_centre(boxes[c], axis) - _centre(box, axis)) > 0
                   and side * (_face(boxes[c], axis, -side) - _face(box, axis, -side)) > tol]  # not alongside
        if not holding:
            return None
        ends.append(holding)
    low, high = ends
    pairs = [(a, b) for a in low for b in high if a != b and _centre(boxes[a], axis) < _centre(boxes[b], axis)]
    if not pairs:
        return None
    a, b = pairs[0]
    on, offsets = [], []
    for c, side in ((a, -1), (b, 1)):
        face_side = _nearest_side(boxes[c], axis, _face(box, axis, side), facing=side)
        on.append(Support(c, face_of(axis, face_side)))
        offsets.append(_rounded(_face(box, axis, side) - _face(boxes[c], axis, face_side)))
    return Attachment("spans", name, tuple(on), tuple(offsets), axis=AXES[axis])


def _rounded(offset):
    """An offset without the float noise of the corner arithmetic (to a nanometre)."""
    return round(offset, 6) + 0.0


def _centre(box, axis):
    return (box.lo[axis] + box.hi[axis]) / 2.0


def _nearest_side(box, axis, point, facing):
    """The side of the face of `box` nearest to `point`; on a tie the one facing the span (-facing)."""
    low, high = abs(point - box.lo[axis]), abs(point - box.hi[axis])
    if abs(low - high) <= 1e-9:
        return -facing
    return -1 if low < high else 1


# ----------------------------------------------------------------------------- across a span


@dataclass(frozen=True)
class Across:
    """A spanning part held on its first support across the span: along world `axis`, its `side`
    (-1 low face, 0 middle, +1 high face) stays at the support's same side plus `offset` mm."""

    part: str
    support: str
    axis: int
    side: int
    offset: float


def across(prog, found, tol=TOLERANCE):
    """Where the spanning parts of `found` (attachments of `prog`) stay across their spans: along
    each horizontal axis no attachment drives, a part that only its supports and the parts it
    carries touch follows the nearest of its first support's faces or its middle (a stretcher
    on the middle of its legs moves with them when they move in). A part that others touch is
    left where they hold it (a shelf against the back panel); heights are left to what rests,
    hangs and spans vertically."""
    boxes = {p.name: part_box(p) for p in prog.parts}
    held = {(a.part, a.axis_index) for a in found}
    out = {}
    for a in found:
        support = a.on[0].part
        if a.kind != "spans" or not _joined_only(a.part, found, boxes, tol):
            continue
        mine, theirs = boxes[a.part], boxes[support]
        for axis in (0, 1):
            if (a.part, axis) not in held and (a.part, axis) not in out:
                side = min((0, -1, 1), key=lambda s: abs(_level(mine, axis, s) - _level(theirs, axis, s)))
                out[(a.part, axis)] = Across(a.part, support, axis, side,
                                             _rounded(_level(mine, axis, side) - _level(theirs, axis, side)))
    return tuple(out.values())


def _joined_only(part, found, boxes, tol):
    """True when every part touching `part` is one of its supports or one it carries."""
    joined = {s for a in found if a.part == part for s in a.supports} | {a.part for a in found if part in a.supports}
    return all(name in joined for name, box in boxes.items() if name != part and box.touches(boxes[part], tol))


def _level(box, axis, side):
    """The box's face `side` along `axis`, or its middle for side 0."""
    return _centre(box, axis) if side == 0 else _face(box, axis, side)
