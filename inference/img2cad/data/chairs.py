"""Chair programs: four-legged dining chairs, armchairs (framed, tablet-arm, upholstered club),
office swivel chairs, stools and bar stools, benches.

Sizes follow real furniture (seat tops 420–520 mm, bar stools 650–800 mm). The
front faces -y, so backs sit at +y; the seat's back legs continue as back posts.
"""

import math

from . import members as mb
from . import sketch as sk
from .assembly import MIRROR_X, NO_SYMMETRY, Assembly, rotational

OV = mb.OVERLAP
BACKS = ("solid", "holes", "slats", "ladder", "upholstered", "curved")


def generate(d, weights=None):
    """(style, program) for one random chair; `weights` (style -> weight, see sample.style_weights)
    default to MIXES["default"]."""
    weights = weights or MIXES["default"]
    style = d.pick(tuple(weights), tuple(weights.values()))
    return style, STYLES[style](d)


# ----------------------------------------------------------------------------- framed chairs


def dining(d, arms=False):
    a = Assembly("chair")
    w, depth, h = d.mm(400, 500), d.mm(400, 480), d.mm(430, 480)
    ts = d.mm(18, 45)
    zb = h - ts
    w_back = w - d.mm(40, 90) if d.chance(0.35) else w
    s = d.mm(28, 42)
    inset = d.mm(8, 25)
    xf, xb = w / 2 - inset - s / 2, w_back / 2 - inset - s / 2
    yf, yb = -depth / 2 + inset + s / 2, depth / 2 - inset - s / 2
    _seat(d, a, w, w_back, depth, zb, ts)
    kind = d.pick(mb.LEG_KINDS)
    for x, y in ((-xf, yf), (xf, yf), (-xb, yb), (xb, yb)):
        a.add("leg", *mb.leg(kind, x, y, 0.0, zb + OV, s))
    if d.chance(0.55):
        mb.rails(d, a, "seat_frame", xf, xb, yf, yb, zb)
    mb.stretchers(d, a, xf, xb, yf, yb, d.mm(110, 220), s)
    tilt = d.mm(0, 14)
    top = h + d.mm(360, 520)
    _back(d, a, d.pick(BACKS), xb, yb, zb, h, top, tilt, s, kind in ("round", "turned"))
    if not arms:
        return a.program(MIRROR_X, "dining")
    tablet = d.chance(0.3)
    z_arm = h + d.mm(200, 260)
    support = sk.circle(s * 0.4) if d.chance(0.5) else sk.rect(s * 0.8, s * 0.8)
    aw, at, round_end, overhang = d.mm(40, 70), d.mm(20, 32), d.uniform(0.1, 0.49), d.mm(15, 40)
    for side in ((1,) if tablet else (-1, 1)):
        x = side * xf
        a.add("arm_support", sk.post(x, yf, zb, z_arm + OV, support))
        if tablet:  # a writing tablet on the right arm only: no symmetry left
            tw, tl = d.mm(240, 300), d.mm(420, 520)
            pad = sk.oval(tw, tl) if d.chance(0.4) else sk.rounded_rect(tw, tl, d.mm(30, 80))
            a.add("arm", sk.ext(sk.horizontal(x + tw / 2 - 60, yf + 80 - tl / 2, z_arm), pad, sk.one(d.mm(14, 22))))
        else:
            y0 = yf - s / 2 - overhang
            y1 = yb + (z_arm - zb) * math.tan(math.radians(tilt)) + s / 2  # reaches the back post
            a.add("arm", sk.ext(sk.horizontal(x, (y0 + y1) / 2, z_arm), sk.rounded_rect(aw, y1 - y0, aw * round_end), sk.one(at)))
    return a.program(NO_SYMMETRY if tablet else MIRROR_X, "armchair")


def armchair(d):
    return dining(d, arms=True)


