"""Furniture members every category uses: legs of several sections, rails between two
points, and handles on front faces.

Members reach OVERLAP mm into whatever they are fixed to, so the union of all
parts is one connected solid, never a set of parts that merely touch.
"""

from . import sketch as sk

OVERLAP = 4.0
LEG_KINDS = ("square", "round", "rounded", "tapered", "turned")
HANDLE_KINDS = ("knob", "bar", "bow")
PULLS = ("handle", "slot", "recess")


def leg(kind, x, y, z0, z1, size, yaw=0.0):
    """A vertical leg of the given kind and size (section width at the top) from z0 to z1, its
    section turned by `yaw` (legs placed around a circle turn with it, so copies are exact rotations).
    tapered: narrows towards the floor in the front view; turned: a thinner round foot section."""
    h = z1 - z0
    if kind == "square":
        return (sk.ext(sk.horizontal(x, y, z0, yaw), sk.rect(size, size), sk.one(h)),)
    if kind == "round":
        return (sk.ext(sk.horizontal(x, y, z0, yaw), sk.circle(size / 2), sk.one(h)),)
    if kind == "rounded":
        return (sk.ext(sk.horizontal(x, y, z0, yaw), sk.rounded_rect(size, size, size * 0.3), sk.one(h)),)
    if kind == "tapered":
        return (sk.ext(sk.radial(yaw, x, y, z0), sk.trapezoid(size * 0.6, size, h), sk.sym(size / 2)),)
    if kind == "turned":
        foot = h * 0.3
        return (sk.ext(sk.horizontal(x, y, z0, yaw), sk.circle(size * 0.32), sk.one(foot + OVERLAP)),
                sk.ext(sk.horizontal(x, y, z0 + foot, yaw), sk.circle(size / 2), sk.one(h - foot), "join"))
    raise ValueError("unknown leg kind %r" % kind)


def rail(p0, p1, height, width, round_section=False):
    """A straight rail (stretcher, apron, bar) from p0 to p1: `height` is its vertical size for
    horizontal rails; a round rail has diameter `width`."""
    section = sk.circle(width / 2) if round_section else sk.rect(height, width)
    return sk.beam(p0, p1, section)


def rails(d, a, label, xf, xb, yf, yb, z_top):
    """Four rails under a seat or top (label seat_frame or apron) joining the legs at
    (±xf, yf) and (±xb, yb), their tops `OVERLAP` into the board; the front one sometimes
    arched. Returns the front rail's (bottom z, thickness) for drawers set into it."""
    hr, tr = d.mm(50, 100), d.mm(16, 24)
    zc = z_top - hr / 2 + OVERLAP / 2
    if d.chance(0.4):
        profile = sk.arched(2 * xf, hr + OVERLAP, 0.0, 0.0, z_top - hr, bottom_rise=d.mm(10, hr * 0.45))
        a.add(label, sk.ext(sk.frontal(0, yf, 0), profile, sk.sym(tr / 2)))
    else:
        a.add(label, rail((-xf, yf, zc), (xf, yf, zc), hr + OVERLAP, tr))
    a.add(label, rail((-xb, yb, zc), (xb, yb, zc), hr + OVERLAP, tr))
    for side in (-1, 1):
        a.add(label, rail((side * xf, yf, zc), (side * xb, yb, zc), hr + OVERLAP, tr))
    return z_top - hr, tr


