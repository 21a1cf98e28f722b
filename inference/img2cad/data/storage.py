"""Storage furniture programs: cabinets, bookcases, wardrobes, nightstands, sideboards and
open shelving (metal-framed racks, cube shelves, revolving bookcases).

A carcass is two side panels, a top, a bottom and a back panel on a plinth, legs or
its own sides; the front is a grid of cells holding doors (slab, shaker with a cut
recess, or glazed: a frame with a door_panel inside) and drawer stacks.
"""

from dataclasses import dataclass
from typing import NamedTuple

from . import members as mb
from . import sketch as sk
from .assembly import MIRROR_X, NO_SYMMETRY, Assembly, rotational

OV = mb.OVERLAP
GAP = 3.0  # mm between neighbouring fronts
LOOKS = ("slab", "shaker", "glazed")


def generate(d, weights=None):
    """(style, program) for one random piece of storage furniture; `weights` (style -> weight, see
    sample.style_weights) default to MIXES["default"]."""
    weights = weights or MIXES["default"]
    style = d.pick(tuple(weights), tuple(weights.values()))
    return style, STYLES[style](d)


@dataclass(frozen=True)
class Carcass:
    w: float
    depth: float
    t: float  # panel thickness
    bt: float  # back panel thickness
    z_floor: float  # top of the bottom panel: the inside floor
    z_ceiling: float  # underside of the top
    y_face: float  # the front plane (-depth / 2)

    @property
    def x_in(self):
        return self.w / 2 - self.t


def _carcass(d, a, w, depth, h, base, cornice=False):
    """Build the carcass on `base` (plinth, legs or floor: sides standing on the floor with a
    cut-out between their feet) and return its inside geometry."""
    t, bt = d.mm(16, 25), d.mm(6, 10)
    if base == "plinth":
        z0 = d.mm(60, 120)
        rec = d.mm(20, 60)
        outer = sk.rect(w - 2 * t, depth - rec - 20, 0.0, (rec - 20) / 2)
        inner = sk.rect(w - 2 * t - 40, depth - rec - 60, 0.0, (rec - 20) / 2)
        a.add("plinth", sk.ext(sk.horizontal(0, 0, 0), outer, sk.one(z0 + OV), holes=(inner,)))
    elif base == "legs":
        z0, s = d.mm(100, min(250, h * 0.3)), d.mm(30, 50)
        kind, inset = d.pick(mb.LEG_KINDS), d.mm(10, 40)
        for x in (-1, 1):
            for y in (-1, 1):
                a.add("leg", *mb.leg(kind, x * (w / 2 - inset - s / 2), y * (depth / 2 - inset - s / 2), 0.0, z0 + OV, s))
    else:
        z0 = 0.0
    z_bottom = z0 + (d.mm(50, 100) if base == "floor" else 0.0)
    overlay = d.chance(0.6)  # the top lies on the sides (else it sits between them)
    z_top = h - t
    sides_to = z_top + OV if overlay else h
    for x in (-1, 1):
        plane = sk.lateral(x * (w / 2 - t / 2), 0, 0)
        extrusions = [sk.ext(plane, sk.rect(depth, sides_to - z0, 0.0, (sides_to + z0) / 2), sk.sym(t / 2))]
        if base == "floor":  # feet at the front and back, an arch between them
            kick = z_bottom - z0
            extrusions.append(sk.ext(plane, sk.arched(depth - 2 * max(60.0, kick), 5, kick * 0.8, 0.0, z0 - 5), sk.sym(t), "cut"))
        a.add("side_panel", *extrusions)
    if overlay:
        oh, ohf = d.mm(0, 30), d.mm(0, 25)
        top = sk.box(-w / 2 - oh, w / 2 + oh, -depth / 2 - ohf, depth / 2, z_top, h, d.mm(0, 20) if d.chance(0.4) else 0.0)
    else:
        top = sk.box(-w / 2 + t - OV, w / 2 - t + OV, -depth / 2, depth / 2, z_top, h)
    if cornice:
        c = d.mm(15, 40)
        a.add("top", top, sk.box(-w / 2 - c, w / 2 + c, -depth / 2 - c, depth / 2, h - 1, h + d.mm(30, 70), op="join"))
    else:
        a.add("top", top)
    a.add("bottom", sk.box(-w / 2 + t - OV, w / 2 - t + OV, -depth / 2, depth / 2 - bt + OV, z_bottom, z_bottom + t))
    back = [sk.box(-w / 2 + t - OV, w / 2 - t + OV, depth / 2 - bt, depth / 2, z_bottom, z_top + OV)]
    if d.chance(0.3):  # cable holes through the back
        k, r = d.randint(1, 2), d.mm(20, 40)
        z = z_bottom + min(d.mm(80, 200), (z_top - z_bottom) / 2)
        for i in range(k):
            x = 0.0 if k == 1 else (i - 0.5) * w * 0.5
            back.append(sk.ext(sk.frontal(0, depth / 2 + 1, 0), sk.circle(r, x, z), sk.one(bt + 2), "cut"))
    a.add("back_panel", *back)
    return Carcass(w, depth, t, bt, z_bottom + t, z_top, -depth / 2)