def _seat(d, a, w, w_back, depth, zb, ts):
    """The seat board: rectangular, rounded, tapering to the back or with a bowed front;
    sometimes dished (a shallow cut) or perforated (through cuts)."""
    shape = d.pick(("rect", "rounded", "trapezoid", "bowed"))
    if w_back < w or shape == "trapezoid":
        outline = sk.polygon([(-w / 2, -depth / 2), (w / 2, -depth / 2), (w_back / 2, depth / 2), (-w_back / 2, depth / 2)])
    elif shape == "rounded":
        outline = sk.rounded_rect(w, depth, d.mm(20, 90))
    elif shape == "bowed":
        outline = sk.arched(w, depth, d.mm(0, 25), 0.0, -depth / 2, bottom_rise=-d.mm(15, 40))
    else:
        outline = sk.rect(w, depth)
    extrusions = [sk.ext(sk.horizontal(0, 0, zb), outline, sk.one(ts))]
    finish = d.pick(("plain", "dish", "holes"), (6, 2, 2))
    if finish == "dish" and ts >= 25:
        dish = d.mm(5, 10)
        extrusions.append(sk.ext(sk.horizontal(0, -10, zb + ts - dish), sk.rounded_rect(w_back - 90, depth - 110, 50),
                                 sk.one(dish + 1), "cut"))
    elif finish == "holes":
        n, r = d.randint(2, 4), d.mm(8, 16)
        pitch = min(70.0, (w_back - 140) / (n - 1))
        for i in range(n):
            x = (i - (n - 1) / 2) * pitch
            extrusions.append(sk.ext(sk.horizontal(x, depth * 0.1, zb - 1), sk.circle(r), sk.one(ts + 2), "cut"))
    a.add("seat", *extrusions)


def _back(d, a, kind, xb, yb, zb, h, top, tilt, s, round_posts):
    """The back in a plane leaning `tilt` degrees from the seat bottom at the back legs:
    posts (back_frame), then a solid, perforated, slatted, ladder, upholstered or curved back."""
    lean = math.tan(math.radians(tilt))
    length = (top - zb) / math.cos(math.radians(tilt))  # along the leaning plane
    plane = sk.frontal(0, yb, zb, tilt)
    seat_v = (h - zb) / math.cos(math.radians(tilt))
    shell = kind == "curved" and d.chance(0.5)
    posts = not shell and (kind in ("slats", "ladder", "upholstered", "curved") or d.chance(0.5))
    if posts:  # a little thinner than the legs they stand in, and starting inside them: no shared surfaces
        section = sk.circle(s * 0.45) if round_posts else sk.rect(s * 0.9, s * 0.9)
        for side in (-1, 1):
            a.add("back_frame", sk.beam((side * xb, yb - lean * OV, zb - OV), (side * xb, yb + lean * (top - zb), top), section))
    span = 2 * xb
    if kind in ("solid", "holes"):
        _back_panel(d, a, kind, plane, span, s, seat_v, length, posts)
    elif kind in ("slats", "upholstered"):
        _framed_back(d, a, kind, plane, span, s, seat_v, length)
    elif kind == "ladder":
        n, sh = d.randint(2, 5), d.mm(35, 70)
        gap = (length - seat_v - 80) / n
        curve, th = d.mm(0, 25), d.mm(7, 11)
        for i in range(n):
            v0 = length - 10 - sh - i * gap
            a.add("back_slat", sk.ext(plane, sk.arched(span, sh, curve, 0.0, v0 - curve, bottom_rise=curve), sk.sym(th)))
    elif shell:  # a tub back: one band bowed around the sitter, standing in the seat
        rt, bow = d.mm(12, 20), d.mm(30, 70)
        outline = sk.band(span + s - 2 * rt, rt, bow, 0.0, yb + s / 2 - rt)
        a.add("back", sk.ext(sk.horizontal(0, 0, zb + 2), outline, sk.one(top - zb - 2)))
    else:  # bow-shaped rails in plan resting on the post tops
        bow, rt, rh = d.mm(20, 60), s * 0.8, d.mm(50, 90)
        for i in range(d.randint(1, 2)):
            z1 = top - i * d.mm(130, 170)
            y_post = yb + lean * (z1 - rh / 2 - zb)
            a.add("back_frame", sk.ext(sk.horizontal(0, 0, z1 - rh), sk.band(span, rt, bow, 0.0, y_post + bow - rt / 2), sk.one(rh)))


def _back_panel(d, a, kind, plane, span, s, seat_v, length, posts):
    """A solid back board over the posts, or standing in the seat when there are none."""
    bottom = seat_v + d.mm(40, 120) if posts else 0.0
    height = length - bottom - (d.mm(0, 30) if posts else 0.0)
    width = span + s if posts else span + d.mm(0, 40)
    shape = d.pick(("rect", "rounded", "arched", "oval") if posts else ("rect", "rounded", "arched"))
    if shape == "arched":
        outline = sk.arched(width, height - 40, d.mm(20, 60), 0.0, bottom)
    elif shape == "oval":
        outline = sk.oval(width, height, 0.0, bottom + height / 2)
    elif shape == "rounded":
        outline = sk.rounded_rect(width, height, d.mm(20, 80), 0.0, bottom + height / 2)
    else:
        outline = sk.rect(width, height, 0.0, bottom + height / 2)
    th = d.mm(14, 24)
    extrusions = [sk.ext(plane, outline, sk.sym(th / 2))]
    if kind == "holes":
        extrusions += _back_cuts(d, plane, width, bottom, height, th)
    a.add("back", *extrusions)


