"""The camera a photo was taken from, estimated from its object mask, so the predicted model
can be drawn over the photo from the same viewpoint.

The model's surface, sampled as points, is projected from candidate viewpoints (azimuth,
elevation, field of view; the camera looks at the model's centre from the distance at which it
fills the view, like the generator's renders), its silhouette is fitted to the mask's box
(uniform scale and shift) and scored by IoU with the mask. A coarse grid over the frontal
half, then a pattern search with shrinking steps around the best, takes about a hundred
projections of a few thousand points each at SEARCH_SIDE pixels: tens of milliseconds.
"""

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..data import renders

SEARCH_SIDE = 96  # px: the mask and the silhouettes are compared at this size
POINTS = 8000  # surface samples that fill the silhouette between the vertices
AZIMUTHS = tuple(range(-75, 76, 15))  # deg, 0 = from the front (-Y), positive = from the right (+X)
ELEVATIONS = (0.0, 12.0, 24.0, 36.0, 48.0)
FOV_DEG = 40.0  # start of the search; the generator's renders use 25-55
FOV_RANGE = (20.0, 60.0)
ELEVATION_RANGE = (-10.0, 80.0)
AZIMUTH_RANGE = (-90.0, 90.0)
STEPS = (8.0, 6.0, 10.0)  # first pattern-search step of azimuth, elevation, fov (deg); halved until MIN_STEP
MIN_STEP = 1.0
MAX_ROUNDS = 24


@dataclass(frozen=True)
class View:
    azimuth: float  # deg
    elevation: float  # deg
    fov: float  # deg
    iou: float  # of the fitted silhouette with the mask
    camera: dict  # renders.camera_dict of the viewpoint (before the fit to the mask)
    fit: np.ndarray  # 2x3: camera pixels -> mask pixels


def sphere(points):
    """(centre, radius) of the sphere around the points' box: what the camera looks at."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo + hi) / 2.0, float(np.linalg.norm(hi - lo) / 2.0)


def camera(centre, radius, azimuth, elevation, fov, side=SEARCH_SIDE):
    """renders.camera_dict looking at `centre` from (azimuth, elevation), far enough for the
    sphere of `radius` to fill the view."""
    a, e = math.radians(azimuth), math.radians(elevation)
    direction = np.array((math.sin(a) * math.cos(e), -math.cos(a) * math.cos(e), math.sin(e)))
    distance = radius / math.sin(math.radians(fov) / 2.0)
    pose = {"azimuth_deg": azimuth, "elevation_deg": elevation, "fov_deg": fov, "distance_mm": distance,
            "position": centre + direction * distance, "focal_point": centre}
    return renders.camera_dict(pose, side, True)


def project(cam, points):
    """(pixels [N, 2], depth [N]) of world points under a camera_dict."""
    m, k = np.asarray(cam["world_to_camera"]), np.asarray(cam["intrinsics"])
    local = np.asarray(points, float) @ m[:3, :3].T + m[:3, 3]
    depth = local[:, 2]
    return (local @ k.T)[:, :2] / depth[:, None], depth


def box(mask):
    """(x0, y0, x1, y1) of the True pixels, or None."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def fit(from_box, to_box):
    """2x3 affine map (uniform scale + shift) putting `from_box` centred into `to_box`."""
    scale = min((to_box[2] - to_box[0]) / max(from_box[2] - from_box[0], 1e-9),
                (to_box[3] - to_box[1]) / max(from_box[3] - from_box[1], 1e-9))
    cx, cy = (from_box[0] + from_box[2]) / 2, (from_box[1] + from_box[3]) / 2
    px, py = (to_box[0] + to_box[2]) / 2, (to_box[1] + to_box[3]) / 2
    return np.array([[scale, 0.0, px - scale * cx], [0.0, scale, py - scale * cy]])


def mapped(matrix, pixels):
    return pixels @ matrix[:, :2].T + matrix[:, 2]


def surface_points(mesh, count=POINTS, seed=0):
    """The mesh's vertices (they span the silhouette's box), then `count` area-weighted
    samples of its surface."""
    import trimesh

    samples, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.vstack([np.asarray(mesh.vertices, float), samples])


class Search:
    """Scores viewpoints of one model against one mask."""

    def __init__(self, mesh, mask, seed=0):
        self.points = surface_points(mesh, seed=seed)
        self.vertices = len(mesh.vertices)
        self.centre, self.radius = sphere(self.points[:self.vertices])
        cover = cv2.resize(mask.astype(np.float32), (SEARCH_SIDE, SEARCH_SIDE), interpolation=cv2.INTER_AREA)
        small = cover >= 0.5 if (cover >= 0.5).any() else cover > 0  # a mask of a few pixels still counts
        self.mask, self.mask_box = small, box(small)
        self.scale = np.array([mask.shape[1], mask.shape[0]], float) / SEARCH_SIDE
        self.kernel = np.ones((3, 3), np.uint8)
        self.evaluated = 0

    def score(self, azimuth, elevation, fov):
        """(IoU, camera, fit to the small mask) of one viewpoint."""
        self.evaluated += 1
        cam = camera(self.centre, self.radius, azimuth, elevation, fov)
        pixels, depth = project(cam, self.points)
        corners = pixels[:self.vertices][depth[:self.vertices] > 0]
        pixels = pixels[depth > 0]
        matrix = fit((*corners.min(axis=0), *corners.max(axis=0)), self.mask_box)
        at = np.floor(mapped(matrix, pixels)).astype(np.int64)
        inside = (at[:, 0] >= 0) & (at[:, 0] < SEARCH_SIDE) & (at[:, 1] >= 0) & (at[:, 1] < SEARCH_SIDE)
        drawn = np.zeros((SEARCH_SIDE, SEARCH_SIDE), np.uint8)
        drawn[at[inside, 1], at[inside, 0]] = 1
        drawn = cv2.morphologyEx(drawn, cv2.MORPH_CLOSE, self.kernel).astype(bool)  # fill gaps between samples
        union = np.count_nonzero(drawn | self.mask)
        return (np.count_nonzero(drawn & self.mask) / union if union else 0.0), cam, matrix

    def view(self, azimuth, elevation, fov):
        iou, cam, matrix = self.score(azimuth, elevation, fov)
        up = np.diag([self.scale[0], self.scale[1], 1.0])  # small-mask pixels -> full-mask pixels
        return View(azimuth, elevation, fov, iou, cam, (up @ np.vstack([matrix, (0.0, 0.0, 1.0)]))[:2])


def estimate(mesh, mask, seed=0):
    """The View of `mesh` (a trimesh in the object frame) whose silhouette best covers `mask`
    (a bool image; the photo's object). None for an empty mask."""
    if not mask.any():
        return None
    search = Search(mesh, mask, seed)
    scored = [(search.score(a, e, FOV_DEG)[0], (float(a), e, FOV_DEG)) for a in AZIMUTHS for e in ELEVATIONS]
    best_iou, best = max(scored)
    limits = (AZIMUTH_RANGE, ELEVATION_RANGE, FOV_RANGE)
    steps = list(STEPS)
    for _ in range(MAX_ROUNDS):
        if max(steps) < MIN_STEP:
            break
        moved = False
        for axis in range(3):
            for sign in (1.0, -1.0):
                trial = list(best)
                trial[axis] = min(max(trial[axis] + sign * steps[axis], limits[axis][0]), limits[axis][1])
                iou = search.score(*trial)[0]
                if iou > best_iou:
                    best_iou, best, moved = iou, tuple(trial), True
        if not moved:
            steps = [s / 2.0 for s in steps]
    return search.view(*best)
