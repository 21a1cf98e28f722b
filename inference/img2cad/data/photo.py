"""The 2-D half of a photo-like render: backgrounds, compositing with a soft contact shadow,
and the camera's faults (colour cast, sensor noise, blur, JPEG artefacts).

Everything draws from a numpy Generator, so a seed fixes the picture. The choices made
are returned as a plain dict and stored with the view, so a dataset can be filtered
by them (e.g. only plain backgrounds).
"""

import functools

import cv2
import numpy as np

BACKGROUNDS = ("plain", "gradient", "room", "clutter")
CLUTTERED = ("room", "clutter")  # the photo-like busy ones (`img2cad data generate --cluttered`)


def background(rng, size, kinds=BACKGROUNDS):
    """(H, W, 3) float32 image in [0, 1] and a description of it; its kind drawn from `kinds`."""
    kind = kinds[rng.integers(len(kinds))]
    if kind == "plain":
        image = np.empty((size, size, 3), np.float32)
        image[:] = _colour(rng)
    elif kind == "gradient":
        top, bottom = _colour(rng), _colour(rng)
        t = np.linspace(0.0, 1.0, size, dtype=np.float32)[:, None, None]
        image = np.broadcast_to(top + (bottom - top) * t, (size, size, 3)) * _vignette(size, rng.uniform(0.0, 0.5))
    elif kind == "room":
        image = _room(rng, size)
    else:
        image = _clutter(rng, size)
    return np.clip(image, 0.0, 1.0).astype(np.float32), {"background": kind}


def _colour(rng, lo=0.05, hi=1.0):
    """A random colour, biased towards the greys and muted tones of interiors."""
    grey = rng.uniform(lo, hi)
    tint = rng.normal(0.0, 0.08, 3)
    return np.clip(grey + tint, 0.0, 1.0).astype(np.float32)


def _vignette(size, strength):
    return 1.0 - np.float32(strength) * _radius2(size)