def _framed_back(d, a, kind, plane, span, s, seat_v, length):
    """Top rail (straight or arched), optional lower rail, and vertical slats or an upholstered pad."""
    rail_h = d.mm(50, 90)
    if d.chance(0.5):
        rail_bottom = length - rail_h - 20
        rail = sk.arched(span, rail_h, d.mm(15, 40), 0.0, rail_bottom)
    else:
        rail_bottom = length - rail_h
        rail = sk.rect(span, rail_h, 0.0, length - rail_h / 2)
    a.add("back_frame", sk.ext(plane, rail, sk.sym(s * 0.35)))
    if d.chance(0.6):
        low = seat_v + d.mm(60, 140)
        a.add("back_frame", sk.ext(plane, sk.rect(span, 40, 0.0, low + 20), sk.sym(s * 0.35)))
    else:
        low = seat_v - OV
    high = rail_bottom + OV
    if kind == "upholstered":
        a.add("back", sk.ext(plane, sk.rect(span - 2, high - low, 0.0, (low + high) / 2), sk.sym(d.mm(20, 35))))
        return
    n = d.randint(1, 6)
    pitch = (span - s) / n
    sw = d.mm(60, 140) if n == 1 else min(d.mm(18, 50), pitch - 8)
    splat = n == 1 and d.chance(0.5)
    th = d.mm(5, 9)
    for i in range(n):
        x = -span / 2 + s / 2 + pitch * (i + 0.5)
        outline = sk.trapezoid(sw * 0.7, sw, high - low, x, low) if splat else sk.rect(sw, high - low, x, (low + high) / 2)
        a.add("back_slat", sk.ext(plane, outline, sk.sym(th)))


def _back_cuts(d, plane, width, bottom, height, th):
    """Through cuts in a solid back: a hand slot, a row of round holes, a window or vertical slots."""
    kind = d.pick(("slot", "circles", "window", "slots"))
    through = sk.sym(th)
    if kind == "slot":
        return [sk.ext(plane, sk.slot(min(140.0, width * 0.4), 28, 0.0, bottom + height - 80), through, "cut")]
    if kind == "circles":
        n, r = d.randint(2, 5), d.mm(10, 20)
        pitch = (width - 100) / (n - 1)
        return [sk.ext(plane, sk.circle(r, (i - (n - 1) / 2) * pitch, bottom + height * 0.6), through, "cut") for i in range(n)]
    if kind == "window":
        return [sk.ext(plane, sk.rounded_rect(width * 0.5, height * 0.35, 20, 0.0, bottom + height * 0.55), through, "cut")]
    n = d.randint(2, 4)
    pitch = width * 0.6 / n
    return [sk.ext(plane, sk.slot(height * 0.45, 20, (i - (n - 1) / 2) * pitch, bottom + height * 0.5, vertical=True), through, "cut")
            for i in range(n)]


# ----------------------------------------------------------------------------- upholstered club chair