def stretchers(d, a, xf, xb, yf, yb, z, s, kinds=("none", "h", "box", "sides", "x")):
    """None, H-shaped, box, side-only or crossed stretchers between four legs at
    (±xf, yf) and (±xb, yb); `s` is the leg size (stretchers stay thinner)."""
    kind = d.pick(kinds)
    if kind == "none":
        return
    rnd, size = d.chance(0.5), min(s * 0.6, d.mm(14, 24))
    up = z + size / 2  # cross rails sit half a rail higher, still overlapping the side rails
    if kind == "x":  # both diagonals at one height: they cross, and the pair stays mirror symmetric
        runs = [((-xf, yf, z), (xb, yb, z)), ((xf, yf, z), (-xb, yb, z))]
    else:
        runs = [((side * xf, yf, z), (side * xb, yb, z)) for side in (-1, 1)]
    if kind == "h":
        ym, xm = (yf + yb) / 2, (xf + xb) / 2
        runs.append(((-xm, ym, up), (xm, ym, up)))
    elif kind == "box":
        runs += [((-xf, yf, up), (xf, yf, up)), ((-xb, yb, up), (xb, yb, up))]
    for p0, p1 in runs:
        a.add("stretcher", rail(p0, p1, size, size, rnd))


def handle(kind, x, y_face, z, length, vertical=False):
    """A handle on a front face lying at y = y_face (front = -y); (x, z) is its centre.
    knob: a round knob; bar: a straight U-shaped pull; bow: an arched pull."""
    y_in = y_face + OVERLAP
    if kind == "knob":
        r = max(8.0, min(18.0, length / 8))
        return (sk.ext(sk.frontal(0.0, y_in, 0.0), sk.circle(r, x, z), sk.one(OVERLAP + 2.2 * r)),)
    reach, t = 30.0, 10.0
    if kind == "bar":
        outline = [(-length / 2, 0), (-length / 2 + t, 0), (-length / 2 + t, -reach + t), (length / 2 - t, -reach + t),
                   (length / 2 - t, 0), (length / 2, 0), (length / 2, -reach), (-length / 2, -reach)]
        if vertical:
            return (sk.ext(sk.lateral(x, y_in, z), sk.polygon([(v, u) for u, v in outline]), sk.sym(t / 2)),)
        return (sk.ext(sk.horizontal(x, y_in, z - t / 2), sk.polygon(outline), sk.one(t)),)
    if kind == "bow":
        reach = min(reach, length * 0.35)  # a shallow arc, never a loop
        loop = sk.band(length, t, reach)
        if vertical:
            return (sk.ext(sk.outward(x, y_in - reach, z, vertical=True), loop, sk.sym(t / 2)),)
        return (sk.ext(sk.outward(x, y_in - reach, z - t / 2), loop, sk.one(t)),)
    raise ValueError("unknown handle kind %r" % kind)


def drawer_stack(a, n, pull, kind, x0, x1, y_face, z0, z1):
    """n drawer fronts stacked between z0 and z1 on a carcass front at y = y_face, each with a
    handle of `kind` (pull "handle"), a cut finger slot ("slot") or a recessed panel and a handle ("recess")."""
    gap = 4.0
    height = (z1 - z0 - gap * (n - 1)) / n
    ft = 20.0
    xc, width = (x0 + x1) / 2, x1 - x0
    if height < 100 and pull == "recess" or height < 60:
        pull = "handle"  # too low for a recessed panel or a slot
    for i in range(n):
        zb = z0 + i * (height + gap)
        zc = zb + height / 2
        front_y = y_face - ft + OVERLAP
        box = sk.box(x0, x1, front_y, y_face + OVERLAP, zb, zb + height)
        if pull == "slot":  # a finger slot routed through the top of the front
            cut = sk.ext(sk.frontal(0, y_face + OVERLAP + 1, 0), sk.slot(min(140.0, width * 0.5), 22, xc, zb + height - 25), sk.one(ft + 2), "cut")
            a.add("drawer_front", box, cut)
        elif pull == "recess":  # a recessed panel, and a handle
            cut = sk.ext(sk.frontal(0, front_y + 4, 0), sk.rect(width - 50, height - 50, xc, zc), sk.one(5), "cut")
            a.add("drawer_front", box, cut)
            a.add("handle", *handle(kind, xc, front_y + 4, zc, min(120.0, width * 0.4)))
        else:
            a.add("drawer_front", box)
            a.add("handle", *handle(kind, xc, front_y, zc, min(120.0, width * 0.4)))
