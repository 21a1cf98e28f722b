"""Guarded decoding and pre-processing of photos: bombs, truncated, non-image and huge files
are refused with a reason; EXIF orientation and transparency are honoured; the object is
found and cropped on plain and cluttered backgrounds."""

import io
import os
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from img2cad.server import images, preprocess

from conftest import EXAMPLES

PHOTOS = os.path.join(EXAMPLES, "images")


def encoded(array, fmt="PNG", **options):
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format=fmt, **options)
    return buffer.getvalue()


def scene(height=240, width=320, background=(230, 230, 225)):
    image = np.empty((height, width, 3), np.uint8)
    image[:] = background
    image[60:200, 120:200] = (140, 80, 40)  # a dark wooden cabinet
    return image


def png_header(width, height):
    """A PNG whose header claims width x height RGB pixels, followed by a tiny compressed stream
    (what a decompression bomb looks like before it is expanded)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    rows = zlib.compress(b"\0" * 1024, 9)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", rows) + chunk(b"IEND", b""))


def test_decompression_bombs_and_huge_photos_are_refused_before_decoding():
    with pytest.raises(images.ImageError, match="bomb.png: refused: its header claims more pixels"):
        images.load(png_header(30000, 30000), "bomb.png")
    with pytest.raises(images.ImageError, match="huge.png: 8000 x 6000 pixels is more than the limit"):
        images.load(png_header(8000, 6000), "huge.png")
    with pytest.raises(images.ImageError, match="strip.png: 20000 x 100 pixels .* per side"):
        images.load(png_header(20000, 100), "strip.png")


def test_truncated_non_image_and_oversized_files_are_refused(tmp_path):
    with pytest.raises(images.ImageError, match="broken.jpg: the image data is damaged or truncated"):
        images.load(os.path.join(PHOTOS, "broken.jpg"))
    with pytest.raises(images.ImageError, match="notes.png: not an image file"):
        images.load(b"%PDF-1.4 this is not a picture", "notes.png")
    with pytest.raises(images.ImageError, match="huge.jpg: .* bytes is more than the limit"):
        images.load(b"\xff\xd8" + b"\0" * (images.MAX_FILE_BYTES + 1), "huge.jpg")
    with pytest.raises(images.ImageError, match="missing.jpg: cannot read"):
        images.load(str(tmp_path / "missing.jpg"))
    with pytest.raises(images.ImageError, match="GIF images are not accepted"):
        images.load(encoded(scene(), "GIF"), "anim.gif")
    with pytest.raises(images.ImageError, match="too small"):
        images.load(encoded(scene(8, 8)), "icon.png")


def test_exif_orientation_turns_the_photo_upright():
    upright = scene(240, 320)
    stored = np.ascontiguousarray(np.rot90(upright, 1))  # the camera stored it turned left...
    exif = Image.Exif()
    exif[0x0112] = 6  # ...and says "rotate 90 degrees clockwise to view"
    rgb, alpha = images.load(encoded(stored, "JPEG", quality=95, exif=exif.tobytes()), "phone.jpg")
    assert rgb.shape == (240, 320, 3) and alpha is None
    assert np.abs(rgb.astype(int) - upright).mean() < 3


def test_transparency_becomes_the_mask_on_white():
    rgba = np.zeros((100, 100, 4), np.uint8)
    rgba[20:80, 30:70] = (10, 20, 200, 255)
    rgb, alpha = images.load(encoded(rgba), "cutout.png")
    assert alpha.sum() == 60 * 40 and (rgb[0, 0] == 255).all() and tuple(rgb[50, 50]) == (10, 20, 200)
    prepared = preprocess.prepare(rgb, alpha, side=128)
    assert prepared.found and prepared.image.shape == (128, 128, 3)


def box_of(mask):
    ys, xs = np.nonzero(mask)
    return xs.min(), ys.min(), xs.max() + 1, ys.max() + 1


def test_plain_background_object_is_found_and_cropped_square():
    prepared = preprocess.prepare(scene(), side=200)
    x0, y0, x1, y1 = prepared.box
    assert x1 - x0 == y1 - y0  # square
    assert x0 <= 120 and y0 <= 60 and x1 >= 200 and y1 >= 200  # the whole cabinet is inside
    assert (y1 - y0) == pytest.approx(140 / 0.74, abs=3)  # it spans 74 % of the crop, as in training renders
    mx0, my0, mx1, my1 = box_of(prepared.mask)
    assert abs((mx1 - mx0) / (my1 - my0) - 80 / 140) < 0.08  # the aspect ratio is kept


@pytest.mark.parametrize("name", ["chair", "table", "cabinet"])
def test_rendered_photos_mask_matches_the_generator_mask(name):
    rgb, _ = images.load(os.path.join(PHOTOS, name + ".jpg"))
    truth = np.asarray(Image.open(os.path.join(PHOTOS, "masks", name + ".png"))) > 127
    mask = preprocess.object_mask(rgb)
    assert (mask & truth).sum() / (mask | truth).sum() > 0.8
    prepared = preprocess.prepare(rgb)
    x0, y0, x1, y1 = prepared.box
    tx0, ty0, tx1, ty1 = box_of(truth)
    assert x0 <= tx0 + 4 and y0 <= ty0 + 4 and x1 >= tx1 - 4 and y1 >= ty1 - 4  # nothing of it cut off


def test_cluttered_background_keeps_the_object():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)  # noisy clutter everywhere
    image = (image // 2 + 60).astype(np.uint8)
    image[50:210, 110:220] = (200, 30, 30)  # a red chair-sized block
    mask = preprocess.object_mask(image)
    truth = np.zeros(mask.shape, bool)
    truth[50:210, 110:220] = True
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.8
