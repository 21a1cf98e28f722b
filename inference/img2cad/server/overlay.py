"""The input photo beside the predicted model drawn over it, so the user can judge the fit.

The model is rendered from the frontal three-quarter camera the models were trained on
(img2cad.render); that picture is scaled and shifted so the model's silhouette box matches
the photo's object mask box, then blended over the photo with the mask outline on top.
"""

import cv2
import numpy as np

WHITE_LEVEL = 245  # rendered pixels brighter than this on every channel are background
OPACITY = 0.6
OUTLINE_RGB = (255, 40, 40)


def silhouette(drawn):
    return np.any(drawn < WHITE_LEVEL, axis=2)


def box(mask):
    """(x0, y0, x1, y1) of the True pixels, or None."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def fit(drawn_box, photo_box):
    """2x3 affine map (uniform scale + shift) putting `drawn_box` onto `photo_box`."""
    scale = min((photo_box[2] - photo_box[0]) / max(drawn_box[2] - drawn_box[0], 1.0),
                (photo_box[3] - photo_box[1]) / max(drawn_box[3] - drawn_box[1], 1.0))
    cx, cy = (drawn_box[0] + drawn_box[2]) / 2, (drawn_box[1] + drawn_box[3]) / 2
    px, py = (photo_box[0] + photo_box[2]) / 2, (photo_box[1] + photo_box[3]) / 2
    return np.array([[scale, 0.0, px - scale * cx], [0.0, scale, py - scale * cy]])


def blend(photo, mask, drawn):
    """(H, 2W, 3) uint8: `photo`, and beside it `drawn` (same size, model on white) fitted onto
    `mask` and blended over the photo. With an empty mask or drawing the model keeps its place."""
    height, width = photo.shape[:2]
    model = silhouette(drawn)
    model_box, photo_box = box(model), box(mask)
    if model_box is not None and photo_box is not None:
        matrix = fit(model_box, photo_box)
        drawn = cv2.warpAffine(drawn, matrix, (width, height), flags=cv2.INTER_LINEAR, borderValue=(255, 255, 255))
        model = cv2.warpAffine(model.astype(np.uint8), matrix, (width, height), flags=cv2.INTER_NEAREST) > 0
    out = photo.astype(np.float32).copy()
    out[model] = (1 - OPACITY) * out[model] + OPACITY * drawn[model].astype(np.float32)
    out = out.round().astype(np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, OUTLINE_RGB, max(1, round(min(height, width) / 300)))
    return np.hstack([photo, out])