def _shelves(a, c, levels, x0, x1, inset=10.0, label="shelf"):
    st = c.t
    for z in levels:
        a.add(label, sk.box(x0 - OV, x1 + OV, c.y_face + inset, c.depth / 2 - c.bt + OV, z, z + st))


def _dividers(a, c, xs, z0, z1):
    for x in xs:
        a.add("divider", sk.box(x - c.t / 2, x + c.t / 2, c.y_face, c.depth / 2 - c.bt + OV, z0 - OV, z1 + OV))


class Front(NamedTuple):
    """How the fronts of one piece look, drawn once so that every door and drawer matches."""

    look: str  # slab, shaker or glazed
    handle: str  # a door handle kind, or 'cut' for a routed finger slot
    pull: str  # drawers: members.PULLS
    drawer_handle: str
    arch: float  # glazed doors: the window's arch as a fraction of its width (0: square)


def _front_style(d):
    arch = d.uniform(0.05, 0.3) if d.chance(0.4) else 0.0
    return Front(d.pick(LOOKS), d.pick(mb.HANDLE_KINDS + ("cut",)), d.pick(mb.PULLS), d.pick(mb.HANDLE_KINDS), arch)


def _door(a, front, x0, x1, z0, z1, y_face, hinge, handle_z):
    """One overlay door on the carcass front, the handle on the stile away from the hinge."""
    look, handle_kind = front.look, front.handle
    dt = 20.0
    w, h = x1 - x0, z1 - z0
    xc, zc = (x0 + x1) / 2, (z0 + z1) / 2
    face = y_face - dt  # the door's front face
    m = min(90.0, max(60.0, min(w, h) * 0.18))  # stile and rail width
    if min(w, h) < 2 * m + 80:
        look = "slab"  # too small for a frame
    if look == "glazed":
        rise = min(80.0, (w - 2 * m) * front.arch)
        if rise >= 10.0:
            hole = sk.arched(w - 2 * m, h - 2 * m - rise, rise, xc, z0 + m)
            pane = sk.arched(w - 2 * m + 16, h - 2 * m - rise + 16, rise, xc, z0 + m - 8)
        else:
            hole = sk.rect(w - 2 * m, h - 2 * m, xc, zc)
            pane = sk.rect(w - 2 * m + 16, h - 2 * m + 16, xc, zc)
        door = [sk.ext(sk.frontal(0, y_face + OV, 0), sk.rect(w, h, xc, zc), sk.one(dt + OV), holes=(hole,))]
    else:
        door = [sk.box(x0, x1, face, y_face + OV, z0, z1)]
        if look == "shaker":  # the recessed centre panel is a shallow cut
            door.append(sk.ext(sk.frontal(0, face + 5, 0), sk.rect(w - 2 * m, h - 2 * m, xc, zc), sk.one(6), "cut"))
    xh = x1 - 40 if hinge == "left" else x0 + 40
    if handle_kind == "cut":  # the slot keeps 20 mm clear of the door's edges (never tangent to them)
        length = min(160.0, h * 0.3, 2 * (min(handle_z - z0, z1 - handle_z) - 20))
        door.append(sk.ext(sk.frontal(0, y_face + OV + 1, 0), sk.slot(length, 22, xh, handle_z, vertical=True),
                           sk.one(dt + OV + 2), "cut"))
    a.add("door", *door)
    if look == "glazed":
        a.add("door_panel", sk.ext(sk.frontal(0, y_face - 4, 0), pane, sk.one(dt - 10)))
    if handle_kind != "cut":
        a.add("handle", *mb.handle(handle_kind, xh, face, handle_z, min(200.0, h * 0.25), vertical=True))


