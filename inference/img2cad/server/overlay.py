"""The input photo beside the predicted model drawn over it, so the user can judge the fit.

The camera is the one the fit to the photo chose (the program's metadata.fit.camera, see
img2cad.fit.viewpoint), else it is estimated here from the photo's object mask (camera.py).
The model is drawn from it
by a small software rasteriser (front faces, far to near, flat shading in the part colours)
fitted onto the mask, then blended over the photo with the mask outline on top. The same
projection scores the camera and draws the picture, so what the search fitted is what the
user sees.
"""

import cv2
import numpy as np

from freecad_img2cad.palette import label_colour

from ..fit import fitting, viewpoint
from . import camera

OPACITY = 0.6
OUTLINE_RGB = (255, 40, 40)
AMBIENT = 0.45  # share of a part's colour that faces turned away from the light keep
SUBPIXEL_BITS = 4


def picture(photo, mask, part_mesh, fit=None):
    """((H, 2W, 3) uint8: `photo` and beside it the model drawn over it, camera.View or None).
    `fit`: the program's metadata.fit; its camera is used when it has one. With an empty mask
    the photo is shown twice with nothing drawn."""
    view = fitted_view(part_mesh.mesh, mask, fit) if (fit or {}).get("camera") else camera.estimate(part_mesh.mesh, mask)
    out = photo.astype(np.float32)
    if view is not None:
        drawn, covered = draw(part_mesh, view, photo.shape[:2])
        out[covered] = (1 - OPACITY) * out[covered] + OPACITY * drawn[covered]
    out = out.round().astype(np.uint8)
    height, width = photo.shape[:2]
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, OUTLINE_RGB, max(1, round(min(height, width) / 300)))
    return np.hstack([photo, out]), view


def fitted_view(mesh, mask, fit):
    """The camera.View of the fit's six viewpoint numbers for this mask (its box fit included,
    so the identity maps camera pixels to the photo's), or None for an empty mask."""
    if not mask.any():
        return None
    params = np.asarray(fit["camera"], float)
    vertices = np.asarray(mesh.vertices, float)
    centre, radius = camera.sphere(vertices)
    side = mask.shape[1]
    cam = viewpoint.fitted(viewpoint.look(centre, radius, params, side), vertices, fitting.mask_box(mask), params, side)
    if cam is None:
        return None
    return camera.View(float(params[0]), float(params[1]), float(params[2]), float(fit.get("iou", 0.0)), cam,
                       np.array(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))))


def draw(part_mesh, view, shape):
    """(picture (H, W, 3) float32 on white, covered (H, W) bool) of the model seen from `view`."""
    mesh = part_mesh.mesh
    vertices = np.asarray(mesh.vertices, float)
    pixels, depth = camera.project(view.camera, vertices)
    pixels = camera.mapped(view.fit, pixels)
    faces = np.asarray(mesh.faces)
    normals = np.asarray(mesh.face_normals, float)
    eye = np.asarray(view.camera["position"], float)
    centroids = vertices[faces].mean(axis=1)
    to_eye = eye - centroids
    front = ((normals * to_eye).sum(axis=1) > 0) & (depth[faces] > 0).all(axis=1)
    light = to_eye / np.linalg.norm(to_eye, axis=1, keepdims=True) + (0.0, 0.0, 0.5)
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    shade = AMBIENT + (1 - AMBIENT) * np.clip((normals * light).sum(axis=1), 0.0, 1.0)
    palette = np.array([label_colour(label) for label in part_mesh.part_labels]) * 255.0
    colours = palette[part_mesh.part_ids] * shade[:, None]
    order = np.flatnonzero(front)
    order = order[np.argsort(-depth[faces[order]].mean(axis=1))]  # far to near: near faces paint over
    corners = np.round(pixels[faces] * (1 << SUBPIXEL_BITS)).astype(np.int32)
    canvas = np.zeros(shape + (4,), np.float32)  # RGB and, in the 4th channel, 1 where drawn
    canvas[..., :3] = 255.0
    for k in order:
        cv2.fillConvexPoly(canvas, corners[k], colours[k].tolist() + [1.0], cv2.LINE_8, SUBPIXEL_BITS)
    return canvas[..., :3], canvas[..., 3] > 0
