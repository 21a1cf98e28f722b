"""From a photo to the square picture the models see: find the object (the learned mask head
refined by opencv GrabCut, GrabCut seeded from the image border where the head's weights are
missing, or the alpha channel of a cut-out), crop a square around it with a margin, and resize
keeping the aspect ratio. The mask is kept for the overlay.
"""

import sys
import threading
from dataclasses import dataclass

import cv2
import numpy as np

WORK_SIDE = 200  # px: the mask is found on a copy this size, then scaled back up
BORDER = 0.04  # fraction of the side taken as certain background
PLAIN_SPREAD = 18.0  # RGB distance: a border this uniform is a plain backdrop
GRABCUT_ITERATIONS = 4
KEEP_COMPONENT = 0.1  # keep mask pieces at least this fraction of the largest one
# Fraction of the object's larger side added on each side: the object then spans 74 % of the
# crop, the median in the generator's renders the models were trained on (5-95 %: 58-93 %).
MARGIN = 0.175
MODEL_SIDE = 512


@dataclass(frozen=True)
class Prepared:
    image: np.ndarray  # (side, side, 3) uint8: what the models get
    mask: np.ndarray  # (side, side) bool: the object in `image`
    box: tuple  # (x0, y0, x1, y1) of the square crop in the original photo (may reach outside it)
    found: bool  # False when no object stood out and the whole photo was used


def prepare(rgb, alpha=None, side=MODEL_SIDE):
    mask = alpha if alpha is not None and alpha.any() else object_mask(rgb)
    found = bool(mask.any() and mask.mean() < 0.97)
    if not found:
        mask = np.ones(rgb.shape[:2], bool)
    box = square_box(mask)
    return Prepared(crop(rgb, box, side, cv2.INTER_AREA), crop(mask.astype(np.uint8) * 255, box, side,
                                                                  cv2.INTER_LINEAR) >= 128, box, found)


def object_mask(rgb):
    """(H, W) bool: the foreground object of a photo on a plain or cluttered background."""
    height, width = rgb.shape[:2]
    scale = WORK_SIDE / max(height, width)
    small = cv2.resize(rgb, (max(8, round(width * scale)), max(8, round(height * scale))), interpolation=cv2.INTER_AREA)
    head = mask_head()
    probability = None if head is None else head.predict(small)
    seeds = _head_seeds(probability) if probability is not None and _head_is_sure(probability) else _seeds(small)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut's k-means draws from OpenCV's per-thread generator: the same photo, the same mask
    try:
        cv2.grabCut(cv2.cvtColor(small, cv2.COLOR_RGB2BGR), seeds, None, bgd, fgd, GRABCUT_ITERATIONS,
                    cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # no probable foreground left to model: nothing stands out
        return np.zeros((height, width), bool)
    fg = ((seeds == cv2.GC_FGD) | (seeds == cv2.GC_PR_FGD)).astype(np.uint8)
    fg = _largest_pieces(cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)))
    return cv2.resize(fg.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR) >= 0.5


# ---- the learned mask head (img2cad.features.mask_head); GrabCut from the border without it ----
HEAD_SURE, HEAD_LIKELY, HEAD_UNLIKELY = 0.9, 0.5, 0.1  # object probabilities that seed GrabCut
# Share of pixels the head may leave between HEAD_UNLIKELY and HEAD_SURE: about 2-8 % on renders
# and photos (its object edges), over half on a photo unlike its training data (random noise).
HEAD_UNSURE_SHARE = 0.25
_heads, _heads_lock = {}, threading.Lock()


def mask_head():
    """The shipped mask head, loaded once per weights stem (None, with one warning on stderr,
    when its weights are missing or unloadable: object_mask then seeds GrabCut from the border)."""
    from ..features import mask_head as heads

    stem = heads.DEFAULT_STEM
    with _heads_lock:
        if stem not in _heads:
            try:
                _heads[stem] = heads.load(stem)
            except (heads.WeightsError, OSError) as e:
                print("warning: no mask head, object masks from GrabCut alone (%s)" % e, file=sys.stderr)
                _heads[stem] = None
        return _heads[stem]


