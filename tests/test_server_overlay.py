"""The overlay's camera: estimated from the object mask of a generated render whose camera is
known, it finds that camera, and the model drawn from it lies over the object in the photo."""

import numpy as np
import pytest

from img2cad.data import sample
from img2cad import pipeline
from img2cad.server import camera, overlay


@pytest.fixture(scope="module")
def render():
    """A generated chair and its frontal render (azimuth 41°, elevation 23°), with the mask
    and camera the generator stored."""
    return sample.generate("chair", 4, views=1, size=256, points=100)


def iou(a, b):
    return np.count_nonzero(a & b) / np.count_nonzero(a | b)


def test_the_camera_of_a_render_is_found_from_its_mask(render):
    view, truth = render.views[0], render.views[0].camera
    found = camera.estimate(render.part_mesh.mesh, view.mask)
    assert found.azimuth == pytest.approx(truth["azimuth_deg"], abs=6.0)
    assert found.elevation == pytest.approx(truth["elevation_deg"], abs=6.0)
    assert found.iou > 0.85
    # the chair is mirror-symmetric: its mirrored picture is the same chair seen from the left
    mirrored = camera.estimate(render.part_mesh.mesh, view.mask[:, ::-1])
    assert mirrored.azimuth == pytest.approx(-truth["azimuth_deg"], abs=6.0)
    assert camera.estimate(render.part_mesh.mesh, np.zeros_like(view.mask)) is None
    speck = np.zeros_like(view.mask)
    speck[100, 100] = True  # smaller than a pixel of the search: still a (poor) fit, not a crash
    assert camera.estimate(render.part_mesh.mesh, speck).iou > 0


def test_the_overlay_draws_the_model_over_the_object_beside_the_photo(render):
    view = render.views[0]
    picture, found = overlay.picture(view.image, view.mask, render.part_mesh)
    height, width = view.mask.shape
    assert picture.shape == (height, 2 * width, 3) and (picture[:, :width] == view.image).all()
    _, covered = overlay.draw(render.part_mesh, found, view.mask.shape)
    assert iou(covered, view.mask) > 0.85
    changed = np.abs(picture[:, width:].astype(int) - view.image).sum(axis=2) > 30
    assert iou(changed, view.mask) > 0.7  # the model is blended where the object is, hardly elsewhere
    straight_on = camera.Search(render.part_mesh.mesh, view.mask).view(0.0, 0.0, 40.0)  # a fixed camera, fitted
    _, covered_straight_on = overlay.draw(render.part_mesh, straight_on, view.mask.shape)
    assert iou(covered_straight_on, view.mask) < iou(covered, view.mask) - 0.1


def test_the_overlay_draws_the_model_from_the_camera_the_fit_chose(render):
    """What the user sees over the photo is the fit's own answer: the camera in the program's
    metadata.fit, not a second estimate."""
    view = render.views[0]
    ranked = pipeline.rank([pipeline.Candidate(render.program, "library", 0.0)], view.mask, "fast")
    fit = ranked[0].program.metadata["fit"]
    picture, found = overlay.picture(view.image, view.mask, render.part_mesh, fit)
    assert (found.azimuth, found.elevation, found.fov) == tuple(fit["camera"][:3]) and found.iou == fit["iou"]
    _, covered = overlay.draw(render.part_mesh, found, view.mask.shape)
    assert iou(covered, view.mask) > 0.85
    unfitted = overlay.picture(view.image, view.mask, render.part_mesh, {"status": "off", "mode": "off"})[1]
    assert unfitted.azimuth == pytest.approx(camera.estimate(render.part_mesh.mesh, view.mask).azimuth)
