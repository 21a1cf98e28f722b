"""Contact repair: parts that furniture fixes together are made to touch, from the program's numbers.

Stage 2 and the fit leave parts a little off: legs stop short of the seat or float over the
floor, a stretcher ends before the leg, a slat hangs under its rail, a turned leg's foot stands
beside it. `repair` closes those gaps with these rules, in this order:
0. whole parts: an extrusion of a part that its other extrusions do not touch (a leg's foot, a
   caster's post) is extended to them if it is a member pointing at them, else moved onto them;
1. floor: a ground part (leg, foot, caster, base, side panel …) whose bottom is within
   FLOOR_FACTOR x tolerance of the object's height from z = 0 gets its bottom on z = 0, unless
   a ground part under it carries it, or other ground parts of its piece stand on the floor
   while none of its label does (a cabinet's sides on legs stay up); and a ground part on the
   floor reaches up to a part right above it, within tolerance x the object's size;
2. ends: a long thin member held only at one end (a leg on the floor, a stretcher in one leg)
   whose free end stops within tolerance x the object's size of another part is extended to it,
   and so is a board held by a support at one end only (a shelf slid off one side) towards the
   support at its other end;
3. one piece: while the object is several pieces (parts touch when their prisms overlap), the
   nearest two pieces within JOIN_FACTOR x that distance are joined: a member pointing at the
   other piece, or a part rising from the floor towards it, is extended; otherwise the smaller
   piece is moved (one on the floor slides along it if that is enough). Pieces further apart
   are a wrong prediction rather than a gap, and are left (and reported) for the fit.
Snapped parts reach OVERLAP mm into what they touch, so the kernel fuses them.

Geometry comes from the program's numbers alone, no CadQuery: each extrusion is a convex prism
(its profile's hull times its extent; a profile its hull fits loosely, an L or a band, is cut in
slabs first), and contacts are separating-axis tests between prisms. A snap is then checked on
the real profiles (holes and cuts as they are) and pushed a little deeper where the prism was
too generous. A change to a part is carried to its copies as `parameters.plan` links them (equal
numbers stay equal, negated stay negated, turned copies turn with it), and a part or piece the
program's mirror plane or rotation axis maps onto itself only moves in ways that keep it so. A
step that would make a part invalid, or split the object into more pieces, is undone and
reported as skipped.
"""

import functools
import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from freecad_img2cad import program, regularise

TOLERANCE = 0.05  # gaps up to this share of the object's largest side are closed
FLOOR_FACTOR = 2.0  # ground parts this many tolerances of the height above (or below) z = 0 go to it
JOIN_FACTOR = 3.0  # separate pieces this many tolerances of the size apart are still joined
OVERLAP = 0.5  # mm a snapped part reaches into the part it touches
TOUCH = 1e-3  # mm: prisms this close touch
END_CAP = 1.0  # mm: the slab at a member's end that must touch something for the end to be held
END_SHARE = 0.25  # a board is held at an end by a part overlapping at most this share of it, in that end's quarter
MEMBER_RATIO = 3.0  # a prism this many times longer than its next side is a member (leg, rail, slat)
ALIGNED = math.cos(math.radians(30.0))  # a member this close to the gap's direction is extended
UPRIGHT = math.cos(math.radians(45.0))  # a sketch axis this close to vertical carries a part up from the floor
SELF_SYMMETRIC = 0.01  # of the size: a prism centre this close to the mirror plane / axis maps onto itself
DIRECTIONS = 8  # a profile with this many edge directions or fewer gets a hull along its own edges
LOOSE_HULL = 1.2  # a profile whose hull is this much larger (an L, a band, an arch) is also cut in slabs
SLABS = 4  # slabs a loose profile is cut in (and a loose slab again), each with its own hull, for contacts
MAX_ATTEMPTS = 200  # joining steps tried at most (each accepted one removes a piece)
SPANNING = {  # boards that span between two supports, and the supports by role (a side and a divider hold alike)
    "chair": ((), {}),
    "table": (("shelf",), {"leg": "leg", "pedestal": "leg"}),
    "storagefurniture": (("shelf", "bottom", "top", "divider"),
                         {"side_panel": "side", "divider": "side", "frame": "post"}),
}
GROUND_LABELS = {
    "chair": {"leg", "foot", "caster"},
    "table": {"leg", "pedestal", "base", "foot"},
    "storagefurniture": {"side_panel", "plinth", "leg"},  # not frame: a rack's posts, but also a face frame's stiles
}


def repair(prog, tolerance=TOLERANCE):
    """(program, report): `prog` with its contacts closed, and what was done.

    `tolerance` is the share of the object's largest side up to which a gap counts as a contact
    to close (see the module docstring for the floor and joining limits). The program comes back
    unchanged (the same object) when nothing needed closing. The report is JSON-ready:
    {"changes": [{"parts", "rule" (part, floor, carry, end, join), "action" (extend, translate), "mm",
    "direction", "why", "extrusion"?, "linked"? (copies that followed)}], "skipped": [{..., "reason"}],
    "pieces": {"before", "after"}} (pieces as the prisms see them)."""
    scene = _Scene(prog, tolerance)
    before = scene.piece_count()
    scene.hold_parts_together()
    scene.ground()
    scene.carry()
    scene.land_ends()
    scene.join_pieces()
    repaired = scene.program()
    return repaired, {"changes": scene.changes, "skipped": scene.skipped,
                      "pieces": {"before": before, "after": scene.piece_count()}}


# ----------------------------------------------------------------------------- prisms

_ANGLES = np.radians(np.arange(8) * 22.5)  # the hull's side normals (and their opposites) for many-sided profiles


@functools.lru_cache(maxsize=4096)
def _matrix(rotation):
    """The sketch plane's rotation matrix (columns u, v, normal) for (yaw, pitch, roll), kept."""
    return np.array(program.Plane(rotation=rotation).matrix, float)


class _Prism:
    """One extrusion's solid, or a little more: its profile's hull (sides along the profile's own edge
    directions when it has few, else every 22.5 degrees of the sketch plane: 2 % wide of circles)
    times its extent, with its bounding box (centre, axes: columns sketch u, v, normal; half sides)
    for the quick tests, and `slices`: prisms of slabs of a profile its hull fits loosely (else just
    itself), for contacts."""

    __slots__ = ("extrusion", "origin", "axes", "local", "sides", "points", "normals", "edges", "centre", "half",
                 "bottom", "slices")

    def __init__(self, extrusion, origin, axes, local, sides, bottom=None, slices=None):
        self.extrusion, self.origin, self.axes, self.local, self.sides = extrusion, origin, axes, local, sides
        self.points = origin + local @ axes.T
        along = np.stack([np.cos(sides), np.sin(sides)], axis=1) @ axes[:, :2].T  # the hull's side normals
        across = np.stack([-np.sin(sides), np.cos(sides)], axis=1) @ axes[:, :2].T  # and edge directions
        self.normals, self.edges = np.vstack([along, axes[:, 2]]), np.vstack([across, axes[:, 2]])
        lo, hi = local.min(axis=0), local.max(axis=0)
        self.centre, self.half = origin + axes @ ((lo + hi) / 2.0), (hi - lo) / 2.0
        self.bottom = bottom  # lowest z of the profile's own prism (the hull's corners stick out a little)
        self.slices = slices or [self]

    def grown(self, axis, side, amount):
        """Longer by `amount` at its `side` (+1 / -1) end along its own `axis`, as `_extended` makes it."""
        local = self.local.copy()
        middle = (local[:, axis].min() + local[:, axis].max()) / 2.0
        local[side * (local[:, axis] - middle) > 0, axis] += side * amount
        return _Prism(self.extrusion, self.origin, self.axes, local, self.sides)

    def shifted(self, shift):
        return _Prism(self.extrusion, self.origin + shift, self.axes, self.local, self.sides,
                      slices=[s.shifted(shift) for s in self.slices] if self.slices[0] is not self else None)

    def cap(self, axis, side):
        """The slab at its `side` end along `axis`, END_CAP thick."""
        local = self.local.copy()
        lo, hi = local[:, axis].min(), local[:, axis].max()
        depth = min(END_CAP, hi - lo)
        local[:, axis] = np.maximum(local[:, axis], hi - depth) if side > 0 else np.minimum(local[:, axis], lo + depth)
        return _Prism(self.extrusion, self.origin, self.axes, local, self.sides)


