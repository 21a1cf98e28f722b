"""Table programs: dining, coffee and side tables, desks with drawers, trestle and pedestal tables.

Tops are rectangular, rounded, round, oval or racetrack; legs square, round,
tapered or turned. Heights: dining and desks 720–770 mm, coffee tables 380–480 mm,
side tables 500–650 mm.
"""

import math

from . import members as mb
from . import sketch as sk
from .assembly import MIRROR_X, NO_SYMMETRY, Assembly, rotational

OV = mb.OVERLAP
AXISYMMETRIC_ORDER = 8  # a round table on a round base: any order holds; 8 stands for "round"
TOPS = ("rect", "rounded", "round", "oval", "racetrack")


def generate(d, weights=None):
    """(style, program) for one random table; `weights` (style -> weight, see sample.style_weights)
    default to MIXES["default"]."""
    weights = weights or MIXES["default"]
    style = d.pick(tuple(weights), tuple(weights.values()))
    return style, STYLES[style](d)


def _top(d, a, shape, w, depth, h, t, cuts=()):
    """The top board from h - t to h; `cuts` are extra cut extrusions (grommets, recesses)."""
    if shape == "round":
        outline = sk.circle(w / 2)
    elif shape == "oval":
        outline = sk.oval(w, depth)
    elif shape == "racetrack":
        outline = sk.slot(w, depth)
    elif shape == "rounded":
        outline = sk.rounded_rect(w, depth, d.mm(20, min(150, depth * 0.3)))
    else:
        outline = sk.rect(w, depth)
    a.add("top", sk.ext(sk.horizontal(0, 0, h - t), outline, sk.one(t)), *cuts)


def _recess(d, shape, w, depth, h, margin):
    """A shallow tray or inlay pocket cut into the top face, following the top's outline."""
    deep = d.mm(3, 15)
    plane = sk.horizontal(0, 0, h - deep)
    if shape == "round":
        outline = sk.circle(w / 2 - margin)
    elif shape in ("oval", "racetrack"):
        outline = sk.oval(w - 2 * margin, depth - 2 * margin)
    else:
        outline = sk.rounded_rect(w - 2 * margin, depth - 2 * margin, d.mm(5, 40))
    return sk.ext(plane, outline, sk.one(deep + 1), "cut")


def _leg_positions(shape, w, depth, inset, s):
    """(x, y) of four legs under a top: corners of rectangular tops, 45° points under round ones."""
    if shape in ("round", "oval", "racetrack"):
        rx, ry = (w / 2 - inset - s / 2) * 0.72, (depth / 2 - inset - s / 2) * 0.72
    else:
        rx, ry = w / 2 - inset - s / 2, depth / 2 - inset - s / 2
    return rx, ry


# ----------------------------------------------------------------------------- four-legged tables


def dining(d):
    w, depth = d.mm(1200, 2200), d.mm(750, 1000)
    shape = d.pick(TOPS, (4, 3, 1, 2, 2))
    if shape == "round":
        w = depth = d.mm(900, 1300)
    return _legged(d, "dining", shape, w, depth, d.mm(720, 770), d.mm(25, 50))


def coffee(d):
    w, depth = d.mm(800, 1400), d.mm(450, 800)
    shape = d.pick(TOPS)
    if shape == "round":
        w = depth = d.mm(700, 1000)
    if d.chance(0.3):
        return _slab_ended(d, "coffee", shape if shape in ("rect", "rounded") else "rect", w, depth, d.mm(380, 480))
    return _legged(d, "coffee", shape, w, depth, d.mm(380, 480), d.mm(18, 45))


def side(d):
    shape = d.pick(("rect", "rounded", "round", "oval"))
    w = d.mm(400, 650)
    depth = w if shape == "round" or d.chance(0.5) else d.mm(350, w)
    return _legged(d, "side", shape, w, depth, d.mm(500, 650), d.mm(18, 35))


