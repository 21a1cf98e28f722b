"""Plane geometry of sketch loops, standard library only.

Arcs are stored as (start, end, sweep): a positive sweep turns counter-clockwise
around the centre, a negative one clockwise. Validation needs areas, closure,
self-intersection, containment and distances; the builders need centres and mid points.
"""

import math

ARC_SAMPLE_DEG = 5.0  # polyline resolution used for areas and intersection tests


def arc_center(start, end, sweep_deg):
    """Centre of the arc from start to end turning sweep_deg (signed) degrees."""
    mx, my = (start[0] + end[0]) / 2.0, (start[1] + end[1]) / 2.0
    cx, cy = end[0] - start[0], end[1] - start[1]
    chord = math.hypot(cx, cy)
    half = math.radians(sweep_deg) / 2.0
    offset = (chord / 2.0) / math.tan(half)  # signed: centre left of the chord for CCW < 180°
    return (mx - cy / chord * offset, my + cx / chord * offset)


def arc_radius(start, end, sweep_deg):
    chord = math.hypot(end[0] - start[0], end[1] - start[1])
    return chord / (2.0 * abs(math.sin(math.radians(sweep_deg) / 2.0)))


def point_segment_distance(p, a, b):
    """Distance from point p to the closed segment ab."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length2))
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def point_arc_distance(p, start, end, sweep_deg):
    """Distance from point p to the arc itself (not its polyline): to the circle where p's
    direction from the centre lies within the sweep, else to the nearer end."""
    c = arc_center(start, end, sweep_deg)
    turn = math.atan2(p[1] - c[1], p[0] - c[0]) - math.atan2(start[1] - c[1], start[0] - c[0])
    reach = math.radians(abs(sweep_deg))
    if math.copysign(1.0, sweep_deg) * turn % (2 * math.pi) <= reach:
        return abs(math.hypot(p[0] - c[0], p[1] - c[1]) - arc_radius(start, end, sweep_deg))
    return min(math.hypot(p[0] - start[0], p[1] - start[1]), math.hypot(p[0] - end[0], p[1] - end[1]))


def perimeter(poly):
    return sum(math.hypot(poly[i][0] - poly[i - 1][0], poly[i][1] - poly[i - 1][1]) for i in range(len(poly)))


def arc_point(start, end, sweep_deg, fraction):
    """The point reached after `fraction` of the sweep, rotating start about the centre."""
    c = arc_center(start, end, sweep_deg)
    a = math.radians(sweep_deg) * fraction
    dx, dy = start[0] - c[0], start[1] - c[1]
    return (c[0] + dx * math.cos(a) - dy * math.sin(a), c[1] + dx * math.sin(a) + dy * math.cos(a))


def arc_mid(start, end, sweep_deg):
    return arc_point(start, end, sweep_deg, 0.5)


def arc_steps(sweep_deg, step_deg=ARC_SAMPLE_DEG):
    """How many polyline segments sample an arc (a circle: sweep 360)."""
    return max(2, int(math.ceil(abs(sweep_deg) / step_deg)))


def circle_steps(step_deg=ARC_SAMPLE_DEG):
    return max(8, arc_steps(360.0, step_deg))


def circle_polygon(center, radius, step_deg=ARC_SAMPLE_DEG):
    n = circle_steps(step_deg)
    return [
        (center[0] + radius * math.cos(2 * math.pi * k / n), center[1] + radius * math.sin(2 * math.pi * k / n))
        for k in range(n)
    ]


def arc_polyline(start, end, sweep_deg, step_deg=ARC_SAMPLE_DEG):
    """Interior sample points of an arc (start and end excluded)."""
    n = arc_steps(sweep_deg, step_deg)
    return [arc_point(start, end, sweep_deg, k / n) for k in range(1, n)]


def signed_area(poly):
    """Shoelace area of a closed polygon: positive when counter-clockwise."""
    s = 0.0
    for i in range(len(poly)):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % len(poly)]
        s += x0 * y1 - x1 * y0
    return s / 2.0


def _orient(a, b, c):
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def _on_segment(a, b, p, eps):
    return min(a[0], b[0]) - eps <= p[0] <= max(a[0], b[0]) + eps and min(a[1], b[1]) - eps <= p[1] <= max(a[1], b[1]) + eps


def segments_intersect(a, b, c, d, eps=1e-9):
    """True when closed segments ab and cd share a point (touching counts)."""
    scale = max(abs(v) for p in (a, b, c, d) for v in p) or 1.0
    tol = eps * scale * scale
    o1, o2, o3, o4 = _orient(a, b, c), _orient(a, b, d), _orient(c, d, a), _orient(c, d, b)
    if ((o1 > tol and o2 < -tol) or (o1 < -tol and o2 > tol)) and ((o3 > tol and o4 < -tol) or (o3 < -tol and o4 > tol)):
        return True
    e = eps * scale
    return (
        (abs(o1) <= tol and _on_segment(a, b, c, e))
        or (abs(o2) <= tol and _on_segment(a, b, d, e))
        or (abs(o3) <= tol and _on_segment(c, d, a, e))
        or (abs(o4) <= tol and _on_segment(c, d, b, e))
    )


def polygon_self_intersects(poly):
    """True when two non-adjacent edges of the closed polygon meet. Edges are swept in order
    of their left ends, so only pairs whose x ranges overlap are compared."""
    n = len(poly)
    edges = [(poly[i], poly[(i + 1) % n]) for i in range(n)]
    boxes = [_box(e) for e in edges]
    order = sorted(range(n), key=lambda i: boxes[i][0])
    for k, i in enumerate(order):
        for j in order[k + 1:]:
            if boxes[j][0] > boxes[i][2]:
                break  # this edge and every later one start right of edge i
            if (i - j) % n in (1, n - 1):
                continue  # neighbours share a vertex
            if _boxes_overlap(boxes[i], boxes[j]) and segments_intersect(*edges[i], *edges[j]):
                return True
    return False


def polygons_cross(p, q):
    """True when any edge of closed polygon p meets any edge of q. Only the edges within the
    other polygon's box are paired: a small hole meets few edges of its outer loop."""
    ep, eq = _edges_within(p, bounds(q)), _edges_within(q, bounds(p))
    for a, ba in ep:
        for b, bb in eq:
            if _boxes_overlap(ba, bb) and segments_intersect(*a, *b):
                return True
    return False


def _edges_within(poly, box):
    """[(edge, its box)] of the closed polygon's edges whose boxes overlap `box`."""
    edges = [(poly[i - 1], poly[i]) for i in range(len(poly))]
    return [(e, b) for e, b in ((e, _box(e)) for e in edges) if _boxes_overlap(b, box)]


def point_in_polygon(pt, poly):
    """Even-odd ray test."""
    x, y = pt
    inside = False
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        if (y0 > y) != (y1 > y):
            xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            if xi > x:
                inside = not inside
    return inside


def bounds(poly):
    xs = [p[0] for p in poly]
    ys = [p[1] for p in poly]
    return (min(xs), min(ys), max(xs), max(ys))


def _box(edge):
    (x0, y0), (x1, y1) = edge
    return (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))


def _boxes_overlap(a, b):
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]