@functools.lru_cache(maxsize=4)
def _radius2(size):
    """Twice the squared distance from the image centre, in image widths (0 … 1 at the corners)."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / (size - 1) - 0.5
    return ((x * x + y * y) * 2.0)[..., None]


def _room(rng, size):
    """A wall above a floor: a horizon line, a plank or tiled floor, framed shapes on the wall."""
    horizon = int(size * rng.uniform(0.35, 0.75))
    wall, floor = _colour(rng, 0.4, 0.95), _colour(rng, 0.15, 0.7)
    image = np.empty((size, size, 3), np.float32)
    image[:horizon] = wall
    rows = np.arange(size - horizon, dtype=np.float32)[:, None]
    image[horizon:] = floor * (0.85 + 0.15 * rows / max(1, size - horizon))[..., None]
    period = int(rng.integers(size // 16, size // 5))
    if rng.random() < 0.5:  # planks or tile joints
        xs = np.arange(size)
        image[horizon:, xs % period < 2] *= 0.8
    if rng.random() < 0.5:
        for y in range(horizon, size, max(4, period // 2)):
            image[y:y + 1] *= 0.85
    for _ in range(int(rng.integers(0, 4))):  # pictures, windows, doors on the wall
        w, h = (rng.uniform(0.08, 0.35, 2) * size).astype(int)
        x0, y0 = int(rng.integers(0, size - w)), int(rng.integers(0, max(1, horizon - h)))
        cv2.rectangle(image, (x0, y0), (x0 + w, y0 + h), tuple(float(c) for c in _colour(rng)), -1)
    image[horizon - 2:horizon + 2] *= 0.75  # skirting board shadow
    return soft_blur(image, rng.uniform(1.0, 4.0))


def _clutter(rng, size):
    """Out-of-focus shapes and colour blobs, like a busy room behind the subject."""
    image = np.empty((size, size, 3), np.float32)
    image[:] = _colour(rng, 0.2, 0.9)
    for _ in range(int(rng.integers(6, 20))):
        colour = tuple(float(c) for c in _colour(rng))
        centre = tuple(int(v) for v in rng.integers(0, size, 2))
        if rng.random() < 0.5:
            axes = tuple(int(v) for v in rng.integers(size // 20, size // 4, 2))
            cv2.ellipse(image, centre, axes, float(rng.uniform(0, 180)), 0, 360, colour, -1)
        else:
            corner = tuple(int(v) for v in np.array(centre) + rng.integers(size // 20, size // 3, 2))
            cv2.rectangle(image, centre, corner, colour, -1)
    noise = cv2.resize(rng.normal(0.0, 0.05, (size // 16, size // 16, 3)).astype(np.float32), (size, size), interpolation=cv2.INTER_CUBIC)
    return soft_blur(image + noise, rng.uniform(3.0, 9.0))


def soft_blur(image, sigma):
    """A wide Gaussian blur done at reduced resolution (the result is smooth anyway)."""
    size = image.shape[:2][::-1]
    factor = max(1, int(sigma // 2))
    if factor == 1:
        return cv2.GaussianBlur(image, (0, 0), sigma)
    small = cv2.resize(image, (size[0] // factor, size[1] // factor), interpolation=cv2.INTER_AREA)
    return cv2.resize(cv2.GaussianBlur(small, (0, 0), sigma / factor), size, interpolation=cv2.INTER_LINEAR)


def composite(rng, rgba, size, backgrounds=BACKGROUNDS):
    """The object render (uint8 RGBA, transparent background) over a random background of one of
    the kinds `backgrounds`, with a soft shadow where it meets the ground. Returns (float image,
    mask, description)."""
    alpha = rgba[..., 3].astype(np.float32) * np.float32(1 / 255)
    mask = rgba[..., 3] >= 128
    image, info = background(rng, size, backgrounds)
    if rng.random() < 0.7:
        strength = rng.uniform(0.2, 0.5)
        shadow = soft_blur(alpha, size / rng.uniform(25.0, 60.0))
        shift = int(size * rng.uniform(0.0, 0.03))
        shadow = np.roll(shadow, shift, axis=0)
        image = image * (1.0 - np.float32(strength) * shadow[..., None])
        info["shadow"] = round(float(strength), 3)
    colour = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB).astype(np.float32) * np.float32(1 / 255)
    return cv2.blendLinear(colour, image, alpha, 1.0 - alpha), mask, info


def degrade(rng, image):
    """Colour cast, exposure, blur, sensor noise and JPEG artefacts; returns (uint8 image, description)."""
    info = {}
    gain = rng.uniform(0.9, 1.1, 3) * rng.uniform(0.8, 1.2)
    gamma = rng.uniform(0.8, 1.25)
    info["gain"] = [round(float(g), 3) for g in gain]
    info["gamma"] = round(float(gamma), 3)
    levels = np.arange(256)[:, None] / 255.0
    table = np.clip((np.clip(levels * gain, 0.0, 1.0) ** gamma) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out = cv2.LUT(cv2.convertScaleAbs(image, alpha=255.0), table[None])  # one look-up: gain, then gamma
    if rng.random() < 0.4:
        sigma = rng.uniform(0.3, 1.5)
        out = cv2.GaussianBlur(out, (0, 0), sigma)
        info["blur"] = round(float(sigma), 3)
    if rng.random() < 0.7:
        sigma = rng.uniform(0.002, 0.03)
        cv2.setRNGSeed(int(rng.integers(2 ** 31)))  # OpenCV's fast generator, seeded from ours
        noise = np.empty(out.shape, np.int16)
        cv2.randn(noise, 0.0, sigma * 255.0)
        out = np.clip(out + noise, 0, 255).astype(np.uint8)
        info["noise"] = round(float(sigma), 4)
    if rng.random() < 0.6:
        quality = int(rng.integers(35, 90))
        ok, data = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        out = cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1].copy()
        info["jpeg_quality"] = quality
    return out, info
