"""Photo-like renders of a labelled mesh: each part group gets a random material (wood grain,
paint, metal, fabric weave, plastic), each view a random camera, lights, background and
camera faults; every render comes with its object mask and a camera description that
projects world points to pixels.

View 0 is the paper's frontal three-quarter view (front-right, a little above); the
others are arbitrary (azimuth 0–360°, elevation 0–60°). Offscreen VTK through pyvista;
with no X display VTK uses EGL. One `Renderer` per process reuses its window.
"""

import math
import os
from dataclasses import dataclass

import cv2
import numpy as np

from . import photo

TEXTURE_SIZE = 256
TILE_MM = (250.0, 700.0)  # texture repeat length on the object
FRONTAL = {"azimuth": (25.0, 45.0), "elevation": (15.0, 30.0)}
ARBITRARY = {"azimuth": (0.0, 360.0), "elevation": (0.0, 60.0)}
FOV_DEG = (25.0, 55.0)
HARDWARE = {"handle", "caster", "swivel_column", "spoke", "foot_ring", "bar"}
SOFT = {"seat", "back", "headrest", "arm"}  # may be upholstered
GLASS = {"door_panel"}
WOODS = ((0.76, 0.60, 0.42), (0.36, 0.24, 0.15), (0.60, 0.33, 0.20), (0.85, 0.80, 0.72), (0.22, 0.14, 0.09), (0.66, 0.50, 0.33))


@dataclass(frozen=True)
class View:
    image: np.ndarray  # (H, W, 3) uint8
    mask: np.ndarray  # (H, W) bool: the object's pixels
    camera: dict  # see camera_dict
    look: dict  # the randomisation choices made for this view


@dataclass(frozen=True)
class Material:
    kind: str
    texture: np.ndarray  # (TEXTURE_SIZE, TEXTURE_SIZE, 3) uint8, the colour baked in
    specular: float
    specular_power: float
    tile: float  # mm per texture repeat


# ----------------------------------------------------------------------------- materials


def material(rng, kind=None):
    kind = kind or str(rng.choice(("wood", "wood", "painted", "metal", "fabric", "plastic")))
    n = TEXTURE_SIZE
    v, u = np.mgrid[0:n, 0:n] / n
    if kind == "wood":
        base = np.array(WOODS[rng.integers(len(WOODS))]) * rng.uniform(0.85, 1.15)
        rings = rng.uniform(6, 24)
        warp = _smooth_noise(rng, n, 8) * rng.uniform(0.5, 2.0)
        grain = 0.5 + 0.5 * np.sin(2 * math.pi * (rings * u + warp))
        shade = 0.82 + 0.18 * grain ** 3 + 0.05 * _smooth_noise(rng, n, 64)
        spec, power = rng.uniform(0.05, 0.4), rng.uniform(5, 30)
    elif kind == "fabric":
        base = _hsv(rng, s=(0.1, 0.6), v=(0.2, 0.8))
        k = rng.integers(24, 64)
        weave = 0.5 + 0.25 * (np.sin(2 * math.pi * k * u) + np.sin(2 * math.pi * k * v))
        shade = 0.85 + 0.1 * weave + 0.06 * rng.normal(0, 1, (n, n))
        spec, power = 0.0, 1.0
    elif kind == "metal":
        base = (np.array((0.75, 0.6, 0.3)) if rng.random() < 0.15 else np.ones(3) * rng.choice((rng.uniform(0.08, 0.2), rng.uniform(0.5, 0.9))))
        shade = 0.93 + 0.07 * _smooth_noise(rng, n, 4)[:, :1] * np.ones((1, n))  # brushed streaks
        spec, power = rng.uniform(0.6, 1.0), rng.uniform(20, 80)
    elif kind == "plastic":
        base = _hsv(rng, s=(0.5, 0.95), v=(0.4, 0.95))
        shade = np.ones((n, n))
        spec, power = rng.uniform(0.3, 0.6), rng.uniform(10, 40)
    else:  # painted
        base = _hsv(rng, s=(0.0, 0.8), v=(0.2, 0.95))
        shade = 0.97 + 0.03 * _smooth_noise(rng, n, 32)
        spec, power = rng.uniform(0.05, 0.3), rng.uniform(5, 20)
    texture = np.clip(base[None, None, :] * shade[..., None], 0.0, 1.0)
    return Material(kind, (texture * 255 + 0.5).astype(np.uint8), float(spec), float(power), float(rng.uniform(*TILE_MM)))