def _legged(d, style, shape, w, depth, h, t):
    """A top on three or four legs with an apron, stretchers or a shelf, sometimes a drawer."""
    a = Assembly("table")
    cuts = (_recess(d, shape, w, depth, h, d.mm(40, 80)),) if style != "dining" and d.chance(0.25) else ()
    _top(d, a, shape, w, depth, h, t, cuts)
    zt = h - t
    s = d.mm(35, 80) if style == "dining" else d.mm(25, 50)
    kind = d.pick(mb.LEG_KINDS)
    round_top = shape == "round"
    if round_top and style == "side" and d.chance(0.5):  # a three-legged round side table
        return _tripod(d, a, w, zt, s, kind)
    inset = d.mm(20, 80) if style == "dining" else d.mm(10, 40)
    six = style == "dining" and w > 1700 and not round_top and d.chance(0.5)
    rx, ry = _leg_positions(shape, w, depth, inset, s)
    xs = (-rx, 0.0, rx) if six else (-rx, rx)
    for x in xs:
        for y in (-ry, ry):  # under a round top the legs turn with their angle: exact 4-fold copies
            yaw = math.degrees(math.atan2(y, x)) if round_top else 0.0
            a.add("leg", *mb.leg(kind, x, y, 0.0, zt + OV, s, yaw))
    symmetry = rotational(4) if round_top else MIRROR_X
    if round_top and d.chance(0.6):  # a ring apron under a round top keeps the 4-fold symmetry
        r_ring, ring_t, ring_h = math.hypot(rx, ry), s * 0.6, d.mm(60, 100)  # never tangent to a leg
        a.add("apron", sk.ext(sk.horizontal(0, 0, zt - ring_h), sk.circle(r_ring + ring_t / 2), sk.one(ring_h + OV),
                              holes=(sk.circle(r_ring - ring_t / 2),)))
    elif not round_top and d.chance(0.75):
        apron_bottom, ta = mb.rails(d, a, "apron", rx, rx, -ry, ry, zt)
        if d.chance(0.3):
            _apron_drawers(d, a, rx, ry, ta, apron_bottom, zt)
    z_low = d.mm(100, 250) if style != "coffee" else d.mm(60, 150)
    if d.chance(0.4):
        thick = d.mm(16, 25)
        outline = sk.circle(math.hypot(rx, ry)) if round_top else sk.rect(2 * rx, 2 * ry)
        a.add("shelf", sk.ext(sk.horizontal(0, 0, z_low), outline, sk.one(thick)))
    elif six:  # a long table: a stretcher under each leg pair and one along the middle
        size = d.mm(20, 35)
        for x in xs:
            a.add("stretcher", mb.rail((x, -ry, z_low), (x, ry, z_low), size, size))
        a.add("stretcher", mb.rail((-rx, 0, z_low + size / 2), (rx, 0, z_low + size / 2), size, size))
    elif round_top and d.chance(0.5):  # a ring stretcher through the four legs
        r_ring, rw = math.hypot(rx, ry), s + 10
        a.add("stretcher", sk.ext(sk.horizontal(0, 0, z_low), sk.circle(r_ring + rw / 2), sk.one(d.mm(15, 25)),
                                  holes=(sk.circle(r_ring - rw / 2),)))
    elif not round_top:
        mb.stretchers(d, a, rx, rx, -ry, ry, z_low, s, ("none", "h", "box", "x"))
    return a.program(symmetry, style)


def _apron_drawers(d, a, rx, ry, ta, bottom, zt):
    """One centred drawer, or two side by side, set in the front apron."""
    n = d.pick((1, 2, 2))
    kind = d.pick(mb.HANDLE_KINDS)
    y_face = -ry - ta / 2 - 3
    width = (2 * rx - 80) / n - (10 if n == 2 else 0)
    for i in range(n):
        x = 0.0 if n == 1 else (i - 0.5) * (width + 10)
        a.add("drawer_front", sk.box(x - width / 2, x + width / 2, y_face, -ry - ta / 2 + OV, bottom + 5, zt - 5))
        a.add("handle", *mb.handle(kind, x, y_face, (bottom + zt) / 2, min(120.0, width * 0.4)))


def _tripod(d, a, diameter, zt, s, kind):
    r = diameter / 2 * 0.6
    for k in range(3):
        yaw = 90.0 + 120.0 * k
        a.add("leg", *mb.leg(kind, r * math.cos(math.radians(yaw)), r * math.sin(math.radians(yaw)), 0.0, zt + OV, s, yaw))
    if d.chance(0.5):
        a.add("shelf", sk.ext(sk.horizontal(0, 0, d.mm(120, 250)), sk.circle(r + s / 4), sk.one(d.mm(15, 22))))
    return a.program(rotational(3), "side")


def _slab_ended(d, style, shape, w, depth, h):
    """A top on two slab legs (waterfall ends), the legs sometimes with a cut opening, and a shelf."""
    a = Assembly("table")
    t = d.mm(25, 45)
    _top(d, a, shape, w, depth, h, t)
    zt = h - t
    pt = d.mm(25, 45)
    x = w / 2 - d.mm(0, 60) - pt / 2
    opening = d.chance(0.5)
    for side_ in (-1, 1):
        plane = sk.lateral(side_ * x, 0, 0)
        extrusions = [sk.ext(plane, sk.rect(depth - 20, zt + OV, 0.0, (zt + OV) / 2), sk.sym(pt / 2))]
        if opening:
            extrusions.append(sk.ext(plane, sk.rounded_rect(depth - 140, zt * 0.5, 30, 0.0, zt * 0.55), sk.sym(pt), "cut"))
        a.add("leg", *extrusions)
    if d.chance(0.6):
        z = d.mm(60, 140)
        a.add("shelf", sk.box(-x, x, -depth / 2 + 30, depth / 2 - 30, z, z + d.mm(16, 25)))
    else:
        a.add("stretcher", mb.rail((-x, depth / 2 - 60, 80), (x, depth / 2 - 60, 80), 60, 22))
    return a.program(MIRROR_X, style)