def _hull(poly):
    """((16, 2) corners, (8,) side normal angles) of the hull of `poly`: sides along its own edge
    directions if it has few, else every 22.5 degrees. Both are padded by repeats (harmless to the
    separating-axis test)."""
    edges = np.concatenate([poly[1:], poly[:1]]) - poly
    edges = edges[np.hypot(edges[:, 0], edges[:, 1]) > 1e-6]
    own = np.unique(np.round(np.mod(np.arctan2(edges[:, 1], edges[:, 0]) + np.pi / 2, np.pi), 9))
    sides = own if 2 <= len(own) <= DIRECTIONS else _ANGLES
    angles = np.sort(np.concatenate([sides, sides + np.pi]))
    n = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # outward normals, counter-clockwise
    h = (poly @ n.T).max(axis=0)  # how far each side lies out
    n1, h1 = np.concatenate([n[1:], n[:1]]), np.concatenate([h[1:], h[:1]])  # the next side
    det = n[:, 0] * n1[:, 1] - n[:, 1] * n1[:, 0]
    corners = np.stack([h * n1[:, 1] - h1 * n[:, 1], h1 * n[:, 0] - h * n1[:, 0]], axis=1) / det[:, None]
    corners = np.vstack([corners, np.repeat(corners[-1:], 16 - len(corners), axis=0)])
    return corners, np.concatenate([sides, np.repeat(sides[-1:], 8 - len(sides))])


def _lifted(corners, lo, hi):
    """(32, 3) sketch-frame corners of the prism of 2-D `corners` from lo to hi along the normal."""
    out = np.empty((32, 3))
    out[:16, :2], out[16:, :2], out[:16, 2], out[16:, 2] = corners, corners, lo, hi
    return out


@functools.lru_cache(maxsize=4096)
def _outlines(loop):
    """(polygon, its hull, the hulls of its pieces or None) of an outer loop in its sketch plane, kept:
    copies share profiles, and the fit repairs the same program again and again."""
    poly = np.array(loop.polygon(), float)
    pieces = _pieces(poly)
    return poly, _hull(poly), [_hull(piece) for piece in pieces] if len(pieces) > 1 else None


def _area(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(x @ np.concatenate([y[1:], y[:1]]) - y @ np.concatenate([x[1:], x[:1]])))


