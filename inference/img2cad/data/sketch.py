"""Sketch loops, sketch planes and extents shared by the furniture generators.

Every loop is counter-clockwise (the program format requires it) and built from
the curves real furniture has: lines, tangent arcs for rounded corners and
arched edges, full circles for round legs and tops. Planes are the few frames
furniture is drawn in: horizontal (plan), frontal (elevation, u = x, v = z) and
lateral (side view, u = y, v = z), optionally turned or tilted.
"""

import math

from freecad_img2cad.program import Arc, Circle, Extent, Extrusion, Line, Loop, Plane, Profile

EPS = 1e-6


# ----------------------------------------------------------------------------- loops


def polygon(points):
    """A loop of lines through `points`, reversed if needed so it runs counter-clockwise."""
    pts = [(float(x), float(y)) for x, y in points]
    area = sum(pts[i][0] * pts[(i + 1) % len(pts)][1] - pts[(i + 1) % len(pts)][0] * pts[i][1] for i in range(len(pts)))
    if area < 0:
        pts.reverse()
    return Loop(pts[0], tuple(Line(p) for p in pts[1:] + pts[:1]))


def rect(w, h, cx=0.0, cy=0.0):
    x0, y0, x1, y1 = cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2
    return polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


def rounded_rect(w, h, r, cx=0.0, cy=0.0):
    """A rectangle with four quarter-circle corners of radius r (a plain rectangle when r is ~0)."""
    r = min(r, w / 2 - 0.5, h / 2 - 0.5)
    if r < 0.5:
        return rect(w, h, cx, cy)
    x0, y0, x1, y1 = cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2
    curves = (
        Line((x1 - r, y0)), Arc((x1, y0 + r), 90.0),
        Line((x1, y1 - r)), Arc((x1 - r, y1), 90.0),
        Line((x0 + r, y1)), Arc((x0, y1 - r), 90.0),
        Line((x0, y0 + r)), Arc((x0 + r, y0), 90.0),
    )
    return Loop((x0 + r, y0), curves)


def circle(r, cx=0.0, cy=0.0):
    return Loop(None, (Circle((float(cx), float(cy)), float(r)),))


def slot(length, width, cx=0.0, cy=0.0, vertical=False):
    """A stadium: two straight sides joined by half circles (length is end to end)."""
    r = width / 2
    a = max(length / 2 - r, 0.5)
    if vertical:
        return Loop((cx + r, cy - a), (Line((cx + r, cy + a)), Arc((cx - r, cy + a), 180.0),
                                       Line((cx - r, cy - a)), Arc((cx + r, cy - a), 180.0)))
    return Loop((cx - a, cy - r), (Line((cx + a, cy - r)), Arc((cx + a, cy + r), 180.0),
                                   Line((cx - a, cy + r)), Arc((cx - a, cy - r), 180.0)))


def oval(w, h, cx=0.0, cy=0.0):
    """A four-centre oval (tangent arcs) w wide and h high; a circle when w == h."""
    if abs(w - h) < 1.0:
        return circle(w / 2, cx, cy)
    vertical = h > w
    a, b = (h / 2, w / 2) if vertical else (w / 2, h / 2)  # a: semi-major, b: semi-minor
    r1 = 0.55 * b  # radius at the ends of the major axis
    r2 = ((a - r1) ** 2 + b * b - r1 * r1) / (2 * (b - r1))  # radius at the ends of the minor axis
    phi = math.atan2(r2 - b, a - r1)  # half sweep of an end arc
    jx, jy = (a - r1) + r1 * math.cos(phi), r1 * math.sin(phi)  # junction of the end arc and the side arc
    end, side = math.degrees(2 * phi), 180.0 - math.degrees(2 * phi)
    pts = [(jx, -jy), (jx, jy), (-jx, jy), (-jx, -jy)]
    if vertical:
        pts = [(-y, x) for x, y in pts]
    pts = [(cx + x, cy + y) for x, y in pts]
    return Loop(pts[0], (Arc(pts[1], end), Arc(pts[2], side), Arc(pts[3], end), Arc(pts[0], side)))


def arched(w, h, rise, cx=0.0, y0=0.0, bottom_rise=0.0):
    """A w x h panel standing on y0 whose top edge is an arc rising `rise` above the corners
    (negative: a dip); `bottom_rise` arches the bottom edge upwards the same way (a cut-out)."""
    x0, x1, y1 = cx - w / 2, cx + w / 2, y0 + h
    flat = max(1.0, w / 100)  # a lower rise is drawn straight: its arc would be nearly a line
    curves = []
    if abs(bottom_rise) >= flat:
        curves.append(Arc((x1, y0), -_sweep(w, bottom_rise)))
    else:
        curves.append(Line((x1, y0)))
    curves.append(Line((x1, y1)))
    curves.append(Arc((x0, y1), _sweep(w, rise)) if abs(rise) >= flat else Line((x0, y1)))
    curves.append(Line((x0, y0)))
    return Loop((x0, y0), tuple(curves))


