"""The fast program rasterizer: its silhouettes against the CadQuery mesh's, cuts that show,
the nearest part winning where parts overlap, and cameras that see nothing."""

import functools
import os

import numpy as np
import pytest
from conftest import EXAMPLES

from freecad_img2cad import program
from img2cad import kernel, meshes
from img2cad.data import renders, sample
from img2cad.data import sketch as sk
from img2cad.fit import raster
from img2cad.server import camera as cameras

SIDE = 128
VIEWS = ((35.0, 20.0), (160.0, 50.0), (-90.0, 5.0))  # (azimuth, elevation): frontal three-quarter, above-behind, side


def reference_silhouette(mesh, camera, side=SIDE):
    """Every CadQuery triangle in front of the camera filled at the pixel centres inside it
    (edges included), by brute force over each triangle's box, independently of the
    rasterizer; triangles are batched by box size (powers of two) to keep it quick."""
    pixels, depth = cameras.project(camera, mesh.vertices)
    corners = (pixels * side / camera["width"])[mesh.faces[(depth[mesh.faces] > raster.NEAR_MM).all(axis=1)]]
    low = np.clip(np.floor(corners.min(axis=1)), 0, side).astype(int)
    high = np.clip(np.ceil(corners.max(axis=1)), 0, side).astype(int)
    window = 2 ** np.ceil(np.log2(np.maximum(high - low, 1))).astype(int)  # (width, height)
    mask = np.zeros((side, side), bool)
    for width, height in np.unique(window, axis=0):
        group = (window == (width, height)).all(axis=1)
        dy, dx = np.mgrid[0:height, 0:width].reshape(2, 1, -1)
        x, y = low[group, :1] + dx, low[group, 1:] + dy  # (triangles, pixels of the window)
        c = corners[group][:, :, :, None]  # (triangles, corner, xy, 1)
        sides = [(c[:, (k + 1) % 3, 0] - c[:, k, 0]) * (y + 0.5 - c[:, k, 1])
                 - (c[:, (k + 1) % 3, 1] - c[:, k, 1]) * (x + 0.5 - c[:, k, 0]) for k in range(3)]
        inside = (np.all([s >= 0 for s in sides], axis=0) | np.all([s <= 0 for s in sides], axis=0)) \
            & (x < side) & (y < side)
        mask[y[inside], x[inside]] = True
    return mask


@functools.lru_cache(maxsize=None)
def example(name):
    """(program, CadQuery part mesh) of an example, built once for every test."""
    prog = program.load(os.path.join(EXAMPLES, name + program.SUFFIX))
    return prog, meshes.tessellate(kernel.build(prog))


def iou(a, b):
    return np.count_nonzero(a & b) / np.count_nonzero(a | b)


def view(points, azimuth, elevation, fov=40.0, side=SIDE):
    """The camera search's camera looking at the sphere around `points`."""
    centre, radius = cameras.sphere(np.asarray(points, float))
    return cameras.camera(centre, radius, azimuth, elevation, fov, side)


def assert_matches_cadquery(prog, part_mesh, views):
    scene = raster.Scene.of(prog)
    for azimuth, elevation in views:
        camera = view(part_mesh.mesh.vertices, azimuth, elevation)
        ours, theirs = raster.rasterize(scene, camera), reference_silhouette(part_mesh.mesh, camera)
        assert iou(ours, theirs) >= 0.99, (azimuth, elevation, iou(ours, theirs))


@pytest.mark.parametrize("name", ("chair", "office_chair", "pedestal_table", "cabinet"))
def test_silhouettes_of_the_examples_match_the_cadquery_mesh(name):
    assert_matches_cadquery(*example(name), VIEWS)


@pytest.mark.parametrize("category", program.CATEGORIES)
def test_silhouettes_of_generated_objects_match_the_cadquery_mesh(category):
    for seed in (0, 1):
        _, _, prog, part_mesh, _ = sample.valid_object(category, seed)
        assert_matches_cadquery(prog, part_mesh, VIEWS[:1])


# ----------------------------------------------------------------------------- cuts


def panel_with_openings():
    """A 600 x 600 x 20 mm front panel with a profile hole (left), a through cut (right) and a
    5 mm deep pocket (middle, bottom) in its front face."""
    plane = sk.frontal(0.0, 0.0, 0.0)  # u = x, v = z, extruded towards -y: the front face is y = -20
    panel = sk.ext(plane, sk.rect(600, 600, 0, 300), sk.one(20), holes=[sk.circle(60, -150, 300)])
    through = sk.ext(plane, sk.circle(60, 150, 300), sk.sym(50), "cut")
    pocket = sk.ext(sk.frontal(0.0, -15.0, 0.0), sk.circle(60, 0, 120), sk.one(10), "cut")
    prog = program.Program("storagefurniture", (program.Part("door", 0, (panel, through, pocket)),))
    program.validate(prog)
    return prog


def pixel_of(camera, point):
    (u, v), = renders.project(camera, [point])
    return int(v), int(u)