def _head_is_sure(probability):
    """False on a photo the head cannot read: GrabCut from the border then does better."""
    return ((probability > HEAD_UNLIKELY) & (probability < HEAD_SURE)).mean() < HEAD_UNSURE_SHARE


def _head_seeds(probability):
    """GrabCut's starting labels from the head's probabilities: GrabCut then only moves the
    uncertain edges onto colour boundaries."""
    seeds = np.full(probability.shape, cv2.GC_PR_BGD, np.uint8)
    seeds[probability > HEAD_LIKELY] = cv2.GC_PR_FGD
    seeds[probability > HEAD_SURE] = cv2.GC_FGD
    seeds[probability < HEAD_UNLIKELY] = cv2.GC_BGD
    return seeds
# ---- end of the mask head ----


def _seeds(small):
    """GrabCut's starting labels: the border band is background; on a plain or graded backdrop
    (a colour varying linearly across the photo, fitted to the border) the pixels of the
    backdrop's colour are probably background too, everything else probably object."""
    h, w = small.shape[:2]
    band = max(1, round(BORDER * max(h, w)))
    seeds = np.full((h, w), cv2.GC_PR_FGD, np.uint8)
    border = np.ones((h, w), bool)
    border[band:h - band, band:w - band] = False
    seeds[border] = cv2.GC_BGD
    ys, xs = np.mgrid[0:h, 0:w]
    basis = np.stack([np.ones(h * w), xs.ravel() / w, ys.ravel() / h], axis=1)
    pixels = small.reshape(-1, 3).astype(np.float64)
    edge = border.ravel()
    plane, *_ = np.linalg.lstsq(basis[edge], pixels[edge], rcond=None)
    distance = np.linalg.norm(pixels - basis @ plane, axis=1)
    spread = np.median(distance[edge])
    if spread < PLAIN_SPREAD:
        like = (distance < 3 * max(spread, 4.0)).reshape(h, w)
        seeds[like & ~border] = cv2.GC_PR_BGD
    return seeds


def _largest_pieces(mask):
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if count <= 1:
        return mask.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= KEEP_COMPONENT * areas.max()) + 1
    return np.isin(labels, keep)


def square_box(mask):
    """A square around the mask's bounding box with MARGIN on every side."""
    ys, xs = np.nonzero(mask)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    side = max(1, int(round(max(x1 - x0, y1 - y0) * (1 + 2 * MARGIN))))
    left, top = int(round((x0 + x1 - side) / 2)), int(round((y0 + y1 - side) / 2))
    return (left, top, left + side, top + side)


def crop(image, box, side, interpolation):
    """The square `box` of `image` (edge pixels repeated where it leaves the image) at side x side.

    Only the part of the box inside the image is resized; the repeated edges are added after, at
    the output's size, so a thin strip of a photo (whose box reaches far outside it) costs no
    more memory than the output."""
    x0, y0, x1, y1 = box
    h, w = image.shape[:2]
    inside = image[max(0, y0):min(h, y1), max(0, x0):min(w, x1)]
    left, right = _span(max(0, x0) - x0, min(w, x1) - x0, x1 - x0, side)
    top, bottom = _span(max(0, y0) - y0, min(h, y1) - y0, y1 - y0, side)
    resized = cv2.resize(inside, (right - left, bottom - top), interpolation=interpolation)
    return cv2.copyMakeBorder(resized, top, side - bottom, left, side - right, cv2.BORDER_REPLICATE)


def _span(start, end, length, side):
    """(first, last) output pixel of the stretch [start, end) of a box `length` long drawn `side`
    pixels wide: at least one pixel, inside the output."""
    first = min(side - 1, int(round(start * side / length)))
    return first, max(first + 1, min(side, int(round(end * side / length))))
