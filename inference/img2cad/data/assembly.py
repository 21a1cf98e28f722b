"""Collects generated parts into a Program and holds the random choices the generators make.

Instance indices count per label in the order parts are added, so `leg_0 … leg_3`
come out numbered the way the generator placed them.
"""

import dataclasses
import random

from freecad_img2cad import program
from freecad_img2cad.program import Part, Program, Symmetry

NO_SYMMETRY = Symmetry()
MIRROR_X = Symmetry("reflection", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))  # left/right mirror about x = 0


def rotational(order):
    """Rotational symmetry of the given order about the vertical axis through the origin."""
    return Symmetry("rotational", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), int(order))


class Dice(random.Random):
    """A seeded random source with the few draws furniture proportions need."""

    def mm(self, lo, hi, step=1.0):
        """A length in [lo, hi] rounded to `step` millimetres, as a carpenter would."""
        return round(self.uniform(lo, hi) / step) * step

    def chance(self, p):
        return self.random() < p

    def pick(self, options, weights=None):
        return self.choices(list(options), weights)[0]


class Assembly:
    """Parts of one object in the order they are added."""

    def __init__(self, category):
        self.category = category
        self.parts = []
        self.counts = {}

    def add(self, label, *extrusions):
        """A part from its extrusions (the first is 'new', the others 'join' or 'cut')."""
        instance = self.counts.get(label, 0)
        self.counts[label] = instance + 1
        self.parts.append(Part(label, instance, tuple(extrusions)))

    def program(self, symmetry, style):
        """The Program in the object frame: footprint centred on the origin, standing on z = 0."""
        prog = Program(self.category, tuple(self.parts), symmetry, {"note": "procedural %s: %s" % (self.category, style)})
        lo, hi = program.bounding_box(prog)
        shift = (-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2])
        if max(abs(v) for v in shift) < 1e-6:
            return prog
        return _translated(prog, shift)


def _translated(prog, shift):
    """The program moved by `shift`: only plane origins move (cheaper than program.transformed)."""
    def moved(point):
        return tuple(point[i] + shift[i] for i in range(3))

    parts = tuple(Part(p.label, p.instance, tuple(
        dataclasses.replace(e, plane=dataclasses.replace(e.plane, origin=moved(e.plane.origin))) for e in p.extrusions))
        for p in prog.parts)
    symmetry = dataclasses.replace(prog.symmetry, origin=moved(prog.symmetry.origin))
    return Program(prog.category, parts, symmetry, prog.metadata)