def club(d):
    a = Assembly("chair")
    w, depth, h = d.mm(700, 950), d.mm(700, 880), d.mm(400, 450)
    aw, bd = d.mm(90, 180), d.mm(120, 220)
    foot_h = d.mm(50, 150)
    base_top = h - d.mm(100, 160)
    a.add("seat_frame", sk.box(-w / 2, w / 2, -depth / 2, depth / 2, foot_h, base_top, d.mm(0, 40)))
    a.add("seat", sk.box(-w / 2 + aw - OV, w / 2 - aw + OV, -depth / 2 + 15, depth / 2 - bd + OV, base_top - OV, h, d.mm(10, 40)))
    arm_top = h + d.mm(160, 260)
    arm_shape = d.pick(("rect", "rolled", "rounded"))
    rise, radius = d.mm(30, 60), d.mm(30, 80)
    for side in (-1, 1):
        if arm_shape == "rolled":
            outline = sk.arched(depth, arm_top - foot_h - 40, rise, 0.0, foot_h)
        elif arm_shape == "rounded":
            outline = sk.rounded_rect(depth, arm_top - foot_h, radius, 0.0, (arm_top + foot_h) / 2)
        else:
            outline = sk.rect(depth, arm_top - foot_h, 0.0, (arm_top + foot_h) / 2)
        a.add("arm", sk.ext(sk.lateral(side * (w / 2 - aw / 2), 0, 0), outline, sk.sym(aw / 2)))
    height = h + d.mm(330, 520) - foot_h
    back_w = w - 2 * aw + 2 * OV if d.chance(0.5) else w
    shape = d.pick(("rect", "arched", "rounded"))
    if shape == "arched":
        outline = sk.arched(back_w, height - 60, d.mm(30, 90), 0.0, 0.0)
    elif shape == "rounded":
        outline = sk.rounded_rect(back_w, height, d.mm(40, 120), 0.0, height / 2)
    else:
        outline = sk.rect(back_w, height, 0.0, height / 2)
    a.add("back", sk.ext(sk.frontal(0, depth / 2 - bd / 2, foot_h, d.mm(0, 6)), outline, sk.sym(bd / 2)))
    fs = d.mm(35, 60)
    kind = d.pick(("square", "round", "tapered", "turned"))
    for x, y in ((-1, -1), (1, -1), (-1, 1), (1, 1)):
        a.add("foot", *mb.leg(kind, x * (w / 2 - fs / 2 - 20), y * (depth / 2 - fs / 2 - 20), 0.0, foot_h + OV, fs))
    return a.program(MIRROR_X, "club")


# ----------------------------------------------------------------------------- office chair


def office(d):
    """Five-spoke swivel base on casters or glides, gas column, mechanism, seat, back on a spine,
    optional arms and headrest; tall drafting chairs get a foot ring on bars."""
    a = Assembly("chair")
    drafting = d.chance(0.2)
    h = d.mm(640, 760) if drafting else d.mm(440, 520)
    w, depth, ts = d.mm(440, 520), d.mm(420, 500), d.mm(50, 90)
    zb = h - ts
    casters = d.chance(0.75)
    wheel_r = d.mm(22, 32)
    z_spoke = 2 * wheel_r + d.mm(15, 30) if casters else d.mm(25, 40)
    hub_r, col_r = d.mm(30, 45), d.mm(14, 22)
    reach, spoke_h, spoke_w = d.mm(280, 350), d.mm(30, 50), d.mm(28, 44)
    if d.chance(0.5):
        spoke = sk.polygon([(0, 0), (reach, 0), (reach, spoke_h * 0.6), (hub_r, spoke_h), (0, spoke_h)])
    else:
        spoke = sk.rect(reach, spoke_h, reach / 2, spoke_h / 2)
    tip = reach - 18
    for k in range(5):
        yaw = -90.0 + 72.0 * k  # one spoke points to the front: the base mirrors about x = 0
        a.add("spoke", sk.ext(sk.radial(yaw, 0, 0, z_spoke), spoke, sk.sym(spoke_w / 2)))
        if casters:
            a.add("caster", sk.ext(sk.radial(yaw, 0, 0, 0), sk.circle(wheel_r, tip, wheel_r), sk.sym(12)),
                  sk.ext(sk.horizontal(0, 0, wheel_r, yaw), sk.circle(8, tip, 0), sk.one(z_spoke - wheel_r + OV), "join"))
        else:
            a.add("foot", sk.ext(sk.horizontal(0, 0, 0, yaw), sk.circle(18, tip, 0), sk.one(z_spoke + OV)))
    z_mech = zb - d.mm(40, 70)
    a.add("swivel_column", sk.post(0, 0, z_spoke, z_spoke + spoke_h + 20, sk.circle(hub_r)),
          sk.post(0, 0, z_spoke + spoke_h, z_mech + OV, sk.circle(col_r), op="join"))
    mw, md = d.mm(160, 260), d.mm(160, 240)
    a.add("seat_frame", sk.box(-mw / 2, mw / 2, -md / 2, md / 2, z_mech, zb + OV))
    a.add("seat", sk.ext(sk.horizontal(0, 0, zb), sk.rounded_rect(w, depth, d.mm(40, 110)), sk.one(ts)))
    _office_back(d, a, h, depth, z_mech, headrest=not drafting and d.chance(0.4))
    if d.chance(0.6):
        _office_arms(d, a, w, zb, h)
    if drafting:
        z_ring, radius, rw, rt = d.mm(220, 300), d.mm(190, 240), d.mm(18, 26), d.mm(14, 20)
        a.add("foot_ring", sk.ext(sk.horizontal(0, 0, z_ring), sk.circle(radius), sk.one(rt), holes=(sk.circle(radius - rw),)))
        n = d.pick((3, 5))
        bar = sk.rect(radius - rw / 2 - col_r + OV, rt, (col_r - OV + radius - rw / 2) / 2, rt / 2)
        for k in range(n):
            a.add("bar", sk.ext(sk.radial(-90.0 + 360.0 / n * k, 0, 0, z_ring), bar, sk.sym(8)))
    return a.program(MIRROR_X, "office")


