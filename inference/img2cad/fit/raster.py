"""Silhouettes and part-id images of a program, fast enough for render-and-compare loops.

The fit to a photo draws the program hundreds of times per image, so this skips CadQuery:
each extrusion becomes a triangle prism (caps by earcut, holes included; sides as quads),
and the mask is the union of the projected triangles, filled by a vectorised scanline.

Choices, and why:
- Cuts are real booleans (manifold3d), only for parts that have a cut. A 2-D polygon
  difference would cover just cuts coplanar with the base that span it, and the generator
  also pockets partway (seat dishes, door recesses) and cuts across other planes (slots
  through a back). A part without cuts stays a bare set of overlapping prisms: the
  silhouette of a union is the union of silhouettes, and the nearest surface of
  overlapping closed prisms is where the ray enters their union, so it needs no boolean.
- Part meshes and profile triangulations are cached by value (programs are frozen
  dataclasses), so when the optimiser changes one attribute only the touched part is
  rebuilt, and its profile is re-triangulated only if the profile itself changed.
- Back faces are dropped: a ray that meets a closed surface enters it through a
  front-facing triangle, so they change neither the mask nor the nearest part.
- Triangles with a corner closer than NEAR_MM to the camera plane are dropped, not
  clipped: the fit's cameras look from outside the bounding sphere, so this never happens
  there; a camera inside or behind the object gets a partial or empty mask, never an error.
- Part ids come from a per-pixel z-buffer on inverse depth (affine in screen space over a
  planar triangle, so exact at pixel centres), not a painter's order: parts interpenetrate.
- The fill is numpy, not cv2: one cv2.fillPoly call over all triangles fills overlaps
  even-odd (not a union), and a cv2.fillConvexPoly call per triangle took 1.3 ms for the
  office chair's 1388 facing triangles at 128 px, against 0.57 ms for all of rasterize().
- A pixel is covered when its centre (column + 0.5, row + 0.5) lies inside a triangle,
  the same pixel grid as `server.camera` (pixel i spans [i, i + 1)).
"""

import functools
from dataclasses import dataclass

import manifold3d
import mapbox_earcut
import numpy as np

ARC_STEP_DEG = 5.0  # polyline resolution of arcs and circles: a 300 mm radius stays within 0.3 mm
NEAR_MM = 1.0  # triangles with a corner nearer the camera plane than this are dropped
MIN_AREA_PX = 1e-6  # doubled pixel area below which a triangle covers no pixel centre anyway


@dataclass(frozen=True, eq=False)
class Scene:
    """A program's solid as triangles in the object frame (mm), each tagged with its part index."""

    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int32, counter-clockwise seen from outside
    part_of_triangle: np.ndarray  # (T,) int32, index into prog.parts

    @classmethod
    def of(cls, prog, arc_step_deg=ARC_STEP_DEG):
        meshes = [_part_mesh(part, arc_step_deg) for part in prog.parts]
        offsets = np.cumsum([0] + [len(vertices) for vertices, _ in meshes[:-1]])
        return cls(np.concatenate([vertices for vertices, _ in meshes]),
                   np.concatenate([triangles + o for (_, triangles), o in zip(meshes, offsets)]).astype(np.int32),
                   np.repeat(np.arange(len(meshes), dtype=np.int32), [len(triangles) for _, triangles in meshes]))


