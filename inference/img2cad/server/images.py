"""Guarded image decoding: whatever arrives (a path or bytes) is either a sane RGB picture
or an ImageError naming the source and the reason.

A path is read as freecad_img2cad.files allows (a regular file of at most MAX_FILE_BYTES,
opened non-blocking, read within a deadline); every refusal gives a client the same message,
so the server's answers do not reveal whether some path exists, what it is or how large.
Checked before any pixel is decoded: the byte size, the format (only common photo formats)
and the pixel count from the header, so a decompression bomb is refused without being
expanded. A truncated file fails instead of coming back half grey. EXIF orientation is
applied, so a phone photo taken upright arrives upright. Transparency is kept as a mask.
"""

import io

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from freecad_img2cad import files

MAX_FILE_BYTES = 40 * 1024 * 1024
MAX_PIXELS = 40_000_000  # a 40-megapixel photo
MAX_SIDE = 16384
MIN_SIDE = 16
FORMATS = ("JPEG", "PNG", "WEBP", "BMP", "TIFF", "MPO")
REFUSED = ("%%s: cannot read: the server reads only regular files of at most %d MiB that it may open"
           % (MAX_FILE_BYTES // (1024 * 1024)))


class ImageError(ValueError):
    pass


def load(source, name=None):
    """(rgb (H, W, 3) uint8, alpha (H, W) bool mask or None) from a path or bytes."""
    name = name or (source if isinstance(source, str) else "image")
    data = _read(source, name)
    try:
        with Image.open(io.BytesIO(data)) as image:
            if image.format not in FORMATS:
                raise ImageError("%s: %s images are not accepted (use %s)" % (name, image.format, ", ".join(FORMATS[:5])))
            width, height = image.size
            if width * height > MAX_PIXELS or max(width, height) > MAX_SIDE:
                raise ImageError("%s: %d x %d pixels is more than the limit of %d pixels (%d per side); "
                                 "scale the photo down" % (name, width, height, MAX_PIXELS, MAX_SIDE))
            if min(width, height) < MIN_SIDE:
                raise ImageError("%s: %d x %d pixels is too small (at least %d per side)" % (name, width, height, MIN_SIDE))
            image.load()
            image = ImageOps.exif_transpose(image)
            return _rgb_and_alpha(image)
    except UnidentifiedImageError:
        raise ImageError("%s: not an image file (or a format that cannot be read)" % name) from None
    except Image.DecompressionBombError:
        raise ImageError("%s: refused: its header claims more pixels than the limit of %d (a decompression "
                         "bomb?)" % (name, MAX_PIXELS)) from None
    except (OSError, SyntaxError, ValueError) as e:
        if isinstance(e, ImageError):
            raise
        raise ImageError("%s: the image data is damaged or truncated (%s)" % (name, e)) from None


def _read(source, name):
    if isinstance(source, (bytes, bytearray)):
        if len(source) > MAX_FILE_BYTES:
            raise ImageError("%s: %d bytes is more than the limit of %d" % (name, len(source), MAX_FILE_BYTES))
        return bytes(source)
    try:
        return files.read_user_file(source, MAX_FILE_BYTES)
    except files.UnreadableFile:
        raise ImageError(REFUSED % name) from None


def _rgb_and_alpha(image):
    alpha = None
    if image.mode in ("RGBA", "LA", "PA") or (image.mode == "P" and "transparency" in image.info):
        rgba = np.asarray(image.convert("RGBA"))
        opacity = rgba[..., 3].astype(np.float32) / 255.0
        if opacity.min() < 0.5:  # a cut-out photo: the alpha channel is the object mask
            alpha = opacity >= 0.5
        rgb = rgba[..., :3].astype(np.float32) * opacity[..., None] + 255.0 * (1.0 - opacity[..., None])
        return rgb.round().astype(np.uint8), alpha
    return np.asarray(image.convert("RGB")).copy(), alpha