def _door_pair(a, front, x0, x1, z0, z1, y_face, handle_z):
    """Two doors meeting in the middle, hinged on the outside: mirror symmetric."""
    xm = (x0 + x1) / 2
    _door(a, front, x0, xm - GAP / 2, z0, z1, y_face, "left", handle_z)
    _door(a, front, xm + GAP / 2, x1, z0, z1, y_face, "right", handle_z)


# ----------------------------------------------------------------------------- closed storage


def cabinet(d):
    """One or two doors, sometimes under a row of drawers, shelves behind."""
    a = Assembly("storagefurniture")
    w, depth, h = d.mm(450, 1200), d.mm(350, 600), d.mm(700, 1400)
    c = _carcass(d, a, w, depth, h, d.pick(("plinth", "legs", "floor")))
    front = _front_style(d)
    x0, x1 = -w / 2 + GAP, w / 2 - GAP
    z1 = c.z_ceiling + c.t - GAP
    if d.chance(0.35):
        dh = d.mm(130, 200)
        split = w > 800 and d.chance(0.5)
        mids = ((x0, -GAP / 2), (GAP / 2, x1)) if split else ((x0, x1),)
        for a0, a1 in mids:
            mb.drawer_stack(a, 1, front.pull, front.drawer_handle, a0, a1, c.y_face, z1 - dh, z1)
        z1 -= dh + GAP
    z0 = c.z_floor - c.t + GAP
    _shelves(a, c, [z0 + (z1 - z0) * k / 3 for k in (1, 2)][: d.randint(1, 2)], -c.x_in, c.x_in)
    handle_z = z1 - 80 if h < 1000 else (z0 + z1) / 2
    if w <= 600 or d.chance(0.2):
        _door(a, front, x0, x1, z0, z1, c.y_face, d.pick(("left", "right")), handle_z)
        return a.program(NO_SYMMETRY, "cabinet")
    _door_pair(a, front, x0, x1, z0, z1, c.y_face, handle_z)
    return a.program(MIRROR_X, "cabinet")


def wardrobe(d):
    """Two or three tall doors, sometimes over drawers, a cornice, a hanging divider and shelf."""
    a = Assembly("storagefurniture")
    n = d.pick((2, 2, 3))
    w, depth, h = d.mm(800, 1200) if n == 2 else d.mm(1200, 1800), d.mm(550, 650), d.mm(1800, 2200)
    c = _carcass(d, a, w, depth, h, d.pick(("plinth", "plinth", "legs")), cornice=d.chance(0.6))
    front = _front_style(d)
    if front.handle == "knob":
        front = front._replace(handle="bar")  # tall doors get long handles
    x0, x1 = -w / 2 + GAP, w / 2 - GAP
    z0, z1 = c.z_floor - c.t + GAP, c.z_ceiling + c.t - GAP
    if d.chance(0.4):
        k = d.randint(1, 2)
        top = z0 + k * d.mm(180, 240)
        mb.drawer_stack(a, k, front.pull, front.drawer_handle, x0, x1, c.y_face, z0, top)
        z0 = top + GAP
    _dividers(a, c, [0.0] if n == 2 else [-w / 6], c.z_floor, c.z_ceiling)
    _shelves(a, c, [c.z_ceiling - d.mm(300, 400)], -c.x_in, c.x_in)
    handle_z = c.z_floor + d.mm(900, 1100)
    if n == 2:
        _door_pair(a, front, x0, x1, z0, z1, c.y_face, handle_z)
        return a.program(MIRROR_X, "wardrobe")
    third = (x1 - x0) / 3
    _door(a, front, x0, x0 + third - GAP / 2, z0, z1, c.y_face, "left", handle_z)
    _door_pair(a, front, x0 + third + GAP / 2, x1, z0, z1, c.y_face, handle_z)
    return a.program(NO_SYMMETRY, "wardrobe")