# ----------------------------------------------------------------------------- desks


def desk(d):
    """A desk: drawer pedestal on one or both sides (the other side on legs), a modesty panel
    (apron) at the back, drawers with handles or cut finger pulls, sometimes a cable grommet."""
    a = Assembly("table")
    w, depth, h, t = d.mm(1000, 1700), d.mm(550, 800), d.mm(720, 770), d.mm(22, 40)
    shape = d.pick(("rect", "rounded"))
    pw = d.mm(380, 460)
    double = w > 1300 and d.chance(0.4)
    grommet = []
    if d.chance(0.4):  # a cable grommet: in the middle of a symmetric desk, else near one end
        x = 0.0 if double else w / 2 - d.mm(120, 250)
        grommet = [sk.ext(sk.horizontal(x, depth / 2 - 70, h - t - 1), sk.circle(d.mm(25, 40)), sk.one(t + 2), "cut")]
    _top(d, a, shape, w, depth, h, t, grommet)
    zt = h - t
    plinth = d.mm(0, 80)
    n = d.randint(2, 4)
    pull = d.pick(mb.PULLS)
    kind = d.pick(mb.HANDLE_KINDS)
    sides = (-1, 1) if double else (d.pick((-1, 1)),)
    y_front = -depth / 2 + d.mm(10, 40)
    for sd in sides:
        x0, x1 = sorted((sd * (w / 2 - 20), sd * (w / 2 - 20 - pw)))
        a.add("pedestal", sk.box(x0, x1, y_front, depth / 2 - 20, plinth, zt + OV))
        mb.drawer_stack(a, n, pull, kind, x0 + 3, x1 - 3, y_front, plinth + 3, zt - 3)
    if not double:
        s, leg_kind = d.mm(40, 70), d.pick(mb.LEG_KINDS)
        x = -sides[0] * (w / 2 - 30 - s / 2)
        if d.chance(0.5):
            for y in (-depth / 2 + 30 + s / 2, depth / 2 - 30 - s / 2):
                a.add("leg", *mb.leg(leg_kind, x, y, 0.0, zt + OV, s))
        else:
            a.add("leg", sk.ext(sk.lateral(x, 0, 0), sk.rect(depth - 60, zt + OV, 0.0, (zt + OV) / 2), sk.sym(d.mm(20, 35))))
    xa, xb = w / 2 - 30, w / 2 - 20 - pw + 10  # the legs' outer face; 10 mm into a pedestal
    if double:
        left, right = -xb, xb
    else:
        left, right = (-xa, xb) if sides[0] > 0 else (-xb, xa)
    a.add("apron", sk.box(left, right, depth / 2 - 60, depth / 2 - 40, zt - d.mm(250, 400), zt + OV))
    return a.program(MIRROR_X if double else NO_SYMMETRY, "desk")


# ----------------------------------------------------------------------------- trestle and pedestal tables


def trestle(d):
    """Two trestles (a post or a panel on a foot, under a cleat) joined by a long stretcher."""
    a = Assembly("table")
    w, depth, h, t = d.mm(1400, 2400), d.mm(750, 1000), d.mm(720, 770), d.mm(30, 55)
    _top(d, a, d.pick(("rect", "rounded", "racetrack")), w, depth, h, t)
    zt = h - t
    xt = w / 2 - d.mm(200, 400)
    fl, fh, fw = depth - d.mm(40, 140), d.mm(50, 90), d.mm(50, 80)
    bh = d.mm(40, 70)
    foot = sk.polygon([(-fl / 2, 0), (fl / 2, 0), (fl / 2, fh * 0.6), (fl / 2 - fh, fh), (-fl / 2 + fh, fh), (-fl / 2, fh * 0.6)])
    arch = d.chance(0.6)
    panel = d.chance(0.5)
    lw, lt = d.mm(80, 160), d.mm(40, 70)
    for sd in (-1, 1):
        x = sd * xt
        plane = sk.lateral(x, 0, 0)
        feet = [sk.ext(plane, foot, sk.sym(fw / 2))]
        if arch:  # lift the middle of the foot so it stands on two pads
            feet.append(sk.ext(plane, sk.arched(fl - 2 * fh - 80, 5, 15.0, 0.0, -5), sk.sym(fw), "cut"))
        a.add("foot", *feet)
        if panel:
            a.add("leg", sk.ext(plane, sk.trapezoid(fl * 0.6, lw, zt - bh - fh + 2 * OV, 0.0, fh - OV), sk.sym(lt / 2)))
        else:
            a.add("leg", sk.box(x - lt / 2, x + lt / 2, -lw / 2, lw / 2, fh - OV, zt - bh + OV))
        a.add("bar", sk.ext(plane, sk.rect(depth - 120, bh + OV, 0.0, zt - (bh - OV) / 2), sk.sym(fw / 2)))
    z = d.mm(250, 450)
    sh, st = d.mm(60, 120), d.mm(25, 45)
    a.add("stretcher", mb.rail((-xt, 0, z), (xt, 0, z), sh, st))
    return a.program(MIRROR_X, "trestle")