def glass(rng):
    """Glass or mirror panels: a pale, shiny, untextured material."""
    tone = np.array((0.70, 0.80, 0.85)) * rng.uniform(0.5, 1.0)
    texture = np.ones((TEXTURE_SIZE, TEXTURE_SIZE, 3)) * tone
    return Material("glass", (texture * 255 + 0.5).astype(np.uint8), 1.0, 100.0, 1000.0)


def _hsv(rng, s, v):
    hsv = np.uint8([[[rng.integers(0, 180), rng.uniform(*s) * 255, rng.uniform(*v) * 255]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0] / 255.0


def _smooth_noise(rng, n, cells):
    """Value noise in [-1, 1]: random values on a coarse grid, interpolated smoothly."""
    return cv2.resize(rng.uniform(-1.0, 1.0, (cells, cells)), (n, n), interpolation=cv2.INTER_CUBIC)


def object_materials(rng, labels):
    """One material per label, shared by every view of the object: the body gets one material;
    upholstered parts, metal hardware and glass may differ from it."""
    body = material(rng)
    soft = material(rng, "fabric") if rng.random() < 0.5 else body
    hardware = material(rng, "metal") if rng.random() < 0.75 else body
    pane = glass(rng) if rng.random() < 0.7 else body
    out = {}
    for label in labels:
        out[label] = pane if label in GLASS else hardware if label in HARDWARE else soft if label in SOFT else body
    return out


# ----------------------------------------------------------------------------- cameras


def camera_pose(rng, centre, radius, frontal):
    """(position, focal point, fov) of a camera looking at a sphere of `radius` about `centre`."""
    ranges = FRONTAL if frontal else ARBITRARY
    azimuth = rng.uniform(*ranges["azimuth"])
    elevation = rng.uniform(*ranges["elevation"])
    fov = rng.uniform(*FOV_DEG)
    distance = radius / math.sin(math.radians(fov) / 2) * rng.uniform(0.92, 1.1 if frontal else 1.3)
    a, e = math.radians(azimuth), math.radians(elevation)
    direction = np.array((math.sin(a) * math.cos(e), -math.cos(a) * math.cos(e), math.sin(e)))  # azimuth 0 = front (-y)
    focal = np.asarray(centre) + rng.normal(0.0, 0.04 * radius, 3)
    return {"azimuth_deg": azimuth, "elevation_deg": elevation, "fov_deg": fov, "distance_mm": distance,
            "position": focal + direction * distance, "focal_point": focal}


def camera_dict(pose, size, frontal):
    """A JSON-ready camera: pose, pinhole intrinsics and the OpenCV world-to-camera matrix
    (x right, y down, z forward); pixel (u, v) = K · (R · p + t), divided by depth."""
    position, focal = np.asarray(pose["position"], float), np.asarray(pose["focal_point"], float)
    forward = (focal - position) / np.linalg.norm(focal - position)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    f = size / 2 / math.tan(math.radians(pose["fov_deg"]) / 2)
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = rotation
    world_to_camera[:3, 3] = -rotation @ position
    return {
        "view": "frontal" if frontal else "arbitrary",
        "width": size, "height": size,
        "azimuth_deg": round(pose["azimuth_deg"], 4), "elevation_deg": round(pose["elevation_deg"], 4),
        "fov_deg": round(pose["fov_deg"], 4), "distance_mm": round(pose["distance_mm"], 3),
        "position": [float(v) for v in position], "focal_point": [float(v) for v in focal], "up": [0.0, 0.0, 1.0],
        "intrinsics": [[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]],
        "world_to_camera": world_to_camera.tolist(),
    }


def project(camera, points):
    """Pixel coordinates (u right, v down) of world points under a camera_dict."""
    m = np.asarray(camera["world_to_camera"])
    k = np.asarray(camera["intrinsics"])
    cam = np.asarray(points, float) @ m[:3, :3].T + m[:3, 3]
    uvw = cam @ k.T
    return uvw[:, :2] / uvw[:, 2:3]


# ----------------------------------------------------------------------------- rendering


class Renderer:
    """An offscreen window of a fixed size, reused for every view this process renders."""

    def __init__(self, size):
        if not os.environ.get("DISPLAY"):
            os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
        import pyvista as pv

        self.pv = pv
        self.size = size
        self.plotter = pv.Plotter(off_screen=True, window_size=[size, size], lighting="none")

    def close(self):
        self.plotter.close()

    def render(self, part_mesh, rng, views, cluttered=0):
        """`views` Views of a meshes.PartMesh: the frontal one first, then arbitrary ones; the last
        `cluttered` of them on a photo-like busy background (photo.CLUTTERED), the others on any."""
        materials = object_materials(rng, sorted(set(part_mesh.part_labels)))  # sorted: the same in every process
        actors = self._add_meshes(part_mesh, materials)
        try:
            vertices = part_mesh.mesh.vertices
            lo, hi = vertices.min(axis=0), vertices.max(axis=0)
            centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)
            kinds = sorted({m.kind for m in materials.values()})
            return [self._view(rng, centre, radius, k == 0, kinds,
                               photo.CLUTTERED if k >= views - cluttered else photo.BACKGROUNDS) for k in range(views)]
        finally:
            for actor in actors:
                self.plotter.remove_actor(actor, render=False)

    def _add_meshes(self, part_mesh, materials):
        """One actor per material: unshared triangles with box-projected texture coordinates."""
        mesh = part_mesh.mesh
        labels = np.asarray(part_mesh.part_labels)[part_mesh.part_ids]
        groups = {}
        for label, m in materials.items():
            groups.setdefault(id(m), (m, []))[1].append(label)
        actors = []
        for m, group_labels in groups.values():
            faces = np.flatnonzero(np.isin(labels, group_labels))
            if not len(faces):
                continue
            corners = mesh.vertices[mesh.faces[faces]].reshape(-1, 3)
            normals = np.repeat(np.abs(mesh.face_normals[faces]), 3, axis=0)
            axis = normals.argmax(axis=1)  # project each triangle along its dominant normal axis
            u = np.where(axis == 0, corners[:, 1], corners[:, 0])
            v = np.where(axis == 2, corners[:, 1], corners[:, 2])
            surface = self.pv.PolyData(corners, np.hstack([np.full((len(faces), 1), 3), np.arange(3 * len(faces)).reshape(-1, 3)]).ravel())
            surface.active_texture_coordinates = np.stack([u, v], axis=1) / m.tile
            texture = self.pv.Texture(m.texture)
            texture.repeat = True
            texture.interpolate = True
            actors.append(self.plotter.add_mesh(surface, texture=texture, smooth_shading=False, specular=m.specular,
                                                specular_power=m.specular_power, ambient=0.3, diffuse=0.85, render=False))
        return actors

    def _view(self, rng, centre, radius, frontal, kinds, backgrounds=photo.BACKGROUNDS):
        pose = camera_pose(rng, centre, radius, frontal)
        camera = self.plotter.camera
        camera.position = tuple(pose["position"])
        camera.focal_point = tuple(pose["focal_point"])
        camera.up = (0.0, 0.0, 1.0)
        camera.view_angle = pose["fov_deg"]
        self.plotter.reset_camera_clipping_range()
        look = {"materials": kinds, **self._lights(rng, centre, radius)}
        self.plotter.render()  # without it the screenshot can return the previous frame
        rgba = np.asarray(self.plotter.screenshot(transparent_background=True, return_img=True))
        image, mask, info = photo.composite(rng, rgba, self.size, backgrounds)
        image, faults = photo.degrade(rng, image)
        look.update(info)
        look.update(faults)
        return View(image, mask, camera_dict(pose, self.size, frontal), look)

    def _lights(self, rng, centre, radius):
        """A key light from a random direction above, a dimmer fill opposite, and a weak headlight."""
        self.plotter.remove_all_lights()
        az, el = rng.uniform(0, 2 * math.pi), rng.uniform(0.3, 1.3)
        key = rng.uniform(0.8, 1.3)
        for angle, elevation, intensity in ((az, el, key), (az + math.pi, el * 0.5, key * rng.uniform(0.3, 0.6))):
            direction = np.array((math.cos(angle) * math.cos(elevation), math.sin(angle) * math.cos(elevation), math.sin(elevation)))
            light = self.pv.Light(position=tuple(centre + direction * radius * 10), focal_point=tuple(centre),
                                  intensity=float(intensity), light_type="scene light")
            self.plotter.add_light(light)
        self.plotter.add_light(self.pv.Light(intensity=float(rng.uniform(0.2, 0.4)), light_type="headlight"))
        return {"key_light": [round(float(az), 3), round(float(el), 3), round(float(key), 3)]}