def _office_back(d, a, h, depth, z_mech, headrest):
    """Backrest behind the seat carried by an L-shaped spine (back_frame) from the mechanism."""
    tilt = d.mm(0, 12)
    lean = math.tan(math.radians(tilt))
    th = d.mm(25, 60)
    y_back = depth / 2 + d.mm(10, 40) + th / 2
    plane = sk.frontal(0, y_back, h, tilt)
    lift, bw = d.mm(60, 150), d.mm(380, 480)
    bh = d.mm(350, max(360.0, min(600.0, (1050 if headrest else 1250) - h - lift)))  # tops out at 1.3 m
    shape = d.pick(("rounded", "oval", "arched"))
    if shape == "oval":
        outline = sk.oval(bw, bh, 0.0, lift + bh / 2)
    elif shape == "arched":
        outline = sk.arched(bw, bh - 50, d.mm(30, 80), 0.0, lift)
    else:
        outline = sk.rounded_rect(bw, bh, d.mm(40, 120), 0.0, lift + bh / 2)
    extrusions = [sk.ext(plane, outline, sk.sym(th / 2))]
    if d.chance(0.3):  # a ventilation / lumbar slot through the backrest
        extrusions.append(sk.ext(plane, sk.slot(bw * 0.45, d.mm(18, 30), 0.0, lift + bh * 0.3), sk.sym(th), "cut"))
    a.add("back", *extrusions)
    sw, st = d.mm(50, 80), d.mm(18, 26)
    zl, zh, zt = z_mech + 6, z_mech + 6 + st, h + lift + bh * 0.5

    def front(z):  # the spine's front face, just inside the back's rear face
        return y_back + th / 2 - 3 + (z - h) * lean

    spine = [(0, zl), (front(zl) + st, zl), (front(zt) + st, zt), (front(zt), zt), (front(zh), zh), (0, zh)]
    a.add("back_frame", sk.ext(sk.lateral(0, 0, 0), sk.polygon(spine), sk.sym(sw / 2)))
    if headrest:
        gap, hh, hw = d.mm(30, 60), d.mm(110, 170), d.mm(220, 320)
        v0 = lift + bh + gap
        pad = sk.oval(hw, hh, 0.0, v0 + hh / 2) if d.chance(0.5) else sk.rounded_rect(hw, hh, d.mm(20, 50), 0.0, v0 + hh / 2)
        a.add("headrest", sk.ext(plane, pad, sk.sym(d.mm(25, 45))),
              sk.ext(plane, sk.rect(40, gap + 40, 0.0, v0 - gap / 2), sk.sym(10), "join"))


def _office_arms(d, a, w, zb, h):
    """Arm pads on uprights that reach in under the seat."""
    z_arm = h + d.mm(180, 250)
    ya, rw, rd = d.mm(-40, 20), d.mm(20, 30), d.mm(50, 80)
    aw, al, at = d.mm(60, 90), d.mm(220, 300), d.mm(25, 40)
    out = d.mm(15, 35)
    pad_radius = d.mm(10, 29)
    for side in (-1, 1):
        x = side * (w / 2 + out)
        inner = side * (w / 2 - 80)
        a.add("arm_support", sk.post(x, ya, zb - 30, z_arm + OV, sk.rect(rw, rd)),
              sk.box(min(x, inner), max(x, inner), ya - rd / 2, ya + rd / 2, zb - 30, zb + OV, op="join"))
        a.add("arm", sk.ext(sk.horizontal(x, ya, z_arm), sk.rounded_rect(aw, al, pad_radius), sk.one(at)))


# ----------------------------------------------------------------------------- stools