def _clipped(poly, axis, value, side):
    """The polygon's part where side * (coordinate `axis` - value) >= 0 (Sutherland-Hodgman)."""
    d = side * (poly[:, axis] - value)
    following, d_next = np.concatenate([poly[1:], poly[:1]]), np.concatenate([d[1:], d[:1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing = poly + (following - poly) * (d / (d - d_next))[:, None]
    points = np.stack([poly, crossing], axis=1).reshape(-1, 2)  # each corner, then where its edge crosses
    keep = np.stack([d >= 0, d * d_next < 0], axis=1).reshape(-1)
    return points[keep]


def _pieces(poly, depth=2):
    """The polygon, or when its hull fits it loosely (an L, a band) SLABS slabs of it across the axis
    whose slabs fit best, each cut again the same way down to `depth` levels."""
    if depth == 0 or _area(_hull(poly)[0]) <= LOOSE_HULL * _area(poly):
        return [poly]
    best = None
    for axis in (0, 1):
        cuts = np.linspace(poly[:, axis].min(), poly[:, axis].max(), SLABS + 1)
        slabs = [_clipped(_clipped(poly, axis, a, 1), axis, b, -1) for a, b in zip(cuts[:-1], cuts[1:])]
        slabs = [slab for slab in slabs if len(slab) >= 3 and _area(slab) > 0]
        spread = sum(_area(_hull(slab)[0]) for slab in slabs)
        if best is None or spread < best[0]:
            best = (spread, slabs)
    return [piece for slab in best[1] for piece in _pieces(slab, depth - 1)]


def _prisms(part):
    out = []
    for j, ext in enumerate(part.extrusions):
        if ext.operation == "cut":
            continue
        poly, (corners, sides), pieces = _outlines(ext.profile.outer)
        lo, hi = ext.extent.span()
        axes, origin = _matrix(ext.plane.rotation), np.array(ext.plane.origin, float)
        slices = [_Prism(j, origin, axes, _lifted(c, lo, hi), a) for c, a in pieces] if pieces else None
        z = origin[2] + poly @ axes[2, :2]
        bottom = float(z.min() + min(lo * axes[2, 2], hi * axes[2, 2]))
        out.append(_Prism(j, origin, axes, _lifted(corners, lo, hi), sides, bottom, slices))
    return out


def _cross(p, q):
    """Every cross product of the rows of p (n, a, 3) with those of q (n, b, 3): (n, a * b, 3)."""
    p, q = p[:, :, None, :], q[:, None, :, :]
    out = np.stack([p[..., 1] * q[..., 2] - p[..., 2] * q[..., 1], p[..., 2] * q[..., 0] - p[..., 0] * q[..., 2],
                    p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]], axis=-1)
    return out.reshape(len(out), -1, 3)


def _best_axis(axes, sep, ahead):
    """(largest separation, its unit axis pointing from the first shape to the second) per pair."""
    best = np.argmax(sep, axis=1)
    rows = np.arange(len(sep))
    return sep[rows, best], axes[rows, best] * np.where(ahead[rows, best], 1.0, -1.0)[:, None]


class _Stack:
    """Prisms as arrays, for the vectorised tests."""

    FIELDS = ("centre", "axes", "half", "points", "normals", "edges")

    def __init__(self, prisms=(), **arrays):
        for name, shape in zip(self.FIELDS, ((3,), (3, 3), (3,), (32, 3), (9, 3), (9, 3))):
            value = arrays[name] if arrays else np.array([getattr(p, name) for p in prisms]).reshape((-1,) + shape)
            setattr(self, name, value)

    def __len__(self):
        return len(self.centre)

    def take(self, rows):
        return _Stack(**{name: getattr(self, name)[rows] for name in self.FIELDS})


def _box_separation(a, b):
    """Separating-axis test of the bounding boxes of prism pairs (stacks a, b): a lower bound of their gap."""
    r1, r2 = a.axes, b.axes
    rows1, rows2 = np.swapaxes(r1, 1, 2), np.swapaxes(r2, 1, 2)  # the boxes' axes as rows
    axes = np.concatenate([rows1, rows2, _cross(rows1, rows2)], axis=1)
    norm = np.sqrt((axes * axes).sum(axis=2))
    axes = axes / np.where(norm > 1e-3, norm, 1.0)[..., None]
    along = (axes @ (b.centre - a.centre)[:, :, None])[..., 0]
    reach = (np.abs(axes @ r1) * a.half[:, None, :]).sum(axis=2) + (np.abs(axes @ r2) * b.half[:, None, :]).sum(axis=2)
    return _best_axis(axes, np.where(norm > 1e-3, np.abs(along) - reach, -np.inf), along >= 0)


def _separation(a, b, near=np.inf):
    """(gap, unit axis from a[k] to b[k]) of prism pairs (stacks a, b) by the separating-axis test (face
    normals and edge cross products): a positive gap is the widest clearance along an axis, a negative
    one the shallowest overlap. Pairs whose boxes are further apart than `near` keep the boxes' gap."""
    gaps, directions = _box_separation(a, b)
    close = np.nonzero(gaps <= near)[0]
    if len(close):
        axes = np.concatenate([a.normals[close], b.normals[close], _cross(a.edges[close], b.edges[close])], axis=1)
        norm = np.sqrt((axes * axes).sum(axis=2))
        axes = axes / np.where(norm > 1e-3, norm, 1.0)[..., None]
        ta, tb = a.points[close] @ np.swapaxes(axes, 1, 2), b.points[close] @ np.swapaxes(axes, 1, 2)
        ahead, behind = tb.min(axis=1) - ta.max(axis=1), ta.min(axis=1) - tb.max(axis=1)
        gaps[close], directions[close] = _best_axis(axes, np.where(norm > 1e-3, np.maximum(ahead, behind), -np.inf),
                                                    ahead >= behind)
    return gaps, directions


def _gaps(prism, others, near=np.inf):
    """(gaps, directions) from one prism to each of `others` (a stack or a list of prisms)."""
    others = others if isinstance(others, _Stack) else _Stack(others)
    return _separation(_Stack([prism]).take(np.zeros(len(others), int)), others, near)


def _reach(prism, axis, side, targets, limit):
    """(least growth at `side` along `axis` that makes the prism touch one of `targets` (a stack),
    index of that target), or None when even `limit` does not: gaps only shrink as it grows, so bisect."""
    targets = targets if isinstance(targets, _Stack) else _Stack(targets)
    if not len(targets) or limit <= 0:
        return None
    hit = np.nonzero(_gaps(prism.grown(axis, side, limit), targets, near=0.0)[0] <= 0.0)[0]
    if not len(hit):
        return None
    candidates = targets.take(hit)
    lo, hi = 0.0, limit
    while hi - lo > TOUCH:
        mid = (lo + hi) / 2.0
        if np.min(_gaps(prism.grown(axis, side, mid), candidates, near=0.0)[0]) <= 0.0:
            hi = mid
        else:
            lo = mid
    return hi, int(hit[int(np.argmin(_gaps(prism.grown(axis, side, hi), candidates)[0]))])


# ----------------------------------------------------------------------------- the real solids


def _in_loop(points, poly):
    """Which 2-D points lie inside the polygon (crossing number)."""
    x, y = points[:, :1], points[:, 1:2]
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing = ((y0 > y) != (y1 > y)) & (x < x0 + (y - y0) * (x1 - x0) / (y1 - y0))
    return crossing.sum(axis=1) % 2 == 1


def _near_loop(points, poly, distance):
    """Which 2-D points lie within `distance` of the polygon's edges."""
    a, b = poly[None], np.concatenate([poly[1:], poly[:1]])[None]
    t = np.clip(np.einsum("pek,pek->pe", points[:, None] - a, b - a) / np.maximum(((b - a) ** 2).sum(axis=2), 1e-12), 0, 1)
    return (np.linalg.norm(points[:, None] - (a + t[..., None] * (b - a)), axis=2) <= distance).any(axis=1)


def _in_extrusion(ext, points, margin):
    """Which world points lie inside the extrusion's solid: deeper than `margin`, or for a negative
    margin also on its surface or that close outside it (touching faces fuse too)."""
    local = (points - np.array(ext.plane.origin, float)) @ _matrix(ext.plane.rotation)
    lo, hi = ext.extent.span()
    outer = _outlines(ext.profile.outer)[0]
    near = ((local[:, 2] > lo + margin) & (local[:, 2] < hi - margin)
            & np.all((local[:, :2] >= outer.min(axis=0) - TOUCH) & (local[:, :2] <= outer.max(axis=0) + TOUCH), axis=1))
    rows = np.nonzero(near)[0]
    uv = local[rows, :2]
    inside = _in_loop(uv, outer)
    if margin < 0:
        inside[~inside] = _near_loop(uv[~inside], outer, -margin)
    for hole in ext.profile.holes:
        poly = np.array(hole.polygon(), float)
        in_hole = _in_loop(uv, poly)
        inside &= ~(in_hole & ~_near_loop(uv, poly, -margin)) if margin < 0 else ~in_hole
    out = np.zeros(len(points), bool)
    out[rows[inside]] = True
    return out


def _surface_points(part, spacing, lo, hi):
    """Points on the part's solid about `spacing` apart (its outer loops, edges cut finer, at heights
    along the extent), near the box lo..hi only, and not inside the part's own cuts."""
    box = np.array([[(lo, hi)[x][0], (lo, hi)[y][1], (lo, hi)[z][2]] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    out = []
    for e in part.extrusions:
        if e.operation == "cut":
            continue
        axes, origin = _matrix(e.plane.rotation), np.array(e.plane.origin, float)
        near = (box - origin) @ axes  # the box in the sketch frame
        near_lo, near_hi = near.min(axis=0) - spacing, near.max(axis=0) + spacing
        poly = _outlines(e.profile.outer)[0]
        edges = np.concatenate([poly[1:], poly[:1]]) - poly
        steps = np.ceil(np.hypot(*edges.T) / spacing).astype(int)
        edge = np.repeat(np.arange(len(poly)), steps)
        t = (np.arange(steps.sum()) - np.repeat(np.cumsum(steps) - steps, steps)) / steps[edge]
        ring = poly[edge] + edges[edge] * t[:, None]
        ring = ring[np.all((ring >= near_lo[:2]) & (ring <= near_hi[:2]), axis=1)]
        bottom, top = e.extent.span()
        heights = np.linspace(bottom, top, int(np.ceil((top - bottom) / spacing)) + 1)
        heights = heights[(heights >= near_lo[2]) & (heights <= near_hi[2])]
        local = np.c_[np.repeat(ring, len(heights), axis=0), np.tile(heights, len(ring))]
        out.append(origin + local @ axes.T)
    points = np.vstack(out)
    for e in part.extrusions:
        if e.operation == "cut":
            points = points[~_in_extrusion(e, points, TOUCH)]
    return points


def _in_part(part, points):
    """Which world points lie in the part's solid or touch it (cuts taken off in order)."""
    inside = np.zeros(len(points), bool)
    for e in part.extrusions:
        if e.operation == "cut":
            inside &= ~_in_extrusion(e, points, TOUCH)
        else:
            inside |= _in_extrusion(e, points, -TOUCH)
    return inside


def _extent_box(part):
    """(world lo, world hi, thinnest half side) of the part's solid extrusions."""
    corners, thinnest = [], np.inf
    for e in part.extrusions:
        if e.operation != "cut":
            poly = _outlines(e.profile.outer)[0]
            lo, hi = e.extent.span()
            (u0, v0), (u1, v1) = poly.min(axis=0), poly.max(axis=0)
            box = np.array([(u, v, w) for u in (u0, u1) for v in (v0, v1) for w in (lo, hi)])
            corners.append(np.array(e.plane.origin, float) + box @ _matrix(e.plane.rotation).T)
            thinnest = min(thinnest, (u1 - u0) / 2, (v1 - v0) / 2, (hi - lo) / 2)
    corners = np.vstack(corners)
    return corners.min(axis=0), corners.max(axis=0), thinnest


def _fused(a, b):
    """True when parts a and b really overlap or touch (profiles, holes and cuts as they are), so the
    kernel fuses them: a point of one, sampled at half the thinnest side of either, lies in the other."""
    (lo_a, hi_a, thin_a), (lo_b, hi_b, thin_b) = _extent_box(a), _extent_box(b)
    spacing = max(0.5, min(thin_a, thin_b))
    return bool(_in_part(b, _surface_points(a, spacing, lo_b - spacing, hi_b + spacing)).any()
                or _in_part(a, _surface_points(b, spacing, lo_a - spacing, hi_a + spacing)).any())


def _closing_shift(x, y, keep=np.ones(3)):
    """The move of prism x (its components along `keep` only) that makes it reach OVERLAP into prism
    y: along the separating axis, again while another axis still separates them."""
    steps = []
    for _ in range(4):
        gap, direction = _gaps(x.shifted(sum(steps, np.zeros(3))), [y])
        step = direction[0] * keep
        if gap[0] <= -OVERLAP / 2.0 or np.linalg.norm(step) < 0.1:
            break
        steps.append((gap[0] + OVERLAP) * step / float(step @ step))
    shift = sum(steps, np.zeros(3))
    if steps and np.linalg.norm(shift) > 2 * np.linalg.norm(steps[0]):
        return steps[0]  # the separating axis kept changing: a long detour is no repair
    return shift


def _alone(part, j):
    """Extrusion j of the part as a part of its own."""
    return program.Part(part.label, part.instance, (part.extrusions[j],))


def _groups(part, fused):
    """The part's solid extrusions in groups that really overlap (`fused` tells for two parts): a sound
    part is one group, a turned leg whose foot stage 2 put beside it is two."""
    prisms = _prisms(part)
    group = {p.extrusion: {p.extrusion} for p in prisms}
    for a, pa in enumerate(prisms):
        for pb in prisms[a + 1:]:
            ga, gb = group[pa.extrusion], group[pb.extrusion]
            if ga is not gb and min(float(np.min(_gaps(x, pb.slices)[0])) for x in pa.slices) <= TOUCH \
                    and fused(_alone(part, pa.extrusion), _alone(part, pb.extrusion)):
                ga |= gb
                for j in gb:
                    group[j] = ga
    return list({id(g): sorted(g) for g in group.values()}.values())


# ----------------------------------------------------------------------------- edits of a part


def _numbers(part):
    """The part's numbers in the order of its spreadsheet cells (parameters.py), plus distance2."""
    out = []
    for e in part.extrusions:
        out += list(e.plane.origin) + list(e.plane.rotation) + [e.extent.distance, e.extent.distance2]
        for loop in e.profile.loops:
            for c in loop.curves:
                if isinstance(c, program.Circle):
                    out += [c.center[0], c.center[1], c.radius]
                else:
                    out += list(c.end) + ([c.sweep] if isinstance(c, program.Arc) else [])
    return np.array(out, float)


def _origin_offsets(part):
    """Index of each extrusion's origin x in `_numbers`."""
    offsets, k = [], 0
    for e in part.extrusions:
        offsets.append(k)
        k += 8 + sum(2 if isinstance(c, program.Line) else 3 for lp in e.profile.loops for c in lp.curves)
    return offsets


def _with_numbers(part, values):
    """Inverse of `_numbers`: the part with these numbers (a loop's start is its last curve's end)."""
    it = iter(float(v) for v in values)

    def take(n):
        return tuple(next(it) for _ in range(n))

    extrusions = []
    for e in part.extrusions:
        origin, rotation, (d1, d2) = take(3), take(3), take(2)
        loops = []
        for loop in e.profile.loops:
            curves = []
            for c in loop.curves:
                if isinstance(c, program.Circle):
                    cx, cy, r = take(3)
                    curves.append(program.Circle((cx, cy), r))
                elif isinstance(c, program.Arc):
                    x, y, sweep = take(3)
                    curves.append(program.Arc((x, y), sweep))
                else:
                    curves.append(program.Line(take(2)))
            loops.append(program.Loop(None if loop.is_circle else curves[-1].end, tuple(curves)))
        profile = program.Profile(loops[0], tuple(loops[1:]))
        extrusions.append(program.Extrusion(program.Plane(origin, rotation), profile,
                                            program.Extent(e.extent.type, d1, d2), e.operation))
    return program.Part(part.label, part.instance, tuple(extrusions))


def _translated(part, shift):
    return program.Part(part.label, part.instance, tuple(
        program.Extrusion(program.Plane(tuple(float(o + s) for o, s in zip(e.plane.origin, shift)), e.plane.rotation),
                          e.profile, e.extent, e.operation) for e in part.extrusions))


def _extended(part, j, axis, side, amount):
    """The part with extrusion j longer by `amount` (shorter when negative) at its `side` end along
    its sketch `axis` (2: the extent; 0, 1: the profile's far half moves), or None if it cannot be."""
    e = part.extrusions[j]
    if axis == 2:
        n = _matrix(e.plane.rotation)[:, 2]
        origin, (d1, d2) = np.array(e.plane.origin, float), (e.extent.distance, e.extent.distance2)
        if e.extent.type == "symmetric":
            d1, origin = d1 + amount / 2.0, origin + side * amount / 2.0 * n
        elif side > 0:
            d1 += amount
        elif e.extent.type == "two_sided":
            d2 += amount
        else:
            d1, origin = d1 + amount, origin - amount * n
        new = program.Extrusion(program.Plane(tuple(float(v) for v in origin), e.plane.rotation), e.profile,
                                program.Extent(e.extent.type, float(d1), float(d2)), e.operation)
    else:
        if e.profile.outer.is_circle:
            return None
        poly = np.array(e.profile.outer.polygon(), float)
        split = (poly[:, axis].min() + poly[:, axis].max()) / 2.0

        def moved(p):
            if (p[axis] - split) * side <= 0:
                return p
            q = list(p)
            q[axis] += side * amount
            return tuple(q)

        profile = program.Profile(e.profile.outer.mapped(moved), tuple(h.mapped(moved) for h in e.profile.holes))
        new = program.Extrusion(e.plane, profile, e.extent, e.operation)
    return program.Part(part.label, part.instance, part.extrusions[:j] + (new,) + part.extrusions[j + 1:])


def _valid(old, new, category):
    """True when part `new` (a change of `old`) passes program.validate. Moves and extents change only
    origins and distances, so the slow loop checks run only for a part whose profiles changed."""
    for e in new.extrusions:
        numbers = e.plane.origin + (e.extent.distance, e.extent.distance2)
        if not all(math.isfinite(v) and abs(v) <= program.MAX_COORD for v in numbers):
            return False
        too_short = e.extent.distance < program.MIN_LENGTH
        if too_short or e.extent.type == "two_sided" and e.extent.distance2 < program.MIN_LENGTH:
            return False
    if all(a.profile == b.profile for a, b in zip(old.extrusions, new.extrusions)):
        return True
    try:
        program.validate(program.Program(category, (new,)))
        return True
    except program.ProgramError:
        return False


# ----------------------------------------------------------------------------- links between copies


def _rotation(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array(((c, -s), (s, c)))


class _Links:
    """Which numbers of which parts follow which, as `parameters.links` links them: a copy's number
    follows a number of its first instance (equal or negated; a mirrored profile's in reverse
    order) when parameters.plan writes it as a formula, and a turned copy's origins turn with it."""

    def __init__(self, prog):
        links, planned = regularise.copy_links(prog)
        self.master = {i: links[i].master if i in links else i for i in range(len(prog.parts))}
        self.parts = prog.parts
        self.members = {}
        self.signs = {}  # copy -> +1 / -1 / 0 (its own) per number
        self.sources = {}  # copy -> the index of the first instance's number each of its numbers follows
        self.turns = {}  # copy -> (turn in degrees, origin offsets of its turned extrusions)
        for i, m in self.master.items():
            self.members.setdefault(m, []).append(i)
            if i == m:
                continue
            copy_index = _number_index(planned.parts[i].extrusions)
            master_index = _number_index(planned.parts[m].extrusions)
            count = len(_numbers(prog.parts[i]))
            signs, sources = np.zeros(count), np.arange(count)
            for alias, (source, sign) in regularise.follows(links[i]).items():
                signs[copy_index[alias]], sources[copy_index[alias]] = sign, master_index[source]
            turned = _origin_offsets(prog.parts[i]) if links[i].turn is not None else []
            self.signs[i], self.sources[i] = signs, sources
            self.turns[i] = (links[i].turn, turned)

    def shared_axes(self, group):
        """(3,) 1 for each world axis on which a rigid shift keeps the links among `group`'s parts: 0
        where two of them mirror each other's origin (opposite signs) or turn about z."""
        keep = np.ones(3)
        by_first = {}
        for p in group:
            by_first.setdefault(self.master[p], []).append(p)
        for m, members in by_first.items():
            if len(members) < 2:
                continue
            if any(self.turns[p][1] for p in members if p != m):
                keep[:2] = 0.0
            for o in _origin_offsets(self.parts[m]):
                signs = np.array([[self.sign(p, o + a) for a in range(3)] for p in members])
                keep[(signs > 0).any(axis=0) & (signs < 0).any(axis=0)] = 0.0
        return keep

    def sign(self, part, index):
        return 1.0 if self.master[part] == part else self.signs[part][index]

    def spread(self, index, delta):
        """{part index: change of its numbers} when part `index` changes by `delta`."""
        m = self.master[index]
        own = delta.copy()
        first = np.zeros_like(delta)  # the first instance's change
        if index == m:
            first, own = delta, np.zeros_like(delta)
        else:
            turn, turned = self.turns[index]
            for o in turned:
                first[o:o + 2] = _rotation(-turn) @ delta[o:o + 2]
                own[o:o + 2] = 0.0
            linked = self.signs[index] != 0
            first[self.sources[index][linked]] = (self.signs[index] * delta)[linked]
            own[linked] = 0.0
        out = {}
        for c in self.members[m]:
            change = first.copy() if c == m else self.signs[c] * first[self.sources[c]]
            if c != m:
                turn, turned = self.turns[c]
                for o in turned:
                    change[o:o + 2] = _rotation(turn) @ first[o:o + 2]
            if c == index:
                change = change + own
            if np.any(change != 0.0):
                out[c] = change
        return out


def _number_index(extrusions):
    """alias -> index in `_numbers` of a part's cells (parameters.ExtrusionCells per extrusion)."""
    out = {}
    k = 0
    for e in extrusions:
        for key in ("ox", "oy", "oz", "yaw", "pitch", "roll", "d1", "d2"):
            if key in e.aliases:
                out[e.aliases[key]] = k
            k += 1
        for loop in e.loops:
            for curve in loop:
                for alias in curve.aliases.values():
                    out[alias] = k
                    k += 1
    return out


# ----------------------------------------------------------------------------- the scene


class _Contacts:
    """Every slice of every part (`owner`: its part, `row`: id -> index), their stack, and their gaps:
    exact where the slices' world boxes touch, elsewhere those boxes' gap (a lower bound). Prisms
    ignore cuts and holes, so two touching parts of which one has them (a handle in a drawer's
    recess, a leg in a foot ring's hole) are checked on the real solids."""

    def __init__(self, parts, prisms, fused):
        self.owner = np.array([i for i, ps in enumerate(prisms) for p in ps for _ in p.slices])
        self.solids = [s for ps in prisms for p in ps for s in p.slices]
        self.row = {id(s): n for n, s in enumerate(self.solids)}
        self.stack = _Stack(self.solids)
        lo, hi = self.stack.points.min(axis=1), self.stack.points.max(axis=1)
        gaps = np.maximum(lo[None] - hi[:, None], lo[:, None] - hi[None]).max(axis=2)
        gaps[self.owner[:, None] == self.owner[None, :]] = np.inf
        a, b = np.nonzero(np.triu(gaps <= TOUCH, 1))
        if len(a):
            gaps[a, b] = gaps[b, a] = _separation(self.stack.take(a), self.stack.take(b), TOUCH)[0]
        n = len(prisms)
        self.part_gaps = np.full((n, n), np.inf)
        np.minimum.at(self.part_gaps, (self.owner[:, None].repeat(len(self.owner), 1),
                                       self.owner[None, :].repeat(len(self.owner), 0)), gaps)
        hollow = [any(e.operation == "cut" or e.profile.holes for e in p.extrusions) for p in parts]
        for i, k in zip(*np.nonzero(np.triu(self.part_gaps <= TOUCH, 1))):
            if (hollow[i] or hollow[k]) and not fused(parts[i], parts[k]):
                self.part_gaps[i, k] = self.part_gaps[k, i] = 2 * TOUCH  # apart, a little
                for rows, columns in ((i, k), (k, i)):
                    block = np.ix_(self.owner == rows, self.owner == columns)
                    gaps[block] = np.maximum(gaps[block], 2 * TOUCH)
        self.gaps = gaps


class _Scene:
    """The program being repaired, its parts' prisms, and the report of what was done."""

    def __init__(self, prog, tolerance):
        self.prog = prog
        self.parts = list(prog.parts)
        self.prisms = [_prisms(p) for p in self.parts]
        self.links = _Links(prog)
        self.changes, self.skipped = [], []
        self._cache, self._exact, self._fusions = None, {}, {}
        corners = np.vstack([p.points for ps in self.prisms for p in ps])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        self.size = float(max(hi - lo))
        self.gap_limit = tolerance * self.size
        self.join_limit = JOIN_FACTOR * tolerance * self.size
        self.floor_limit = FLOOR_FACTOR * tolerance * float(hi[2] - min(lo[2], 0.0))

    def program(self):
        if self.parts == list(self.prog.parts):
            return self.prog
        return program.Program(self.prog.category, tuple(self.parts), self.prog.symmetry, dict(self.prog.metadata))

    # -- contacts

    def _contacts(self):
        """The contacts of every slice, kept until a change (see `_Contacts`)."""
        if self._cache is None:
            self._cache = _Contacts(self.parts, self.prisms, self.fused)
        return self._cache

    def fused(self, a, b):
        """_fused(a, b), kept for the whole repair: parts are values, and every step rebuilds the contacts."""
        if (a, b) not in self._fusions:
            self._fusions[a, b] = _fused(a, b)
        return self._fusions[a, b]

    def gap(self, i, k):
        """The exact gap between parts i and k (their nearest slices), kept until a change."""
        if (i, k) not in self._exact:
            c = self._contacts()
            rows, columns = np.nonzero(c.owner == i)[0], np.nonzero(c.owner == k)[0]
            a, b = np.repeat(rows, len(columns)), np.tile(columns, len(rows))
            self._exact[i, k] = float(np.min(_separation(c.stack.take(a), c.stack.take(b))[0]))
        return self._exact[i, k]

    def solids(self, i):
        """The slices of part i's prisms: what contact tests see of it."""
        return [s for p in self.prisms[i] for s in p.slices]

    def touching(self, prism):
        """(owner, slice) of every slice of another part that touches one of the prism's slices."""
        c = self._contacts()
        rows = [c.row[id(s)] for s in prism.slices]
        return [(int(c.owner[n]), c.solids[n]) for n in np.nonzero((c.gaps[rows] <= TOUCH).any(axis=0))[0]]

    def part_gaps(self):
        """(n, n) gaps between every two parts (inf on the diagonal): exact up to TOUCH, else lower bounds."""
        return self._contacts().part_gaps

    def pieces(self):
        """Piece number of every part (parts whose prisms touch are one piece)."""
        gaps = self.part_gaps()
        i, j = np.nonzero(gaps <= TOUCH)
        return connected_components(coo_matrix((np.ones(len(i)), (i, j)), shape=gaps.shape), directed=False)[1]

    def piece_count(self):
        return int(self.pieces().max()) + 1

    def bottom(self, i):
        return min(b.bottom for b in self.prisms[i])

    def on_floor(self, i):
        return abs(self.bottom(i)) <= TOUCH

    def others(self, exclude):
        """(owner of each, stack) of the slices of the parts not in `exclude`."""
        c = self._contacts()
        rows = np.array([n for n, k in enumerate(c.owner) if k not in exclude], int)
        return c.owner[rows], c.stack.take(rows)

    def free_end(self, i, prism, axis, side):
        """True when nothing touches the end slab of the prism, and it does not stand on the floor."""
        if prism.axes[2, axis] * side < 0 and prism.bottom <= TOUCH:
            return False
        near = [other for _, other in self.touching(prism)]  # the cap only touches what touches the prism
        return not near or np.min(_gaps(prism.cap(axis, side), near, near=TOUCH)[0]) > TOUCH

    def _spans(self, prism):
        """For each axis of the prism: the (low, high, part) stretches of it, relative to its centre, that
        touching prisms of other parts (part None: the floor) cover, and the prism's half length."""
        touching = self.touching(prism)
        for axis in range(3):
            u, length = prism.axes[:, axis], prism.half[axis]
            spans = []
            for k, other in touching:
                at, reach = float((other.centre - prism.centre) @ u), float(np.abs(other.axes.T @ u) @ other.half)
                spans.append((max(at - reach, -length), min(at + reach, length), k))
            if prism.bottom <= TOUCH and abs(u[2]) > 1e-6:  # the floor holds the lower end
                end = -length if u[2] > 0 else length
                spans.append((end, end, None))
            yield spans, length

    def held(self, prism):
        """Per axis, the halves of the prism (-1, +1) that something holds: a touching part or the floor."""
        return [{s for lo, hi, _ in spans for s in (-1, 1) if max(s * lo, s * hi) > 0}
                for spans, _ in self._spans(prism)]

    def end_holds(self, prism, roles):
        """Per axis, {end (-1, +1): roles of the supports that hold the prism by overlapping a short stretch
        of its outer quarter there} (a side under a shelf's end; not the back panel along its width)."""
        out = []
        for spans, length in self._spans(prism):
            ends = {}
            for lo, hi, k in spans:
                role = roles.get(self.parts[k].label) if k is not None else None
                for s in (-1, 1):
                    if role and hi - lo <= END_SHARE * 2 * length and s * (lo + hi) / 2 >= (1 - 2 * END_SHARE) * length:
                        ends.setdefault(s, set()).add(role)
            out.append(ends)
        return out

    # -- applying a change

    def apply(self, changes, entry, must_join=False, keep_contacts=False, attempt=False):
        """Carry `changes` ({part index: new part}) to the linked copies and keep the result if every
        changed part stays valid and the object does not fall apart further (a join must remove a
        piece; with `keep_contacts`, no changed part may lose a contact). Report a kept change, and a
        refused one unless it was only an `attempt` (the caller has another way)."""
        before, touched = self.piece_count(), self.part_gaps() <= TOUCH
        new = {}
        for i, part in changes.items():  # in order: a later part only adds what its links did not carry
            current = new.get(i, _numbers(self.parts[i]))
            for k, delta in self.links.spread(i, _numbers(part) - current).items():
                new[k] = new.get(k, _numbers(self.parts[k])) + delta
        parts = {k: _with_numbers(self.parts[k], v) for k, v in new.items()}
        entry = dict(entry, parts=sorted(self.parts[k].name for k in changes))
        if not all(_valid(self.parts[k], p, self.prog.category) for k, p in parts.items()):
            if not attempt:
                self.skipped.append(dict(entry, reason="a changed part would be invalid"))
            return False
        saved = {k: (self.parts[k], self.prisms[k]) for k in parts}
        for k, p in parts.items():
            self.parts[k], self.prisms[k] = p, _prisms(p)
        self._cache, self._exact = None, {}
        after = self.piece_count()
        lost = keep_contacts and any(self.fused(saved[k][0], self.parts[j]) and not self.fused(self.parts[k], self.parts[j])
                                     for k in parts for j in np.nonzero(touched[k])[0] if j not in parts)
        if after > before or (must_join and after == before) or lost:
            for k, (p, b) in saved.items():
                self.parts[k], self.prisms[k] = p, b
            self._cache, self._exact = None, {}
            if not attempt:
                reason = ("a contact would be lost" if lost else
                          "the pieces would stay apart" if after == before else "the object would fall apart")
                self.skipped.append(dict(entry, reason=reason))
            return False
        linked = sorted(self.parts[k].name for k in parts if k not in changes)
        self.changes.append(dict(entry, linked=linked) if linked else entry)
        return True

    def _symmetry_vector(self, centre):
        """The mirror normal or rotation axis when it maps a prism centred at `centre` onto itself, else None."""
        s = self.prog.symmetry
        if s.type == "none":
            return None
        offset, v = centre - np.array(s.origin, float), np.array(s.vector, float)
        off = abs(offset @ v) if s.type == "reflection" else np.linalg.norm(offset - (offset @ v) * v)
        return v if off <= SELF_SYMMETRIC * self.size else None

    def extension(self, i, prism, axis, side, amount):
        """{i: part extended at one end}, at both ends when the part's mirror plane maps one end onto the
        other; None when the part cannot be extended so (a circle's side, a turn-symmetric part sideways)."""
        part = _extended(self.parts[i], prism.extrusion, axis, side, amount)
        v = self._symmetry_vector(prism.centre)
        if part is not None and v is not None:
            along = abs(prism.axes[:, axis] @ v)
            if self.prog.symmetry.type == "reflection" and along > 0.99:
                part = _extended(part, prism.extrusion, axis, -side, amount)
            elif self.prog.symmetry.type == "rotational" and along < 0.99:
                return None
        return None if part is None else {i: part}

    def rigid_shift(self, group, shift):
        """The shift of a group of parts, less the components that would move the group off a mirror
        plane or axis it sits on, or break a mirror or turn link between two of its parts."""
        centre = np.mean([b.centre for i in group for b in self.prisms[i]], axis=0)
        v = self._symmetry_vector(centre)
        if v is not None:
            shift = shift - (shift @ v) * v if self.prog.symmetry.type == "reflection" else (shift @ v) * v
        return shift * self.links.shared_axes(group)

    def fusing(self, i, k, make, amount):
        """(amount, change) for the least of `amount` and a few mm more (up to the gap limit) whose
        change `make(amount)` ({i: part} or None) really fuses part i with part k: the prisms ignore
        cuts and holes, and the hull of a curved or concave profile sticks out a little."""
        for extra in (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0):
            if extra > self.gap_limit:
                break
            change = make(amount + extra)
            if change is None:
                return None
            if self.fused(change[i], self.parts[k]):
                return amount + extra, change
        return None

    # -- rule 0: whole parts

    def hold_parts_together(self):
        for i in range(len(self.parts)):
            for _ in range(len(self.parts[i].extrusions)):  # one detached group a pass
                groups = _groups(self.parts[i], self.fused)
                if len(groups) < 2 or not self._rejoin(i, groups):
                    break

    def _rejoin(self, i, groups):
        """Join the group of part i's extrusions nearest to its largest group to it."""
        part, by_extrusion = self.parts[i], {p.extrusion: p for p in self.prisms[i]}

        def volume(group):
            return sum(np.prod(2 * by_extrusion[j].half) for j in group)

        main = max(groups, key=volume)
        targets = [y for m in main for y in by_extrusion[m].slices]
        nearest = []  # (gap, slice of a detached extrusion, nearest slice of the main group, direction)
        for j in (j for group in groups if group is not main for j in group):
            for x in by_extrusion[j].slices:
                gaps, directions = _gaps(x, targets)
                n = int(np.argmin(gaps))
                nearest.append((float(gaps[n]), x, targets[n], directions[n]))
        gap, x, y, direction = min(nearest, key=lambda t: t[0])
        group = next(g for g in groups if x.extrusion in g)
        why = "extrusion %d of %s stood %.1f mm off its extrusion %d" % (x.extrusion, part.name, gap, y.extrusion)

        def joined(change):
            return len(_groups(change[i], self.fused)) < len(groups)

        whole = by_extrusion[x.extrusion]
        axis = int(np.argmax(whole.half))
        along = float(whole.axes[:, axis] @ direction)
        if whole.half[axis] >= MEMBER_RATIO * np.sort(whole.half)[1] and abs(along) >= ALIGNED:
            side = 1 if along > 0 else -1
            found = _reach(whole, axis, side, by_extrusion[y.extrusion].slices, self.join_limit / abs(along))
            for extra in (0.0, 1.0, 2.0, 4.0, 8.0):
                change = found and self.extension(i, whole, axis, side, found[0] + OVERLAP + extra)
                if change and joined(change):
                    return self.apply(change, {"rule": "part", "action": "extend", "extrusion": x.extrusion,
                                               "mm": _mm(found[0] + OVERLAP + extra),
                                               "direction": _unit(side * whole.axes[:, axis]), "why": why})
        shift = _closing_shift(x, y, np.ones(3))
        length = float(np.linalg.norm(shift))
        for extra in (0.0, 1.0, 2.0, 4.0, 8.0):
            amount = shift * (1.0 + extra / max(length, 1e-9))
            moved = tuple(_translated(_alone(part, j), amount).extrusions[0] if j in group else e
                          for j, e in enumerate(part.extrusions))
            change = {i: program.Part(part.label, part.instance, moved)}
            if length > 0.0 and joined(change):
                return self.apply(change, {"rule": "part", "action": "translate", "extrusion": x.extrusion,
                                           "mm": _mm(length + extra), "direction": _unit(shift), "why": why})
        self.skipped.append({"parts": [part.name], "rule": "part", "why": why,
                             "reason": "no extension or move of that extrusion joined it"})
        return False

    # -- rule 1: the floor

    def ground(self):
        """Put floating ground parts on the floor: moved down if they keep every contact so (legs
        lifted whole), else extended down (legs that stopped short), else moved down anyway."""
        for i in self._floating_ground_parts():
            part, zb = self.parts[i], self.bottom(i)
            if abs(zb) <= TOUCH:
                continue  # a linked copy's change put it down already
            entry = {"rule": "floor", "why": ("floated %.1f mm above the floor" if zb > 0
                                              else "reached %.1f mm into the floor") % abs(zb)}
            down = {i: _translated(part, (0.0, 0.0, -zb))}
            moved = dict(entry, action="translate", mm=_mm(abs(zb)), direction=[0.0, 0.0, -math.copysign(1.0, zb)])
            if self.apply(down, moved, keep_contacts=True, attempt=True):
                continue
            prism = min(self.prisms[i], key=lambda b: b.bottom)
            axis = int(np.argmax(np.abs(prism.axes[2])))
            up = prism.axes[2, axis]
            side = -1 if up > 0 else 1
            change = self.extension(i, prism, axis, side, zb / abs(up)) if abs(up) > UPRIGHT else None
            extended = dict(entry, action="extend", extrusion=prism.extrusion, mm=_mm(zb / abs(up)),
                            direction=_unit(side * prism.axes[:, axis]))
            if not (change and self.apply(change, extended, attempt=True)):
                self.apply(down, moved)

    def carry(self):
        """A ground part on the floor reaches up to the part right above it, unless a part caps its top
        already (a leg 25 mm under the seat reaches it, however many rails hold it)."""
        labels = GROUND_LABELS[self.prog.category]
        for i, part in enumerate(self.parts):
            if part.label not in labels or not self.on_floor(i):
                continue
            prism = max(self.prisms[i], key=lambda b: float(b.centre[2] + np.abs(b.axes[2]) @ b.half))
            axis = int(np.argmax(np.abs(prism.axes[2])))
            side = 1 if prism.axes[2, axis] > 0 else -1
            if abs(prism.axes[2, axis]) > UPRIGHT and not self.capped(prism, axis, side):
                self._land(i, prism, axis, side, lambda k: True, "carry")

    def capped(self, prism, axis, side):
        """True when a part touching the prism's `side` end takes it in no deeper than half its own
        thickness there (a seat on a leg's top; not the rails beside it)."""
        u, cap = side * prism.axes[:, axis], prism.cap(axis, side)
        for _, other in self.touching(prism):
            if _gaps(cap, [other], near=TOUCH)[0][0] <= TOUCH:
                reach = float(np.abs(other.axes.T @ u) @ other.half)
                if prism.half[axis] - (float((other.centre - prism.centre) @ u) - reach) <= reach:
                    return True
        return False

    def _floating_ground_parts(self):
        """Ground parts near but off the floor, lowest first, that no ground part under them carries and
        that should stand: a part of their label stands on the floor, or no ground part of their piece does."""
        labels = GROUND_LABELS[self.prog.category]
        gaps, pieces = self.part_gaps(), self.pieces()
        out = []
        for i in sorted(range(len(self.parts)), key=self.bottom):
            part, zb = self.parts[i], self.bottom(i)
            if part.label not in labels or not TOUCH < abs(zb) <= self.floor_limit:
                continue
            touching = np.nonzero(gaps[i] <= TOUCH)[0]
            if any(self.parts[k].label in labels and self.bottom(k) < zb - TOUCH for k in touching):
                continue  # carried by a ground part under it (a trestle's leg on its foot)
            sibling_down = any(p.label == part.label and self.on_floor(k) for k, p in enumerate(self.parts) if k != i)
            if sibling_down or not any(self.parts[k].label in labels and self.on_floor(k)
                                       for k in np.nonzero(pieces == pieces[i])[0]):
                out.append(i)
        return out

    # -- rule 2: free ends of members held at their other end

    def land_ends(self):
        boards, roles = SPANNING[self.prog.category]
        for i in range(len(self.parts)):
            for j in [b.extrusion for b in self.prisms[i]]:
                for side in (1, -1):
                    for axis in range(3):
                        prism = next(b for b in self.prisms[i] if b.extrusion == j)  # as earlier steps left it
                        order = np.argsort(prism.half)
                        if self.parts[i].label in boards:
                            if axis != order[0]:
                                self._land_board(i, prism, axis, side, roles)
                        elif axis == order[2] and prism.half[axis] >= MEMBER_RATIO * prism.half[order[1]]:
                            self._land_member(i, prism, axis, side)

    def _land_member(self, i, prism, axis, side):
        held = self.held(prism)[axis]
        if held and side not in held and self.free_end(i, prism, axis, side):  # loose members are rule 3's
            self._land(i, prism, axis, side, lambda k: True)

    def _land_board(self, i, prism, axis, side, roles):
        held = self.end_holds(prism, roles)[axis]
        if -side in held and side not in held:
            self._land(i, prism, axis, side, lambda k: roles.get(self.parts[k].label) in held[-side])

    def _land(self, i, prism, axis, side, wanted, rule="end"):
        """Extend the `side` end of the prism to the nearest `wanted` part it does not touch yet."""
        owners, targets = self.others(set(np.nonzero(self.part_gaps()[i] <= TOUCH)[0]) | {i})
        rows = np.array([n for n, k in enumerate(owners) if wanted(k)], int)
        found = _reach(prism, axis, side, targets.take(rows), self.gap_limit)
        if found is None:
            return
        reach, target = found
        k = int(owners[rows[target]])
        entry = {"rule": rule, "action": "extend", "extrusion": prism.extrusion,
                 "direction": _unit(side * prism.axes[:, axis]),
                 "why": "its end stopped %.1f mm short of %s" % (reach, self.parts[k].name)}
        fused = self.fusing(i, k, lambda amount: self.extension(i, prism, axis, side, amount), reach + OVERLAP)
        if fused:
            self.apply(fused[1], dict(entry, mm=_mm(fused[0])))
        else:
            self.skipped.append(dict(entry, parts=[self.parts[i].name], reason="that end cannot be extended into it"))

    # -- rule 3: one piece

    def join_pieces(self):
        tried = set()
        for _ in range(MAX_ATTEMPTS):
            gaps = self.part_gaps()
            pieces = self.pieces()
            if pieces.max() == 0:
                return
            near = (gaps <= self.join_limit) & (pieces[:, None] != pieces[None, :])
            best = None  # the nearest pair by exact gap; the gaps in `gaps` are lower bounds
            bounds = sorted((gaps[a, b], a, b) for a, b in zip(*np.nonzero(near)) if a < b and (a, b) not in tried)
            for bound, a, b in bounds:
                if best is not None and bound >= best[0]:
                    break
                exact = self.gap(a, b)
                if exact <= self.join_limit and (best is None or exact < best[0]):
                    best = (exact, a, b)
            if best is None:
                self.skipped.append({"parts": [], "rule": "join", "why": "%d pieces remain" % (pieces.max() + 1),
                                     "reason": "no gap up to %.1f mm between them could be closed" % self.join_limit})
                return
            gap, a, b = best
            tried.add((a, b))
            self._join(int(a), int(b), float(gap), pieces)

    def _join(self, a, b, gap, pieces):
        """Join the pieces of parts a and b: extend a member or an anchored part across the gap, else
        move the smaller piece."""
        why = "%s and %s were %.1f mm apart" % (self.parts[a].name, self.parts[b].name, gap)

        def volume(i):
            return sum(np.prod(2 * x.half) for k in np.nonzero(pieces == pieces[i])[0] for x in self.solids(k))

        order = sorted(((a, b), (b, a)), key=lambda pair: volume(pair[0]))
        joined = any(self._extend_towards(i, k, why) for i, k in order) or self._move_towards(*order[0], pieces, why)
        if not joined:
            self.skipped.append({"parts": sorted((self.parts[a].name, self.parts[b].name)), "rule": "join", "why": why,
                                 "reason": "no extension or move of the smaller piece joined them"})

    def _extend_towards(self, i, k, why):
        for prism in self.prisms[i]:
            to_k, directions = _gaps(prism, self.solids(k))
            direction = directions[int(np.argmin(to_k))]
            longest = int(np.argmax(prism.half))
            member = prism.half[longest] >= MEMBER_RATIO * np.sort(prism.half)[1]
            for axis in range(3):
                along = float(prism.axes[:, axis] @ direction)
                side = 1 if along > 0 else -1
                if abs(along) < ALIGNED or not self.free_end(i, prism, axis, side):
                    continue
                rises = self.on_floor(i) and side * prism.axes[2, axis] > ALIGNED
                if not (member and axis == longest or rises):
                    continue  # only members along their length, and parts rising from the floor, grow
                found = _reach(prism, axis, side, self.solids(k), self.join_limit / abs(along))
                fused = found and self.fusing(i, k, lambda amount: self.extension(i, prism, axis, side, amount),
                                              found[0] + OVERLAP)
                if fused and self.apply(fused[1], {"rule": "join", "action": "extend", "extrusion": prism.extrusion,
                                                   "mm": _mm(fused[0]), "direction": _unit(side * prism.axes[:, axis]),
                                                   "why": why}, must_join=True, attempt=True):
                    return True
        return False

    def _move_towards(self, i, k, pieces, why):
        """Move the piece of part i until i touches k; a piece standing on the floor tries sliding along
        it first."""
        group = [int(p) for p in np.nonzero(pieces == pieces[i])[0]]
        slides = [np.array([1.0, 1.0, 0.0])] if any(self.on_floor(p) for p in group) else []
        x, y = min(((x, y) for x in self.solids(i) for y in self.solids(k)), key=lambda p: _gaps(p[0], [p[1]])[0][0])
        for keep in slides + [np.ones(3)]:
            shift = np.round(self.rigid_shift(group, _closing_shift(x, y, keep)), 6)
            length = float(np.linalg.norm(shift))
            if length == 0.0:
                continue
            unit = shift / length
            fused = self.fusing(i, k, lambda amount: {p: _translated(self.parts[p], amount * unit) for p in group},
                                length)
            if fused and self.apply(fused[1], {"rule": "join", "action": "translate", "mm": _mm(fused[0]),
                                               "direction": _unit(unit), "why": why}, must_join=True, attempt=True):
                return True
        return False


def _mm(value):
    return round(float(value), 3)


def _unit(vector):
    v = np.asarray(vector, float)
    return [round(float(c), 4) for c in v / np.linalg.norm(v)]
