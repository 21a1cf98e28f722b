"""Which parts of an object a view actually shows: a z-buffer of the object's triangles
under the view's camera, counting the pixels where each part is the nearest surface.

A structure predictor cannot know a shelf behind closed doors from the photo; the structure
metrics use this to report, beside the plain rates, the rates on the objects whose every
part is observable in the view (`observable`). Pure numpy, no renderer: the triangles of
all parts are rasterised at once at pixel centres with perspective-correct depth.
"""

import numpy as np

MIN_PIXELS = 4  # a part showing fewer pixels than this is called hidden


def part_map(vertices, faces, face_parts, camera):
    """(height, width) int image of the part index nearest the camera at each pixel, -1 where
    no part is: what a part-id render of the mesh under a camera_dict would show."""
    m, k = np.asarray(camera["world_to_camera"], float), np.asarray(camera["intrinsics"], float)
    width, height = int(camera["width"]), int(camera["height"])
    cam = np.asarray(vertices, float) @ m[:3, :3].T + m[:3, 3]
    depth = cam[:, 2]
    uv = (cam @ k.T)[:, :2] / np.where(depth > 1e-9, depth, np.inf)[:, None]
    faces = np.asarray(faces)
    in_front = (depth[faces] > 1e-9).all(axis=1)
    faces, parts = faces[in_front], np.asarray(face_parts)[in_front]
    tri = uv[faces]  # [F, 3, 2]
    inv_depth = 1.0 / depth[faces]  # [F, 3]: linear in screen space
    lo = np.clip(np.floor(tri.min(axis=1) - 0.5).astype(int), 0, [width - 1, height - 1])
    hi = np.clip(np.ceil(tri.max(axis=1) - 0.5).astype(int), 0, [width - 1, height - 1])
    spans = hi - lo + 1
    on_screen = (tri.max(axis=1) >= 0).all(axis=1) & (tri.min(axis=1) <= [width, height]).all(axis=1)
    counts = np.where(on_screen, spans[:, 0] * spans[:, 1], 0)
    owner = np.repeat(np.arange(len(faces)), counts)  # one row per (triangle, bounding-box pixel)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    px = lo[owner, 0] + offset % spans[owner, 0]
    py = lo[owner, 1] + offset // spans[owner, 0]
    a, b, c = tri[owner, 0], tri[owner, 1], tri[owner, 2]
    p = np.stack([px + 0.5, py + 0.5], axis=1)
    area = _cross(b - a, c - a)
    safe = np.where(np.abs(area) > 1e-12, area, 1.0)
    w0, w1 = _cross(b - p, c - p) / safe, _cross(c - p, a - p) / safe
    w2 = 1.0 - w0 - w1
    inside = (np.abs(area) > 1e-12) & (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
    z = (np.stack([w0, w1, w2], axis=1) * inv_depth[owner]).sum(axis=1)
    pixel = (py * width + px)[inside]
    z, hit = z[inside], owner[inside]
    nearest = np.full(width * height, -np.inf)
    np.maximum.at(nearest, pixel, z)  # largest 1/depth = nearest surface
    front = z >= nearest[pixel]
    winner = np.full(width * height, -1)
    winner[pixel[front]] = parts[hit[front]]  # ties (shared edges) go to either part
    return winner.reshape(height, width)


def part_pixels(vertices, faces, face_parts, n_parts, camera):
    """Visible pixel count per part index [n_parts] of a mesh seen by a camera_dict."""
    winner = part_map(vertices, faces, face_parts, camera)
    return np.bincount(winner[winner >= 0], minlength=n_parts)[:n_parts]


def _cross(u, v):
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]


def hidden_parts(record, view):
    """Names of the parts a dataset record's view does not show (fewer than MIN_PIXELS pixels);
    None when the record has no part-labelled mesh (mesh.npz) or no camera for that view."""
    if not (record.mesh_path or "").endswith(".npz") or view >= len(record.cameras):
        return None
    with np.load(record.mesh_path) as z:
        names = [str(n) for n in z["part_names"]]
        pixels = part_pixels(z["vertices"], z["faces"], z["face_parts"], len(names), record.camera(view))
    return sorted(n for n, count in zip(names, pixels) if count < MIN_PIXELS)