def nightstand(d):
    """Drawers, a drawer over an open shelf, or a drawer over a door, on legs or a plinth."""
    a = Assembly("storagefurniture")
    w, depth, h = d.mm(380, 600), d.mm(330, 450), d.mm(450, 700)
    c = _carcass(d, a, w, depth, h, d.pick(("legs", "legs", "plinth", "floor")))
    front = _front_style(d)
    x0, x1 = -w / 2 + GAP, w / 2 - GAP
    z0, z1 = c.z_floor - c.t + GAP, c.z_ceiling + c.t - GAP
    layout = d.pick(("drawers", "drawer_shelf", "drawer_door"))
    if layout == "drawers":
        mb.drawer_stack(a, d.randint(1, 3), front.pull, front.drawer_handle, x0, x1, c.y_face, z0, z1)
        return a.program(MIRROR_X, "nightstand")
    dh = min(d.mm(120, 180), (z1 - z0) * 0.45)
    mb.drawer_stack(a, 1, front.pull, front.drawer_handle, x0, x1, c.y_face, z1 - dh, z1)
    if layout == "drawer_shelf":
        _shelves(a, c, [z1 - dh - c.t - GAP], -c.x_in, c.x_in, inset=0.0)
        if d.chance(0.5):
            _shelves(a, c, [(z0 + z1 - dh) / 2 - c.t], -c.x_in, c.x_in, inset=30.0)
        return a.program(MIRROR_X, "nightstand")
    _door(a, front, x0, x1, z0, z1 - dh - GAP, c.y_face, d.pick(("left", "right")), z1 - dh - 60)
    return a.program(NO_SYMMETRY, "nightstand")


def sideboard(d):
    """Two to four bays behind doors or drawers, split by dividers, sometimes a row of drawers
    over the doors; symmetric layouts are mirror symmetric, the rest have no symmetry."""
    a = Assembly("storagefurniture")
    w, depth, h = d.mm(1200, 2200), d.mm(400, 520), d.mm(700, 900)
    c = _carcass(d, a, w, depth, h, d.pick(("legs", "plinth", "floor")))
    front = _front_style(d)
    bays = d.pick((("doors", "doors"), ("doors", "drawers", "doors"), ("doors", "drawers"), ("doors", "doors", "doors"),
                   ("drawers", "doors", "doors", "drawers")))
    x0, x1 = -w / 2 + GAP, w / 2 - GAP
    z0, z1 = c.z_floor - c.t + GAP, c.z_ceiling + c.t - GAP
    if "drawers" not in bays and d.chance(0.5):  # a row of drawers over the doors
        dh = d.mm(120, 180)
        for i in range(len(bays)):
            b0 = x0 + (x1 - x0) * i / len(bays)
            b1 = x0 + (x1 - x0) * (i + 1) / len(bays)
            mb.drawer_stack(a, 1, front.pull, front.drawer_handle, b0 + GAP / 2, b1 - GAP / 2, c.y_face, z1 - dh, z1)
        z1 -= dh + GAP
    n = len(bays)
    edges = [x0 + (x1 - x0) * i / n for i in range(n + 1)]
    _dividers(a, c, [-w / 2 + w * i / n for i in range(1, n)], c.z_floor, c.z_ceiling)
    symmetric = bays == bays[::-1]
    drawers = d.randint(2, 3)
    for i, bay in enumerate(bays):
        b0, b1 = edges[i] + (GAP / 2 if i else 0.0), edges[i + 1] - (GAP / 2 if i < n - 1 else 0.0)
        middle = (b0 + b1) / 2
        if bay == "drawers":
            mb.drawer_stack(a, drawers, front.pull, front.drawer_handle, b0, b1, c.y_face, z0, z1)
        elif b1 - b0 > 550:
            _door_pair(a, front, b0, b1, z0, z1, c.y_face, z1 - 70)
        else:  # a single door hinges on the outer side, its handle towards the middle
            if abs(middle) < 1.0:
                symmetric = False  # a single door in the middle has its handle on one side
            _door(a, front, b0, b1, z0, z1, c.y_face, "left" if middle < 1.0 else "right", z1 - 70)
    return a.program(MIRROR_X if symmetric else NO_SYMMETRY, "sideboard")


