"""Fuzzing the photo path of the server: whatever bytes arrive (random, a real photo cut short
or with its header bytes changed, a header claiming odd sizes, a thin strip), images.load
either returns a picture the pre-processing turns into the model's square, or raises the
documented ImageError; never another exception, and never a buffer far larger than the input
deserves.

Bounded in CI; a long run: HYPOTHESIS_PROFILE=long .venv/bin/python -m pytest -q tests/test_fuzz_images.py
"""

import io
import struct
import tracemalloc
import zlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image

from img2cad.server import images, preprocess

SIDE = 64  # the model's square, small: the pre-processing is what is fuzzed, not the resize
# Traced (numpy and Python) bytes at the peak: ample for these small inputs, far below the 2.4 GiB
# that padding a 16 x 16384 strip took. PIL's own pixel buffers are not traced; MAX_PIXELS bounds them.
MEMORY_LIMIT = 64 * 2 ** 20
MODES = {"PNG": ("RGB", "RGBA", "L", "LA", "P", "1"), "JPEG": ("RGB", "L"), "BMP": ("RGB", "L", "P", "1"),  # what each
         "WEBP": ("RGB", "RGBA"), "TIFF": ("RGB", "RGBA", "L", "LA", "P", "1"), "GIF": ("L", "P")}  # format can store


@pytest.fixture(scope="module", autouse=True)
def traced():
    preprocess.mask_head()  # loaded once, before anything is measured
    tracemalloc.start()
    yield
    tracemalloc.stop()


def survives(data):
    """The property: a picture that pre-processes, or ImageError; within the memory limit."""
    tracemalloc.reset_peak()
    try:
        rgb, alpha = images.load(data, "fuzz")
    except images.ImageError as e:
        assert str(e).startswith("fuzz: ")
        return
    finally:
        assert tracemalloc.get_traced_memory()[1] < MEMORY_LIMIT
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3
    assert alpha is None or alpha.shape == rgb.shape[:2]
    prepared = preprocess.prepare(rgb, alpha, side=SIDE)
    assert prepared.image.shape == (SIDE, SIDE, 3) and prepared.mask.shape == (SIDE, SIDE)
    assert tracemalloc.get_traced_memory()[1] < MEMORY_LIMIT


@st.composite
def pictures(draw, max_side=96):
    """A real encoded picture: any format, mode and size, including strips one pixel wide."""
    width = draw(st.integers(1, max_side))
    height = draw(st.integers(1, max_side))
    fmt = draw(st.sampled_from(sorted(MODES)))
    mode = draw(st.sampled_from(MODES[fmt]))
    seed = draw(st.integers(0, 2 ** 16))
    pixels = np.random.default_rng(seed).integers(0, 256, (height, width, 4), dtype=np.uint8)
    pixels[height // 4:3 * height // 4 + 1, width // 4:3 * width // 4 + 1, :3] //= 4  # a dark object
    image = Image.fromarray(pixels, "RGBA").convert(mode)
    buffer = io.BytesIO()
    image.save(buffer, format=fmt)
    return buffer.getvalue()


def png_chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


@st.composite
def png_headers(draw):
    """A PNG whose header claims any size, bit depth, colour type and interlace, over a small
    (maybe too small) compressed stream."""
    header = struct.pack(">IIBBBBB", draw(st.integers(0, 2 ** 31 - 1)), draw(st.integers(0, 2 ** 31 - 1)),
                         draw(st.sampled_from((1, 2, 4, 8, 16, 3))), draw(st.sampled_from((0, 2, 3, 4, 6, 5))),
                         0, 0, draw(st.integers(0, 1)))
    stream = zlib.compress(draw(st.binary(max_size=256)) + b"\0" * draw(st.integers(0, 4096)))
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", header) + png_chunk(b"IDAT", stream) + png_chunk(b"IEND", b"")


@given(st.binary(max_size=2048))
def test_random_bytes(data):
    survives(data)


@given(st.sampled_from((b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff\xe0", b"BM", b"RIFF\0\0\0\0WEBPVP8 ", b"II*\0", b"MM\0*")),
       st.binary(max_size=512))
def test_a_known_signature_followed_by_garbage(signature, rest):
    survives(signature + rest)


@given(pictures(), st.data())
def test_pictures_cut_short(data, draw):
    survives(data[:draw.draw(st.integers(0, len(data)))])


@given(pictures(), st.lists(st.tuples(st.integers(0, 63), st.integers(0, 255)), min_size=1, max_size=6))
def test_pictures_with_header_bytes_changed(data, changes):
    damaged = bytearray(data)
    for position, value in changes:
        damaged[position % len(damaged)] = value
    survives(bytes(damaged))


@given(pictures())
def test_whole_pictures_of_any_size_and_mode(data):
    survives(data)


@given(png_headers())
def test_png_headers_claiming_any_size(data):
    survives(data)


@pytest.mark.parametrize("height, width", [(images.MIN_SIDE, images.MAX_SIDE), (images.MAX_SIDE, images.MIN_SIDE),
                                           (images.MIN_SIDE, 4096), (3000, images.MIN_SIDE),
                                           (images.MIN_SIDE, images.MIN_SIDE)])
def test_thin_strips_at_the_limits(height, width):
    buffer = io.BytesIO()
    Image.fromarray(np.full((height, width, 3), 200, np.uint8)).save(buffer, format="PNG")
    survives(buffer.getvalue())
