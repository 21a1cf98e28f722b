"""One generated sample end to end: the kernel's verdict, the labelled mesh and point cloud,
renders whose masks and cameras agree, determinism, regeneration and the atomic write."""

import json
import os

import cv2
import numpy as np
import pytest

from freecad_img2cad import program, structure
from img2cad import kernel
from img2cad.data import renders, sample

SIZE = 96


@pytest.fixture(scope="module")
def samples():
    return {c: sample.generate(c, sample.object_seed(c, 3, 0), views=2, size=SIZE, points=2000) for c in program.CATEGORIES}


@pytest.mark.parametrize("category", program.CATEGORIES)
def test_a_sample_builds_into_one_valid_watertight_solid(samples, category):
    s = samples[category]
    built = kernel.build(s.program)
    assert built.n_solids == 1 and not built.warnings
    assert s.part_mesh.mesh.is_watertight
    assert s.structure == structure.to_text(structure.structure_of(s.program))
    assert sorted(set(s.part_mesh.part_ids)) == list(range(len(s.program.parts)))  # every part is visible in the mesh


@pytest.mark.parametrize("category", program.CATEGORIES)
def test_the_point_cloud_lies_on_the_labelled_surface(samples, category):
    s = samples[category]
    assert s.points.shape == (2000, 3) and s.normals.shape == (2000, 3)
    lo, hi = s.part_mesh.mesh.bounds
    assert (s.points >= lo - 1e-3).all() and (s.points <= hi + 1e-3).all()
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-4)
    assert s.point_parts.min() >= 0 and s.point_parts.max() < len(s.program.parts)
    # a point labelled leg_k lies inside leg_k's own extrusion box (cuts only remove material)
    for part_index in np.unique(s.point_parts)[:5]:
        part = s.program.parts[part_index]
        box_lo, box_hi = program.bounding_box(program.Program(category, (part,)))
        pts = s.points[s.point_parts == part_index]
        assert (pts >= np.array(box_lo) - 0.5).all() and (pts <= np.array(box_hi) + 0.5).all(), part.name


@pytest.mark.parametrize("category", program.CATEGORIES)
def test_renders_have_masks_that_the_camera_explains(samples, category):
    s = samples[category]
    assert [v.camera["view"] for v in s.views] == ["frontal", "arbitrary"]
    for view in s.views:
        assert view.image.shape == (SIZE, SIZE, 3) and view.image.dtype == np.uint8
        assert 0.01 < view.mask.mean() < 0.9
        uv = renders.project(view.camera, s.part_mesh.mesh.vertices)
        ij = np.floor(uv).astype(int)
        assert ((ij >= 0) & (ij < SIZE)).all()  # the whole object is in the picture
        grown = cv2.dilate(view.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert grown[ij[:, 1], ij[:, 0]].mean() > 0.99
        assert {"materials", "background", "gain", "gamma", "key_light"} <= set(view.look)
    frontal = s.views[0].camera
    assert 25.0 <= frontal["azimuth_deg"] <= 45.0 and 15.0 <= frontal["elevation_deg"] <= 30.0


def test_a_sample_is_a_function_of_category_and_seed(samples):
    s = samples["table"]
    again = sample.generate("table", s.seed, views=2, size=SIZE, points=2000)
    assert program.dumps(again.program) == program.dumps(s.program)
    assert np.array_equal(again.points, s.points) and np.array_equal(again.point_parts, s.point_parts)
    for a, b in zip(again.views, s.views):
        assert a.camera == b.camera and a.look == b.look
        assert np.array_equal(a.mask, b.mask)
        assert np.abs(a.image.astype(int) - b.image.astype(int)).mean() < 1.0


def test_a_failed_draw_is_replaced_from_a_derived_seed(monkeypatch):
    real = kernel.build
    calls = []

    def failing_once(prog):
        calls.append(prog)
        if len(calls) == 1:
            raise kernel.KernelError("parts[0]", "made to fail")
        return real(prog)

    monkeypatch.setattr(kernel, "build", failing_once)
    attempt, style, prog, part_mesh, rejected = sample.valid_object("chair", 99)
    assert attempt == 1 and len(rejected) == 1 and "made to fail" in rejected[0]
    assert program.dumps(prog) == program.dumps(sample.draw_program("chair", sample.derived_seed(99, 1))[1])

    def failing(prog):
        raise kernel.KernelError("object", "never")

    monkeypatch.setattr(kernel, "build", failing)
    with pytest.raises(sample.GenerationError, match="no valid object in %d attempts" % sample.MAX_ATTEMPTS):
        sample.valid_object("chair", 99)


def test_write_puts_a_complete_sample_in_place_or_nothing(samples, tmp_path):
    s = samples["storagefurniture"]
    target = tmp_path / "one"
    summary = sample.write(s, str(target))
    names = set(os.listdir(target))
    assert {"program.img2cad.json", "structure.txt", "mesh.npz", "points.npz", "sample.json",
            "view_00.jpg", "view_00_mask.png", "view_00.json", "view_01.jpg", "view_01_mask.png", "view_01.json"} == names
    assert json.loads((target / "sample.json").read_text()) == json.loads(json.dumps(summary))
    assert program.dumps(program.load(str(target / "program.img2cad.json"))) == program.dumps(s.program)
    with np.load(target / "points.npz") as z:
        vocabulary = list(z["vocabulary"])
        labels = [s.program.parts[i].label for i in z["part_ids"]]
        assert [vocabulary[i] for i in z["label_ids"]] == labels
    with np.load(target / "mesh.npz") as z:
        assert len(z["faces"]) == len(z["face_parts"]) == summary["triangles"]
    mask = cv2.imread(str(target / "view_00_mask.png"), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(mask >= 128, s.views[0].mask)
    with pytest.raises(OSError):
        sample.write(s, str(target))  # never over an existing sample
    assert sorted(os.listdir(tmp_path)) == ["one"]  # and no temp folder left behind