def rasterize(scene, camera, side=128, part_ids=False):
    """The scene's silhouette under a square `renders.camera_dict` camera, drawn at side x side
    pixels (the intrinsics scaled by side / camera["width"]): a (side, side) bool mask; with part_ids,
    (mask, ids) where ids is int16, -1 on the background, else the nearest part's index."""
    x, y, inverse_depth, parts = _facing_triangles(scene, camera, side)
    triangle, row, first, last = _spans(x, y, side)
    count = last - first + 1
    pixel = np.repeat(row * side + first, count) + _ramp(count)
    mask = np.zeros(side * side, bool)
    mask[pixel] = True
    if not part_ids:
        return mask.reshape(side, side)
    triangle = np.repeat(triangle, count)
    slope_x, slope_y, offset = _screen_plane(x, y, inverse_depth)
    nearness = slope_x[triangle] * (pixel % side + 0.5) + slope_y[triangle] * (pixel // side + 0.5) + offset[triangle]
    nearest = np.full(side * side, -np.inf)
    np.maximum.at(nearest, pixel, nearness)
    ids = np.full(side * side, -1, np.int16)
    won = nearness >= nearest[pixel]
    ids[pixel[won]] = parts[triangle[won]]
    return mask.reshape(side, side), ids.reshape(side, side)


# ----------------------------------------------------------------------------- geometry


@functools.lru_cache(maxsize=1024)
def _part_mesh(part, arc_step_deg):
    """(vertices, triangles) of one part: its prisms, with a boolean only when it has cuts."""
    prisms = [_prism(ext, arc_step_deg) for ext in part.extrusions]
    if all(ext.operation != "cut" for ext in part.extrusions):
        offsets = np.cumsum([0] + [len(vertices) for vertices, _ in prisms[:-1]])
        vertices = np.concatenate([vertices for vertices, _ in prisms])
        triangles = np.concatenate([triangles + o for (_, triangles), o in zip(prisms, offsets)])
    else:
        solid = manifold3d.Manifold()
        for ext, (vertices, triangles) in zip(part.extrusions, prisms):
            tool = manifold3d.Manifold(manifold3d.Mesh64(vertices, triangles.astype(np.uint64)))
            solid = solid - tool if ext.operation == "cut" else solid + tool
        mesh = solid.to_mesh64()
        vertices, triangles = mesh.vert_properties[:, :3], mesh.tri_verts.astype(np.int64)
    return _read_only(vertices), _read_only(triangles)


def _prism(ext, arc_step_deg):
    """(vertices, triangles) of one extrusion in the object frame."""
    uv, triangles = _profile_prism(ext.profile, arc_step_deg)
    frame = np.array(ext.plane.matrix)
    low, high = ext.extent.span()
    flat = np.asarray(ext.plane.origin) + uv @ frame[:, :2].T
    return np.concatenate([flat + low * frame[:, 2], flat + high * frame[:, 2]]), triangles


@functools.lru_cache(maxsize=4096)
def _profile_prism(profile, arc_step_deg):
    """(uv, triangles) of the unit prism over a profile: vertices [:n] are the bottom ring,
    [n:] the top one (the same uv); triangles face outwards."""
    loops = [np.asarray(loop.polygon(arc_step_deg), float) for loop in profile.loops]
    uv = np.concatenate(loops)
    n = len(uv)
    ends = np.cumsum([len(loop) for loop in loops])
    cap = mapbox_earcut.triangulate_float64(uv, ends.astype(np.uint32)).reshape(-1, 3).astype(np.int64)
    if _doubled_area(uv[cap]).sum() < 0:
        cap = cap[:, ::-1]
    pieces = [cap[:, ::-1], cap + n]
    for k, (start, end) in enumerate(zip(np.r_[0, ends[:-1]], ends)):
        here = np.arange(start, end)
        after = np.roll(here, -1)
        sides = np.stack([here, after, after + n, here, after + n, here + n], axis=1).reshape(-1, 3)
        pieces.append(sides[:, ::-1] if k else sides)  # a hole's wall faces into the hole
    return _read_only(uv), _read_only(np.concatenate(pieces))


def _read_only(array):
    array.flags.writeable = False  # cached: callers must not change it
    return array


def _doubled_area(corners):
    """Twice the signed area of (T, 3, 2) triangles: positive when counter-clockwise."""
    (ax, ay), (bx, by), (cx, cy) = corners[:, 0].T, corners[:, 1].T, corners[:, 2].T
    return (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)


# ----------------------------------------------------------------------------- raster


def _facing_triangles(scene, camera, side):
    """(x, y, 1 / depth), each (T, 3), and the part (T,) of the triangles in front of the
    camera that face it and may touch the image; x, y in pixels."""
    world_to_camera = np.asarray(camera["world_to_camera"], float)
    intrinsics = np.asarray(camera["intrinsics"], float) * [[side / camera["width"]], [side / camera["width"]], [1.0]]
    projection = intrinsics @ world_to_camera[:3]
    projected = scene.vertices @ projection[:, :3].T + projection[:, 3]
    depth = projected[:, 2]  # the intrinsics' last row is (0, 0, 1)
    in_front = depth > NEAR_MM
    inverse_depth = 1.0 / np.where(in_front, depth, 1.0)
    x, y = projected[:, 0] * inverse_depth, projected[:, 1] * inverse_depth
    a, b, c = scene.triangles.T
    xa, xb, xc, ya, yb, yc = x[a], x[b], x[c], y[a], y[b], y[c]
    keep = (in_front[a] & in_front[b] & in_front[c]
            & ((xb - xa) * (yc - ya) - (xc - xa) * (yb - ya) < -MIN_AREA_PX)  # front faces wind this way on a y-down screen
            & (np.maximum(np.maximum(xa, xb), xc) > 0) & (np.minimum(np.minimum(xa, xb), xc) < side)
            & (np.maximum(np.maximum(ya, yb), yc) > 0) & (np.minimum(np.minimum(ya, yb), yc) < side))
    kept = scene.triangles[keep]
    return x[kept], y[kept], inverse_depth[kept], scene.part_of_triangle[keep]


def _spans(x, y, side):
    """(triangle, row, first column, last column) of the pixel centres each triangle covers,
    row by row, clipped to the image; empty spans left out. Each triangle is cut at its
    middle corner into an upper and a lower piece, each bounded by one edge left and one
    right; a centre on a piece's bottom or right edge belongs to the neighbour (top-left rule)."""
    (xa, xb, xc), (ya, yb, yc) = _top_to_bottom(x, y)
    long_edge, upper_edge, lower_edge = _line(xa, ya, xc, yc), _line(xa, ya, xb, yb), _line(xb, yb, xc, yc)
    middle_left = np.tile((xc - xa) * (yb - ya) > (yc - ya) * (xb - xa), 2)
    short_edge = [np.concatenate(pair) for pair in zip(upper_edge, lower_edge)]
    long_edge = [np.tile(v, 2) for v in long_edge]
    left = [np.where(middle_left, s, g) for s, g in zip(short_edge, long_edge)]
    right = [np.where(middle_left, g, s) for s, g in zip(short_edge, long_edge)]
    top, bottom = _first_last(np.concatenate([ya, yb]), np.concatenate([yb, yc]), side)
    count = np.maximum(bottom - top + 1, 0)
    piece = np.repeat(np.arange(len(top)), count)
    row = top[piece] + _ramp(count)
    y = row + 0.5
    first, last = _first_last(left[0][piece] + left[1][piece] * y, right[0][piece] + right[1][piece] * y, side)
    some = first <= last
    return piece[some] % len(xa), row[some], first[some], last[some]


def _top_to_bottom(x, y):
    """Each triangle's corners sorted by y: ([xa, xb, xc], [ya, yb, yc]) with ya <= yb <= yc."""
    xs, ys = list(x.T), list(y.T)
    for i, j in ((0, 1), (1, 2), (0, 1)):
        swap = ys[i] > ys[j]
        xs[i], xs[j] = np.where(swap, xs[j], xs[i]), np.where(swap, xs[i], xs[j])
        ys[i], ys[j] = np.where(swap, ys[j], ys[i]), np.where(swap, ys[i], ys[j])
    return xs, ys


def _line(x0, y0, x1, y1):
    """(x at y = 0, dx / dy) of the edges from (x0, y0) down to (x1, y1); a flat edge, which
    bounds no row, gets slope 0."""
    slope = (x1 - x0) / np.where(y1 > y0, y1 - y0, np.inf)
    return x0 - slope * y0, slope


def _first_last(low, high, side):
    """First and last pixel whose centre lies in [low, high), clipped to the image (in floating
    point first: far off-screen corners would overflow int64)."""
    first = np.ceil(np.clip(low - 0.5, -1, side)).astype(np.int64)
    last = np.ceil(np.clip(high - 0.5, -1, side)).astype(np.int64) - 1
    return np.maximum(first, 0), np.minimum(last, side - 1)


def _ramp(counts):
    """0, 1, …, counts[0] - 1, 0, 1, …, counts[1] - 1, …"""
    return np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)


def _screen_plane(x, y, values):
    """(a, b, c) per triangle with value = a x + b y + c through its three corners."""
    (xa, xb, xc), (ya, yb, yc), (va, vb, vc) = x.T, y.T, values.T
    doubled = (xb - xa) * (yc - ya) - (xc - xa) * (yb - ya)
    a = ((vb - va) * (yc - ya) - (vc - va) * (yb - ya)) / doubled
    b = ((xb - xa) * (vc - va) - (xc - xa) * (vb - va)) / doubled
    return a, b, va - a * xa - b * ya