def pedestal(d):
    """A top on one column (round, square or turned) standing on a base plate or on radial
    feet; long oval or racetrack tops get two columns joined by a stretcher."""
    a = Assembly("table")
    shape = d.pick(("round", "round", "rect", "rounded", "oval", "racetrack"))
    w = d.mm(600, 1200)
    depth = w if shape in ("round", "rect", "rounded") else d.mm(w * 0.55, w * 0.8)
    double = shape in ("oval", "racetrack") and w > 1000 and d.chance(0.6)
    if double:
        w = d.mm(1400, 2000)
    h, t = (d.mm(720, 760), d.mm(25, 45)) if d.chance(0.7) else (d.mm(450, 650), d.mm(18, 30))
    _top(d, a, shape, w, depth, h, t)
    zt = h - t
    col_r = d.mm(35, 80)
    base = d.pick(("disc", "feet"))
    n = d.pick((3, 4)) if base == "feet" and not double else 4
    square_col = not double and n == 4 and d.chance(0.25)
    reach, fh = d.mm(min(250, depth * 0.3), min(400, depth * 0.45)), d.mm(40, 70)
    foot = sk.polygon([(0, 0), (reach, 0), (reach, fh * 0.4), (col_r, fh), (0, fh)])
    base_r, base_t = d.mm(min(200, depth * 0.25), min(350, depth * 0.42)), d.mm(20, 45)
    xs = (-(w / 2 - reach - 80), w / 2 - reach - 80) if double else (0.0,)
    if double:
        yaws = (-90.0, 90.0)
    else:
        yaws = (45.0, 135.0, 225.0, 315.0) if n == 4 else (90.0, 210.0, 330.0)
    fw = d.mm(20, 35)
    col = sk.rect(2 * col_r, 2 * col_r) if square_col else sk.circle(col_r)
    turned = not square_col and d.chance(0.4)  # a thicker lower half, as on turned pedestals
    for x in xs:
        column = [sk.post(x, 0, 0, zt + OV, col)]
        if turned:
            column.append(sk.post(x, 0, 0, zt * 0.4, sk.circle(col_r * 1.4), op="join"))
        a.add("pedestal", *column)
        if base == "disc":
            plate = sk.rect(2 * base_r, 2 * base_r) if square_col else sk.circle(base_r)
            a.add("base", sk.ext(sk.horizontal(x, 0, 0), plate, sk.one(base_t)))
        else:
            for yaw in yaws:
                a.add("foot", sk.ext(sk.radial(yaw, x, 0, 0), foot, sk.sym(fw / 2)))
    if double:
        a.add("stretcher", mb.rail((xs[0], 0, zt * 0.35), (xs[1], 0, zt * 0.35), d.mm(40, 80), d.mm(30, 50)))
    return a.program(_pedestal_symmetry(shape, double, base, n, square_col), "pedestal")


def _pedestal_symmetry(shape, double, base, n, square_col):
    if double or shape in ("oval", "racetrack"):
        return MIRROR_X
    if base == "feet":
        return rotational(n) if shape == "round" or n == 4 else MIRROR_X
    if shape == "round" and not square_col:
        return rotational(AXISYMMETRIC_ORDER)
    return rotational(4)  # a square top or column over a square or round plate


STYLES = {
    "dining": dining,
    "coffee": coffee,
    "side": side,
    "desk": desk,
    "trestle": trestle,
    "pedestal": pedestal,
}
# Style weights of `img2cad data generate --mix`, in STYLES order. "default" must never change: it
# is what every seed generated so far was drawn with (the benchmark's data among them).
MIXES = {
    "default": {"dining": 4, "coffee": 3, "side": 3, "desk": 3, "trestle": 2, "pedestal": 3},
    # what homes and offices have most: four-leg dining and coffee tables, then desks
    "home": {"dining": 6, "coffee": 5, "side": 2, "desk": 3, "trestle": 1, "pedestal": 1},
}