# ----------------------------------------------------------------------------- open storage


def bookcase(d):
    """Shelves between sides, sometimes a divider, a face frame or doors on the lowest bay."""
    a = Assembly("storagefurniture")
    w, depth, h = d.mm(600, 1200), d.mm(250, 400), d.mm(1200, 2200)
    c = _carcass(d, a, w, depth, h, d.pick(("plinth", "floor", "legs"), (3, 3, 1)), cornice=d.chance(0.3))
    n = d.randint(3, 7)
    pitch = (c.z_ceiling - c.z_floor) / n
    levels = [c.z_floor + pitch * k - c.t / 2 for k in range(1, n)]
    symmetric = True
    if w > 900 and d.chance(0.4):
        x = 0.0 if d.chance(0.6) else d.mm(-w * 0.2, w * 0.2)
        symmetric = abs(x) < 1.0
        _dividers(a, c, [x], c.z_floor, c.z_ceiling)
    doors = d.chance(0.3)
    if doors:  # doors on the lowest bay
        z_door_top = levels[0] + c.t
        _door_pair(a, _front_style(d), -w / 2 + GAP, w / 2 - GAP, c.z_floor - c.t + GAP, z_door_top, c.y_face, z_door_top - 60)
    _shelves(a, c, levels, -c.x_in, c.x_in)
    if not doors and d.chance(0.4):  # a face frame: two stiles and a top rail proud of the carcass front
        fw, ft = d.mm(35, 60), 18.0
        y0, y1 = c.y_face - ft, c.y_face + OV
        for x0, x1 in ((-w / 2, -w / 2 + fw), (w / 2 - fw, w / 2)):
            a.add("frame", sk.box(x0, x1, y0, y1, c.z_floor - c.t, c.z_ceiling))
        rh = d.mm(60, 100)
        rail = sk.arched(w - 2 * fw + 2 * OV, rh, 0.0, 0.0, c.z_ceiling - rh, bottom_rise=d.mm(0, 40))
        a.add("frame", sk.ext(sk.frontal(0, y1, 0), rail, sk.one(ft + OV)))
    return a.program(MIRROR_X if symmetric else NO_SYMMETRY, "bookcase")


def open_shelving(d):
    kind = d.pick(("rack", "cubes", "revolving"), (3, 2, 1))
    if kind == "revolving":
        return _revolving(d)
    if kind == "cubes":
        return _cubes(d)
    return _rack(d)


def _rack(d):
    """A metal-framed rack: four posts (frame), shelves through them, optional back bracing."""
    a = Assembly("storagefurniture")
    w, depth, h = d.mm(600, 1500), d.mm(300, 500), d.mm(800, 2000)
    s = d.mm(20, 40)
    round_posts = d.chance(0.4)
    xp, yp = w / 2 - s / 2, depth / 2 - s / 2
    for x in (-xp, xp):
        for y in (-yp, yp):
            a.add("frame", sk.post(x, y, 0.0, h, sk.circle(s / 2) if round_posts else sk.rect(s, s)))
    n = d.randint(3, 6)
    st = d.mm(18, 30)
    bottom = d.mm(80, 200)
    for k in range(n):
        z = bottom + (h - st - bottom) * k / (n - 1)
        a.add("shelf", sk.box(-w / 2 + 2, w / 2 - 2, -depth / 2 + 2, depth / 2 - 2, z, z + st))
    if d.chance(0.5):  # X bracing across the back
        zc = (bottom + h) / 2
        for sd in (-1, 1):
            a.add("frame", mb.rail((-xp, yp, zc - sd * (h - bottom) * 0.4), (xp, yp, zc + sd * (h - bottom) * 0.4), 10, 10, True))
    return a.program(MIRROR_X, "open_shelving")


