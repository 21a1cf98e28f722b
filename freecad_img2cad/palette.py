"""One colour per part label, shared by FreeCAD bodies, pictures, GLB and STEP files,
so a leg has the same colour everywhere. Vocabulary labels get well-separated hues."""

import colorsys
import zlib

from . import program

_LABELS = tuple(dict.fromkeys(label for cat in program.CATEGORIES for label in program.VOCABULARY[cat]))


def label_colour(label):
    """(r, g, b) in [0, 1]; stable for any label, distinct within each category's vocabulary."""
    k = _LABELS.index(label) if label in _LABELS else zlib.crc32(label.encode("utf-8"))
    hue = (k * 0.618033988749895) % 1.0  # golden-ratio steps keep neighbouring indices apart
    saturation = 0.45 + 0.2 * (k % 2)
    value = 0.9 - 0.15 * (k % 3 == 2)
    return colorsys.hsv_to_rgb(hue, saturation, value)
