"""Real-world scale from one known dimension ("seat height 450 mm", "width 1.2 m").

A photo does not show size, so a predicted program has the typical size of its category;
one measurement the user knows scales it uniformly to the right size. A measure is the
overall height, width (x) or depth (y), or a part label's: "<label> height" is the top of
those parts above the floor (seat height), "<label> width/depth" their extent.
"""

import re
from dataclasses import dataclass

from freecad_img2cad import program

UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4, "inch": 25.4, "\"": 25.4}
AXES = {"width": 0, "depth": 1, "height": 2}
PATTERN = re.compile(r"^\s*(?:(?P<label>[a-z_][a-z_ ]*?)\s+)?(?P<axis>height|width|depth)\s*[:=]?\s*"
                     r"(?P<value>\d+(?:\.\d*)?|\.\d+)\s*(?P<unit>mm|cm|m|inch|in|\")?\s*$", re.IGNORECASE)


class DimensionError(ValueError):
    pass


@dataclass(frozen=True)
class KnownDimension:
    label: str  # "" for the whole object
    axis: str  # width, depth or height
    mm: float

    def __str__(self):
        return "%s%s %g mm" % (self.label + " " if self.label else "", self.axis, self.mm)


def parse(text):
    match = PATTERN.match(text or "")
    if not match:
        raise DimensionError("known dimension %r: expected e.g. \"seat height 450 mm\", \"width 1.2 m\" or "
                             "\"height 30 in\"" % text)
    mm = float(match["value"]) * UNITS[(match["unit"] or "mm").lower()]
    if mm <= 0:
        raise DimensionError("known dimension %r: must be more than 0" % text)
    label = (match["label"] or "").strip().lower().replace(" ", "_")
    return KnownDimension(label, match["axis"].lower(), mm)


def measure(prog, known):
    """The program's current value of the measure `known` names, in mm."""
    parts = [p for p in prog.parts if not known.label or p.label == known.label]
    if not parts:
        raise DimensionError("known dimension %r: this %s has no part labelled %r (it has %s)" % (
            str(known), prog.category, known.label, ", ".join(sorted({p.label for p in prog.parts}))))
    axis = AXES[known.axis]
    points = [c for p in parts for e in p.extrusions if e.operation != "cut" for c in program.extrusion_corners(e)]
    low, high = min(c[axis] for c in points), max(c[axis] for c in points)
    if known.label and known.axis == "height":
        return high - program.bounding_box(prog)[0][2]  # the top of the part above the floor
    return high - low


def apply(prog, known):
    """`prog` scaled so that its measure equals known.mm; (program, factor)."""
    current = measure(prog, known)
    if current <= 0:
        raise DimensionError("known dimension %r: the predicted model has zero %s" % (str(known), known.axis))
    factor = known.mm / current
    return program.scaled(prog, factor), factor
