"""The camera of the fit: where the photo was taken from, as six numbers.

(azimuth, elevation, field of view) place a pinhole camera that looks at the candidate's
centre from the distance at which it fills the view, as the generator's renders do
(`server.camera.camera`). The silhouette's box is then fitted onto the mask's box by a
uniform scale and shift (the photo's crop and zoom are unknown), and (log zoom, dx, dy)
refine that 2-D fit. The 2-D fit is folded into the intrinsics, so one rasterizer call draws
the fitted silhouette.
"""

import math

import numpy as np

from ..server import camera as photo_camera

NAMES = ("azimuth", "elevation", "fov", "zoom", "dx", "dy")
SIGMAS = np.array((20.0, 10.0, 8.0, 0.05, 0.03, 0.03))  # deg, deg, deg, log, fraction of the side x2
LIMITS = np.array(((-1e9, 1e9), (-5.0, 60.0), (20.0, 60.0), (-0.4, 0.4), (-0.3, 0.3), (-0.3, 0.3)))
FOV_START = 40.0


def look(centre, radius, params, side):
    """The camera_dict of the first three parameters (no 2-D fit yet)."""
    azimuth, elevation, fov = params[:3]
    return photo_camera.camera(centre, radius, float(azimuth), float(elevation), float(fov), side)


def fitted(cam, vertices, mask_box, params, side):
    """`cam` with the 2-D fit of the projected `vertices`' box onto `mask_box` (then refined by
    params[3:]) folded into its intrinsics; None when the object is behind the camera."""
    pixels, depth = photo_camera.project(cam, vertices)
    front = depth > 1e-6
    if not front.any():
        return None
    pixels = pixels[front]
    own = (*pixels.min(axis=0), *pixels.max(axis=0))
    affine = photo_camera.fit(own, mask_box)
    zoom, dx, dy = math.exp(params[3]), params[4] * side, params[5] * side
    centre = np.array(((mask_box[0] + mask_box[2]) / 2, (mask_box[1] + mask_box[3]) / 2))
    refine = np.array(((zoom, 0.0, (1 - zoom) * centre[0] + dx), (0.0, zoom, (1 - zoom) * centre[1] + dy), (0, 0, 1.0)))
    a = refine @ np.vstack([affine, (0.0, 0.0, 1.0)])
    out = dict(cam)
    out["intrinsics"] = (a @ np.asarray(cam["intrinsics"], float)).tolist()
    return out


def clipped(params):
    return np.clip(params, LIMITS[:, 0], LIMITS[:, 1])


def start(azimuth, elevation):
    return np.array((azimuth, elevation, FOV_START, 0.0, 0.0, 0.0))


def around(view):
    """Starts near another candidate's viewpoint: it and its mirror image (the same silhouette
    of a symmetric object); None (the whole grid) without one."""
    if view is None:
        return None
    view = np.asarray(view, float)
    return [view, clipped(view + (180.0, 0.0, 0.0, 0.0, 0.0, 0.0))]


def grid():
    """Starting viewpoints: the whole circle of azimuths (a photo may show the back) at three heights."""
    return [start(a, e) for a in range(-180, 180, 30) for e in (8.0, 22.0, 38.0)]