def stool(d, bar=False):
    """Three or four legs (straight or splayed) under a round or square seat, with stretchers
    or a foot ring; bar stools may have a low back (then only mirror symmetric) or stand on a pedestal."""
    if bar and d.chance(0.35):
        return _pedestal_stool(d)
    a = Assembly("chair")
    h = d.mm(650, 800) if bar else d.mm(420, 500)
    ts = d.mm(25, 50)
    zb = h - ts
    n = d.pick((3, 4), (2, 3))
    round_seat = n == 3 or d.chance(0.6)
    radius = d.mm(150, 200) if round_seat else d.mm(150, 190)
    outline = sk.circle(radius) if round_seat else sk.rounded_rect(2 * radius, 2 * radius, d.mm(10, 60))
    seat = [sk.ext(sk.horizontal(0, 0, zb), outline, sk.one(ts))]
    if d.chance(0.3):  # a hand hole through the middle
        seat.append(sk.ext(sk.horizontal(0, 0, zb - 1), sk.circle(d.mm(15, 25)), sk.one(ts + 2), "cut"))
    elif d.chance(0.3):
        dish = d.mm(4, 9)
        seat.append(sk.ext(sk.horizontal(0, 0, h - dish), sk.circle(radius * 0.7), sk.one(dish + 1), "cut"))
    a.add("seat", *seat)
    s = d.mm(25, 40)
    r_top = radius * (0.6 if round_seat else 0.85)
    splay = d.mm(0, 12) if bar or d.chance(0.6) else 0.0
    lift = s / 2 * math.sin(math.radians(splay))
    r_bot = r_top + (zb - lift) * math.tan(math.radians(splay))
    yaws = [(90.0 if n == 3 else 45.0) + 360.0 / n * k for k in range(n)]
    kind = d.pick(mb.LEG_KINDS)
    round_leg = d.chance(0.5)

    def axis(yaw, z):  # a point on the leg axis at height z
        r = r_bot + (r_top - r_bot) * (z - lift) / (zb + OV - lift)
        return (r * math.cos(math.radians(yaw)), r * math.sin(math.radians(yaw)), z)

    for yaw in yaws:
        if splay:
            a.add("leg", sk.beam(axis(yaw, lift), axis(yaw, zb + OV), sk.circle(s / 2) if round_leg else sk.rect(s, s)))
        else:
            x, y, _ = axis(yaw, 0)
            a.add("leg", *mb.leg(kind, x, y, 0.0, zb + OV, s, yaw))
    z_low = d.mm(200, 300) if bar else d.mm(120, 200)
    if bar and d.chance(0.7):
        r_ring = math.hypot(*axis(yaws[0], z_low)[:2])
        rw = s + d.mm(10, 20)
        a.add("foot_ring", sk.ext(sk.horizontal(0, 0, z_low), sk.circle(r_ring + rw / 2), sk.one(d.mm(12, 20)),
                                  holes=(sk.circle(r_ring - rw / 2),)))
    elif d.chance(0.6):
        size = d.mm(14, 22)
        for k in range(n):
            a.add("stretcher", mb.rail(axis(yaws[k], z_low), axis(yaws[(k + 1) % n], z_low), size, size, round_leg))
    if bar and d.chance(0.4):
        _stool_back(d, a, radius, zb, h, s)
        return a.program(MIRROR_X, "bar_stool")
    return a.program(rotational(n), "bar_stool" if bar else "stool")


def bar_stool(d):
    return stool(d, bar=True)


def _stool_back(d, a, radius, zb, h, s):
    """A low back on two posts rising through the rear of the seat."""
    bx, yr = radius * 0.5, radius * 0.7
    top = h + d.mm(230, 340)
    section = sk.circle(s * 0.4)
    for side in (-1, 1):
        a.add("back_frame", sk.post(side * bx, yr, zb + OV, top, section))
    bh = d.mm(70, 140)
    if d.chance(0.5):
        bow, rt = d.mm(20, 50), d.mm(14, 22)
        a.add("back", sk.ext(sk.horizontal(0, 0, top - bh), sk.band(2 * bx + s, rt, bow, 0.0, yr + bow - rt / 2), sk.one(bh)))
    else:
        a.add("back", sk.ext(sk.frontal(0, yr, 0), sk.rounded_rect(2 * bx + s, bh, d.mm(10, 30), 0.0, top - bh / 2), sk.sym(d.mm(8, 14))))