def _sweep(chord, rise):
    """Sweep (degrees, signed like rise) of the arc over `chord` whose sagitta is `rise`."""
    return math.degrees(4.0 * math.atan(2.0 * rise / chord))


def band(chord, thickness, depth, cx=0.0, cy=0.0):
    """A curved band in plan (a back that wraps around the sitter): an annulus sector whose
    inner arc spans `chord` and bows back by `depth`; (cx, cy) is the middle of the inner arc."""
    radius = (chord * chord / 4 + depth * depth) / (2 * depth)
    half = math.atan2(chord / 2, radius - depth)  # beyond 90° when the bow is deeper than half the chord
    centre = (cx, cy - radius)
    sweep = math.degrees(2 * half)

    def at(r, a):
        return (centre[0] + r * math.cos(a), centre[1] + r * math.sin(a))

    right, left = math.pi / 2 - half, math.pi / 2 + half
    outer = radius + thickness
    return Loop(at(radius, right), (Line(at(outer, right)), Arc(at(outer, left), sweep),
                                    Line(at(radius, left)), Arc(at(radius, right), -sweep)))


def trapezoid(w_bottom, w_top, h, cx=0.0, y0=0.0):
    return polygon([(cx - w_bottom / 2, y0), (cx + w_bottom / 2, y0), (cx + w_top / 2, y0 + h), (cx - w_top / 2, y0 + h)])


def moved(loop, dx, dy):
    """The loop translated in its sketch plane."""
    return loop.mapped(lambda v: (v[0] + dx, v[1] + dy))


# ----------------------------------------------------------------------------- planes


def horizontal(x=0.0, y=0.0, z=0.0, yaw=0.0):
    """Plan view: u = x, v = y (turned by yaw about z), extrusion upwards."""
    return Plane((float(x), float(y), float(z)), (float(yaw), 0.0, 0.0))


def frontal(x=0.0, y=0.0, z=0.0, tilt=0.0):
    """Front elevation: u = x, v = z, extrusion towards the front (-y); `tilt` leans v backwards."""
    return Plane((float(x), float(y), float(z)), (0.0, 0.0, 90.0 - float(tilt)))


def lateral(x=0.0, y=0.0, z=0.0):
    """Side elevation: u = y, v = z, extrusion towards +x."""
    return Plane((float(x), float(y), float(z)), (90.0, 0.0, 90.0))


def radial(yaw, x=0.0, y=0.0, z=0.0):
    """A vertical plane through the z axis: u points along `yaw`, v = z. Turning only yaw
    gives exact rotated copies (spokes, casters, pedestal feet)."""
    return Plane((float(x), float(y), float(z)), (float(yaw), 0.0, 90.0))


def outward(x=0.0, y=0.0, z=0.0, vertical=False):
    """A plane on a front face whose v axis points out of it (-y), u along x (along z when
    vertical): a shape bulging towards +v stands out of the face (bow handles)."""
    return Plane((float(x), float(y), float(z)), (180.0, -90.0, 0.0) if vertical else (180.0, 0.0, 0.0))


def towards(p0, p1):
    """A plane at p0 whose normal points at p1 (for slanted legs and posts); returns (plane, length)."""
    d = [p1[i] - p0[i] for i in range(3)]
    length = math.sqrt(sum(v * v for v in d))
    pitch = math.degrees(math.acos(max(-1.0, min(1.0, d[2] / length))))
    yaw = math.degrees(math.atan2(d[1], d[0])) if math.hypot(d[0], d[1]) > EPS else 0.0
    return Plane(tuple(float(v) for v in p0), (round(yaw, 9), round(pitch, 9), 0.0)), length


# ----------------------------------------------------------------------------- extrusions


def one(distance):
    return Extent("one_sided", float(distance))


def sym(half):
    """Symmetric extent: `half` on each side of the plane."""
    return Extent("symmetric", float(half))


def two(forward, backward):
    return Extent("two_sided", float(forward), float(backward))


def ext(plane, outer, extent, op="new", holes=()):
    return Extrusion(plane, Profile(outer, tuple(holes)), extent, op)


def box(x0, x1, y0, y1, z0, z1, r=0.0, op="new"):
    """An axis-aligned block drawn in plan (corners rounded by r) and extruded up from z0."""
    plane = horizontal((x0 + x1) / 2, (y0 + y1) / 2, z0)
    return ext(plane, rounded_rect(x1 - x0, y1 - y0, r), one(z1 - z0), op)


def post(x, y, z0, z1, section, op="new"):
    """A vertical member with the given plan section (centred on the origin) from z0 to z1."""
    return ext(horizontal(x, y, z0), section, one(z1 - z0), op)


def beam(p0, p1, section, op="new"):
    """A straight member of the given section from p0 to p1 in any direction."""
    plane, length = towards(p0, p1)
    return ext(plane, section, one(length), op)
