"""Photo arrays as every model takes them: the one input check, and the square padding that
keeps an object's proportions when a model or the frozen encoder needs a square image."""

import numpy as np


def as_image(array):
    """The image input check shared by every model and backend."""
    image = np.asarray(array)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError("an image must be an H x W x 3 uint8 RGB array, got %s %s"
                         % (image.dtype, "x".join(map(str, image.shape))))
    return image


def pad_square(image):
    """An H x W x 3 uint8 RGB image padded to a square with its border colour (the object keeps
    its proportions); a square image is returned as it is."""
    import cv2

    image = as_image(image)
    h, w = image.shape[:2]
    if h == w:
        return image
    side = max(h, w)
    top, left = (side - h) // 2, (side - w) // 2
    border = np.median(np.concatenate([image[0], image[-1], image[:, 0], image[:, -1]]), axis=0)
    return cv2.copyMakeBorder(image, top, side - h - top, left, side - w - left, cv2.BORDER_CONSTANT,
                              value=[int(c) for c in border])
