"""Making sampled loops legal: counter-clockwise, simple, holes inside their outer loop.

A sampled profile is close to right but its corners carry noise, and a thin slat whose
corners move by a few millimetres crosses itself. Only loops that fail a check are touched:
a line/arc loop gets its corners in angular order around their centroid (the cyclic shift
closest to the sampled order, so each curve keeps its own corner), which makes any
star-shaped profile simple and counter-clockwise; arcs that still make it cross get
flatter sweeps; a hole that is not inside its outer loop is pulled towards the outer
loop's centre and shrunk. Curve types never change, so the structure is kept.
"""

import dataclasses
import math

import numpy as np

from freecad_img2cad import planar, program

SWEEP_TRIES = 4
HOLE_TRIES = 6
ARC_STEP_DEGREES = 1.0  # arcs sampled this finely: the default 5° misses crossings next to arcs, which OCCT rejects


def _ok(loop):
    poly = loop.polygon(ARC_STEP_DEGREES)
    return not planar.polygon_self_intersects(poly) and planar.signed_area(poly) > 0


def _reordered(loop):
    ends = np.array([c.end for c in loop.curves])
    centre = ends.mean(axis=0)
    order = np.argsort(np.arctan2(ends[:, 1] - centre[1], ends[:, 0] - centre[0]))
    n = len(order)
    shift = min(range(n), key=lambda s: float(np.sum((ends[np.roll(order, -s)] - ends) ** 2)))
    new_ends = ends[np.roll(order, -shift)]
    curves = tuple(dataclasses.replace(c, end=(float(e[0]), float(e[1]))) for c, e in zip(loop.curves, new_ends))
    return program.Loop(curves[-1].end, curves)


def _flattened(loop, factor):
    curves = tuple(dataclasses.replace(c, sweep=math.copysign(max(abs(c.sweep) * factor, 1.0), c.sweep))
                   if isinstance(c, program.Arc) else c for c in loop.curves)
    return program.Loop(loop.start, curves)


def repair_loop(loop):
    """(loop, changed): the loop itself when legal, else the first legal repair (or the last try)."""
    if loop.is_circle or _ok(loop):
        return loop, False
    fixed = _reordered(loop) if len(loop.curves) >= 3 else loop
    for _ in range(SWEEP_TRIES):
        if _ok(fixed):
            break
        fixed = _flattened(fixed, 0.5)
    return fixed, True


def _inside(hole, outer_poly):
    poly = hole.polygon()
    return not planar.polygons_cross(outer_poly, poly) and all(planar.point_in_polygon(p, outer_poly) for p in poly)


def _pulled(hole, centre, factor):
    """The hole moved towards `centre` and scaled about its own centre by `factor`."""
    own = np.mean(hole.polygon(), axis=0)
    target = centre + (own - centre) * factor

    def move(p):
        q = target + (np.asarray(p) - own) * factor
        return (float(q[0]), float(q[1]))

    if hole.is_circle:
        c = hole.curves[0]
        return program.Loop(None, (program.Circle(move(c.center), c.radius * factor),))
    curves = tuple(dataclasses.replace(c, end=move(c.end)) for c in hole.curves)
    return program.Loop(curves[-1].end, curves)


def repair_profile(profile):
    outer, changed = repair_loop(profile.outer)
    outer_poly = outer.polygon()
    centre = np.mean(outer_poly, axis=0)
    holes = []
    for hole in profile.holes:
        hole, c = repair_loop(hole)
        changed |= c
        for _ in range(HOLE_TRIES):
            if _inside(hole, outer_poly):
                break
            hole, changed = _pulled(hole, centre, 0.7), True
        holes.append(hole)
    return program.Profile(outer, tuple(holes)), changed


def repair(prog):
    """(program, number of repaired profiles). The result still has to pass program.validate."""
    count = 0
    parts = []
    for part in prog.parts:
        exts = []
        for e in part.extrusions:
            profile, changed = repair_profile(e.profile)
            count += changed
            exts.append(dataclasses.replace(e, profile=profile))
        parts.append(dataclasses.replace(part, extrusions=tuple(exts)))
    return dataclasses.replace(prog, parts=tuple(parts)), count