def _pedestal_stool(d):
    """A bar stool on one column: radial feet or a base disc, and a foot ring carried by bars."""
    a = Assembly("chair")
    h, ts = d.mm(650, 800), d.mm(30, 60)
    zb = h - ts
    radius = d.mm(160, 200)
    a.add("seat", sk.ext(sk.horizontal(0, 0, zb), sk.circle(radius), sk.one(ts)))
    col_r = d.mm(22, 35)
    n = d.pick((3, 4, 5))
    yaws = [-90.0 + 360.0 / n * k for k in range(n)]
    if d.chance(0.5):
        base_r, base_t = d.mm(180, 230), d.mm(15, 30)
        a.add("foot", sk.ext(sk.horizontal(0, 0, 0), sk.circle(base_r), sk.one(base_t)),
              sk.ext(sk.horizontal(0, 0, base_t - 1), sk.circle(col_r + d.mm(15, 30)), sk.one(d.mm(20, 40)), "join"))
        ring = True
    else:
        reach, fh, fw = d.mm(200, 260), d.mm(25, 40), d.mm(15, 20)
        foot = sk.polygon([(0, 0), (reach, 0), (reach, fh * 0.5), (0, fh)])
        for yaw in yaws:
            a.add("foot", sk.ext(sk.radial(yaw, 0, 0, 0), foot, sk.sym(fw)))
        ring = d.chance(0.6)
    a.add("swivel_column", sk.post(0, 0, 0, zb + OV, sk.circle(col_r)))
    if ring:
        z_ring, r_ring, rw, rt = d.mm(220, 300), d.mm(160, 210), d.mm(16, 24), d.mm(12, 18)
        a.add("foot_ring", sk.ext(sk.horizontal(0, 0, z_ring), sk.circle(r_ring), sk.one(rt), holes=(sk.circle(r_ring - rw),)))
        bar = sk.rect(r_ring - rw / 2 - col_r + OV, rt, (col_r - OV + r_ring - rw / 2) / 2, rt / 2)
        for yaw in yaws:
            a.add("bar", sk.ext(sk.radial(yaw, 0, 0, z_ring), bar, sk.sym(7)))
    return a.program(rotational(n), "bar_stool")


# ----------------------------------------------------------------------------- benches


def bench(d):
    """A long seat (one board, possibly slotted, or several boards on rails) on posts or
    panel legs, with an optional slatted back and arms at one or both ends."""
    a = Assembly("chair")
    w, depth, h = d.mm(900, 1800), d.mm(300, 450), d.mm(420, 470)
    ts = d.mm(25, 50)
    zb = h - ts
    overhang = d.mm(30, 120)
    xl = w / 2 - overhang
    boards = d.pick((1, 1, 2, 3, 4, 5))
    if boards == 1:
        seat = [sk.box(-w / 2, w / 2, -depth / 2, depth / 2, zb, h, d.mm(0, 40))]
        if d.chance(0.35):  # routed slots through the seat
            k, sw = d.randint(2, 4), d.mm(12, 20)
            pitch = depth * 0.6 / k
            for i in range(k):
                seat.append(sk.ext(sk.horizontal(0, (i - (k - 1) / 2) * pitch, zb - 1), sk.slot(w * 0.6, sw), sk.one(ts + 2), "cut"))
        a.add("seat", *seat)
    else:
        gap = d.mm(6, 15)
        bw = (depth - (boards - 1) * gap) / boards
        for i in range(boards):
            y = -depth / 2 + bw / 2 + i * (bw + gap)
            a.add("seat", sk.box(-w / 2, w / 2, y - bw / 2, y + bw / 2, zb, h))
        rail_h = d.mm(40, 70)
        for side in (-1, 1):
            a.add("seat_frame", sk.box(side * xl - 20, side * xl + 20, -depth / 2 + 5, depth / 2 - 5, zb - rail_h, zb + OV))
    s = d.mm(35, 60)
    inset = d.mm(10, 40)
    yf, yb = -depth / 2 + inset + s / 2, depth / 2 - inset - s / 2
    if d.chance(0.5):
        _bench_posts(d, a, w, xl, yf, yb, zb, s)
    else:
        _bench_panels(d, a, xl, depth, inset, zb, s)
    if d.chance(0.45):
        return _bench_back(d, a, xl, yf, yb, zb, h, s)
    return a.program(MIRROR_X, "bench")


def _bench_posts(d, a, w, xl, yf, yb, zb, s):
    kind = d.pick(mb.LEG_KINDS)
    xs = (-xl + s / 2, 0.0, xl - s / 2) if w > 1400 and d.chance(0.5) else (-xl + s / 2, xl - s / 2)
    for x in xs:
        for y in (yf, yb):
            a.add("leg", *mb.leg(kind, x, y, 0.0, zb + OV, s))
    if d.chance(0.6):
        size, z = d.mm(18, 30), d.mm(100, 200)
        for x in xs:
            a.add("stretcher", mb.rail((x, yf, z), (x, yb, z), size, size))
        a.add("stretcher", mb.rail((xs[0], 0, z + size / 2), (xs[-1], 0, z + size / 2), size, size))