def _cubes(d):
    """Cube shelving: a grid of open bays between sides, top and bottom; uneven columns break
    the symmetry; some units have a back panel."""
    a = Assembly("storagefurniture")
    cols, rows = d.randint(2, 4), d.randint(2, 5)
    cell, t = d.mm(300, 400), d.mm(15, 25)
    widths = [cell] * cols
    if cols > 2 and d.chance(0.4):
        widths[0] = d.mm(cell * 0.5, cell * 0.8)
    w = sum(widths) + (cols + 1) * t
    h = rows * cell + (rows + 1) * t
    depth = d.mm(300, 400)
    for sd in (-1, 1):
        a.add("side_panel", sk.ext(sk.lateral(sd * (w / 2 - t / 2), 0, 0), sk.rect(depth, h, 0.0, h / 2), sk.sym(t / 2)))
    a.add("top", sk.box(-w / 2 + t - OV, w / 2 - t + OV, -depth / 2, depth / 2, h - t, h))
    a.add("bottom", sk.box(-w / 2 + t - OV, w / 2 - t + OV, -depth / 2, depth / 2, 0.0, t))
    x = -w / 2 + t
    for width in widths[:-1]:
        x += width
        a.add("divider", sk.box(x, x + t, -depth / 2, depth / 2, t - OV, h - t + OV))
        x += t
    for r in range(1, rows):
        z = r * (cell + t)
        a.add("shelf", sk.box(-w / 2 + t - OV, w / 2 - t + OV, -depth / 2, depth / 2, z, z + t))
    if d.chance(0.4):
        a.add("back_panel", sk.box(-w / 2 + t - OV, w / 2 - t + OV, depth / 2 - 6, depth / 2 + 2, t - OV, h - t + OV))
    symmetric = widths == widths[::-1]
    return a.program(MIRROR_X if symmetric else NO_SYMMETRY, "open_shelving")


def _revolving(d):
    """A revolving bookcase: square shelves around a cross of dividers, the same from all four sides."""
    a = Assembly("storagefurniture")
    side, h, t = d.mm(400, 600), d.mm(700, 1600), d.mm(15, 22)
    n = d.randint(2, 4)
    base = d.mm(40, 80)
    a.add("plinth", sk.ext(sk.horizontal(0, 0, 0), sk.circle(side * 0.35), sk.one(base + OV)))
    a.add("bottom", sk.box(-side / 2, side / 2, -side / 2, side / 2, base, base + t))
    a.add("top", sk.box(-side / 2, side / 2, -side / 2, side / 2, h - t, h))
    for k in range(1, n):
        z = base + (h - base) * k / n
        a.add("shelf", sk.box(-side / 2, side / 2, -side / 2, side / 2, z, z + t))
    a.add("divider", sk.box(-side / 2 + 5, side / 2 - 5, -t / 2, t / 2, base + t - OV, h - t + OV))
    a.add("divider", sk.box(-t / 2, t / 2, -side / 2 + 5, side / 2 - 5, base + t - OV, h - t + OV))
    return a.program(rotational(4), "open_shelving")


STYLES = {
    "cabinet": cabinet,
    "bookcase": bookcase,
    "wardrobe": wardrobe,
    "nightstand": nightstand,
    "sideboard": sideboard,
    "open_shelving": open_shelving,
}
# Style weights of `img2cad data generate --mix`, in STYLES order. "default" must never change: it
# is what every seed generated so far was drawn with (the benchmark's data among them).
MIXES = {
    "default": {"cabinet": 3, "bookcase": 3, "wardrobe": 2, "nightstand": 3, "sideboard": 3, "open_shelving": 2},
    # what homes and offices have most: bookcases (a closed carcass with a back panel), then cabinets
    # and grid shelving (open_shelving: cube grids, racks; a held-out style, dropped by --styles training)
    "home": {"cabinet": 3, "bookcase": 6, "wardrobe": 2, "nightstand": 2, "sideboard": 2, "open_shelving": 3},
}