def test_a_hole_and_a_through_cut_show_in_the_mask_and_a_pocket_does_not():
    prog = panel_with_openings()
    camera = view([(-300, -20, 0), (300, 0, 600)], 0.0, 0.0)
    mask = raster.rasterize(raster.Scene.of(prog), camera)
    assert not mask[pixel_of(camera, (-150, -20, 300))]  # the profile's hole
    assert not mask[pixel_of(camera, (150, -20, 300))]  # the cut extrusion
    assert mask[pixel_of(camera, (0, -20, 120))]  # the pocket stops short of the back
    assert mask[pixel_of(camera, (0, -20, 300))]
    assert_matches_cadquery(prog, meshes.tessellate(kernel.build(prog)), [(0.0, 0.0), (30.0, 10.0)])


# ----------------------------------------------------------------------------- part ids


FRONT_BOX = program.Part("leg", 0, (sk.box(-100, 100, -400, 300, 100, 300),))
BACK_BOX = program.Part("top", 0, (sk.box(-300, 300, 0, 100, 0, 400),))


def two_boxes(front_first):
    """A small box starting 400 mm in front of a larger one and piercing it: only the nearest
    surface, not the nearest back face nor the program order, tells which part is in front.
    Seen level from the front at 200 mm, the small box shows only its front face."""
    return program.Program("table", (FRONT_BOX, BACK_BOX) if front_first else (BACK_BOX, FRONT_BOX))


@pytest.mark.parametrize("front_first", (True, False))
def test_the_nearest_part_wins_where_parts_overlap(front_first):
    front, back = (0, 1) if front_first else (1, 0)
    camera = view([(-300, -400, 0), (300, 300, 400)], 0.0, 0.0)
    mask, ids = raster.rasterize(raster.Scene.of(two_boxes(front_first)), camera, part_ids=True)
    front_alone = raster.rasterize(raster.Scene.of(program.Program("table", (FRONT_BOX,))), camera)
    assert ids.dtype == np.int16
    assert front_alone.sum() > 500 and (ids[front_alone] == front).all()
    assert (mask & ~front_alone).sum() > 500 and (ids[mask & ~front_alone] == back).all()
    assert ids[0, 0] == -1 and np.array_equal(mask, ids >= 0)
    assert np.array_equal(mask, raster.rasterize(raster.Scene.of(two_boxes(front_first)), camera))


def test_part_ids_match_the_cadquery_mesh_of_a_chair():
    prog, part_mesh = example("office_chair")
    theirs_scene = raster.Scene(part_mesh.mesh.vertices, part_mesh.mesh.faces.astype(np.int32),
                                part_mesh.part_ids.astype(np.int32))
    camera = view(part_mesh.mesh.vertices, *VIEWS[0])
    _, ours = raster.rasterize(raster.Scene.of(prog), camera, part_ids=True)
    _, theirs = raster.rasterize(theirs_scene, camera, part_ids=True)
    both = (ours >= 0) & (theirs >= 0)
    assert np.mean(ours[both] == theirs[both]) >= 0.99


# ----------------------------------------------------------------------------- cameras


def test_a_smaller_side_draws_the_same_view_at_that_resolution():
    scene = raster.Scene.of(example("chair")[0])
    at_64 = raster.rasterize(scene, view(scene.vertices, 35.0, 20.0, side=64), side=64)
    from_128 = raster.rasterize(scene, view(scene.vertices, 35.0, 20.0, side=128), side=64)
    assert at_64.shape == (64, 64) and at_64.any()
    assert np.array_equal(at_64, from_128)


def test_a_camera_that_sees_nothing_gives_an_empty_mask():
    scene = raster.Scene.of(two_boxes(True))
    away = renders.camera_dict({"position": (0.0, -2000.0, 200.0), "focal_point": (0.0, -4000.0, 200.0),
                                "fov_deg": 40.0, "azimuth_deg": 0.0, "elevation_deg": 0.0, "distance_mm": 2000.0},
                               SIDE, True)
    aside = renders.camera_dict({"position": (0.0, -2000.0, 200.0), "focal_point": (5000.0, -2000.0, 200.0),
                                 "fov_deg": 40.0, "azimuth_deg": 0.0, "elevation_deg": 0.0, "distance_mm": 5000.0},
                                SIDE, True)
    for camera in (away, aside):
        mask, ids = raster.rasterize(scene, camera, part_ids=True)
        assert mask.shape == (SIDE, SIDE) and not mask.any()
        assert (ids == -1).all()
        assert not raster.rasterize(scene, camera).any()


def test_a_camera_inside_the_object_does_not_fail():
    scene = raster.Scene.of(two_boxes(True))
    inside = renders.camera_dict({"position": (100.0, 50.0, 200.0), "focal_point": (100.0, 2000.0, 200.0),
                                  "fov_deg": 60.0, "azimuth_deg": 0.0, "elevation_deg": 0.0, "distance_mm": 1950.0},
                                 SIDE, True)
    mask, ids = raster.rasterize(scene, inside, part_ids=True)
    assert mask.shape == ids.shape == (SIDE, SIDE)
    assert np.array_equal(mask, ids >= 0)