def _bench_panels(d, a, xl, depth, inset, zb, s):
    """Slab legs in side view (arched, tapered or with a cut opening) joined by a long stretcher."""
    pw, ph = depth - 2 * inset, zb + OV
    shape = d.pick(("arched", "trapezoid", "opening"))
    rise, flare = d.mm(40, min(zb * 0.5, pw * 0.4)), d.mm(20, 80)
    for side in (-1, 1):
        plane = sk.lateral(side * (xl - s / 2), 0, 0)
        if shape == "arched":
            a.add("leg", sk.ext(plane, sk.arched(pw, ph, 0.0, 0.0, 0.0, bottom_rise=rise), sk.sym(s / 2)))
        elif shape == "trapezoid":
            a.add("leg", sk.ext(plane, sk.trapezoid(pw + flare, pw, ph), sk.sym(s / 2)))
        else:
            a.add("leg", sk.ext(plane, sk.rect(pw, ph, 0.0, ph / 2), sk.sym(s / 2)),
                  sk.ext(plane, sk.arched(pw - 80, ph * 0.6, 40.0, 0.0, 60.0), sk.sym(s), "cut"))
    z, hh, tt = d.mm(120, 220), d.mm(60, 120), d.mm(20, 30)
    y = pw / 2 - 20 if shape == "opening" else 0.0  # behind the opening, through the panel's frame
    a.add("stretcher", mb.rail((-xl + s / 2, y, z), (xl - s / 2, y, z), hh, min(tt, 24.0)))


def _bench_back(d, a, xl, yf, yb, zb, h, s):
    """Back posts at the ends, two or three back slats or one board, and arms on one or both ends."""
    tilt = d.mm(4, 15)
    lean = math.tan(math.radians(tilt))
    top = h + d.mm(300, 450)
    xp = xl - s / 2
    ps = s * 0.8
    for side in (-1, 1):
        a.add("back_frame", sk.beam((side * xp, yb - lean * OV, zb - OV), (side * xp, yb + lean * (top - zb), top), sk.rect(ps, ps)))
    plane = sk.frontal(0, yb, zb, tilt)
    length = (top - zb) / math.cos(math.radians(tilt))
    seat_v = (h - zb) / math.cos(math.radians(tilt))
    if d.chance(0.6):
        n, sh, th = d.randint(2, 3), d.mm(50, 90), d.mm(9, 13)
        gap = (length - seat_v - 60) / n
        for i in range(n):
            a.add("back_slat", sk.ext(plane, sk.rect(2 * xp, sh, 0.0, length - sh / 2 - i * gap), sk.sym(th)))
    else:
        bh = d.mm(150, 260)
        board = sk.arched(2 * xp + ps, bh - 30, d.mm(15, 30), 0.0, length - bh) if d.chance(0.5) else sk.rect(2 * xp + ps, bh, 0.0, length - bh / 2)
        a.add("back", sk.ext(plane, board, sk.sym(d.mm(9, 14))))
    if not d.chance(0.5):
        return a.program(MIRROR_X, "bench")
    one_arm = d.chance(0.35)
    z_arm = h + d.mm(180, 240)
    aw, at = d.mm(50, 80), d.mm(25, 35)
    radius = d.mm(5, aw * 0.45)
    for side in ((1,) if one_arm else (-1, 1)):
        x = side * xp
        a.add("arm_support", sk.post(x, yf, zb, z_arm + OV, sk.rect(ps, ps)))
        y0, y1 = yf - ps / 2 - 20, yb + lean * (z_arm - zb) + ps / 2
        a.add("arm", sk.box(x - aw / 2, x + aw / 2, y0, y1, z_arm, z_arm + at, radius))
    return a.program(NO_SYMMETRY if one_arm else MIRROR_X, "bench")


STYLES = {
    "dining": dining,
    "armchair": armchair,
    "club": club,
    "office": office,
    "stool": stool,
    "bar_stool": bar_stool,
    "bench": bench,
}
# Style weights of `img2cad data generate --mix`, in STYLES order. "default" must never change: it
# is what every seed generated so far was drawn with (the benchmark's data among them).
MIXES = {
    "default": {"dining": 5, "armchair": 3, "club": 2, "office": 4, "stool": 2, "bar_stool": 2, "bench": 3},
    # what homes and offices have most: plain dining chairs, framed and upholstered armchairs, office chairs
    "home": {"dining": 8, "armchair": 4, "club": 4, "office": 4, "stool": 1, "bar_stool": 1, "bench": 1},
}
