"""A program's silhouettes from a fixed ring of viewpoints, box-normalised and bit-packed,
so a photo's object mask can be compared with every program of a library at once.

Retrieval by image embedding alone misses shapes that look alike in texture but not in
outline (a coffee table and a bench); the mask already pins the outline down. Each
silhouette is drawn by fit.raster at RENDER_SIDE px from one of VIEWS (the whole circle of
azimuths at three heights, the fit's starting field of view), cropped to its box and scaled
into a SIDE x SIDE square keeping its aspect (`normalised`): the photo's crop and zoom are
unknown, so only the outline's shape is compared, as in the fit's 2-D box fit. 48 px and 20°
steps: coarser banks picked measurably worse programs (docs/benchmarks.md).
"""

import cv2
import numpy as np

from ..server import camera as photo_camera
from . import raster, viewpoint

SIDE = 48
RENDER_SIDE = 128
VIEWS = tuple(viewpoint.start(a, e) for a in range(-180, 180, 20) for e in (8.0, 22.0, 38.0))
BYTES = SIDE * SIDE // 8
CHUNK = 512  # programs compared at once


def normalised(mask, side=SIDE):
    """A (side, side) bool image of `mask`'s box scaled in, aspect kept, centred (empty stays empty)."""
    out = np.zeros((side, side), bool)
    ys, xs = np.nonzero(mask)
    if not len(ys):
        return out
    crop = np.asarray(mask, np.float32)[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
    h, w = crop.shape
    scale = side / max(h, w)
    nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
    y0, x0 = (side - nh) // 2, (side - nw) // 2
    out[y0:y0 + nh, x0:x0 + nw] = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_AREA) >= 0.5
    return out


def silhouettes(prog):
    """(len(VIEWS), BYTES) uint8: the program's normalised silhouettes, bit-packed."""
    scene = raster.Scene.of(prog)
    centre, radius = photo_camera.sphere(scene.vertices)
    drawn = [normalised(raster.rasterize(scene, viewpoint.look(centre, radius, v, RENDER_SIDE), RENDER_SIDE))
             for v in VIEWS]
    return np.packbits(np.stack(drawn).reshape(len(VIEWS), -1), axis=1)


def counts(bank):
    """(N, V) set pixels of each packed silhouette: a library computes them once, not per photo."""
    return np.bitwise_count(_words(bank)).sum(axis=2, dtype=np.int32)


def ious(bank, mask, bank_counts=None):
    """(N, V) IoU of each packed silhouette in `bank` (N, V, BYTES) with the normalised `mask`.

    Compared 64 bits at a time and CHUNK programs at a time, so a library of thousands costs
    tens of milliseconds and no bank-sized temporary."""
    query = _words(np.packbits(normalised(mask).ravel()))
    if bank_counts is None:
        bank_counts = counts(bank)
    words = _words(bank)
    inter = np.zeros(words.shape[:2], np.int32)
    for i in range(0, len(words), CHUNK):
        inter[i:i + CHUNK] = np.bitwise_count(words[i:i + CHUNK] & query).sum(axis=2)
    union = bank_counts + int(np.bitwise_count(query).sum()) - inter
    return inter / np.maximum(union, 1)


def _words(packed):
    """The packed bytes as 64-bit words (BYTES is a multiple of 8)."""
    return np.ascontiguousarray(packed).view(np.uint64)
