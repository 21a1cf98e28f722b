"""Metrics against hand-computed cases."""

import numpy as np
import pytest
import trimesh

from img2cad import metrics


def box(extents, centre=(0, 0, 0)):
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


def test_chamfer_of_point_sets_is_the_sum_of_both_directions():
    a = np.array([[0.0, 0, 0]])
    b = np.array([[3.0, 4, 0]])
    assert metrics.chamfer_points(a, b) == pytest.approx(10.0)
    assert metrics.chamfer_points(a, b, squared=True) == pytest.approx(50.0)


def test_a_grid_shifted_along_its_normal_gives_twice_the_shift():
    u, v = np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 1, 30))
    grid = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)
    shifted = grid + [0, 0, 0.01]
    assert metrics.chamfer_points(grid, shifted) == pytest.approx(0.02, rel=1e-9)


def test_identical_meshes_sit_at_the_sampling_floor():
    mesh = box((400, 500, 900))
    cd = metrics.chamfer_paper(mesh, mesh.copy())
    assert 0 < cd < 0.08  # 2048 independent samples of the same surface: ~0.06


def test_paper_chamfer_ignores_translation_and_scale_but_not_shape():
    mesh = box((400, 500, 900))
    moved = box((800, 1000, 1800), centre=(1000, -50, 30))
    other = box((900, 500, 100))
    floor = metrics.chamfer_paper(mesh, mesh.copy())
    assert metrics.chamfer_paper(mesh, moved) == pytest.approx(floor, abs=0.02)
    assert metrics.chamfer_paper(mesh, other) > 5 * floor


def test_cadrecode_chamfer_grows_with_a_shift():
    mesh = box((1, 1, 1), centre=(0.5, 0.5, 0.5))
    near = metrics.chamfer_cadrecode(mesh, mesh.copy())
    far = metrics.chamfer_cadrecode(box((1, 1, 1), centre=(0.6, 0.5, 0.5)), mesh)
    assert near < 0.5 and far > 2.0


def test_mirror_symmetric_shape_has_near_zero_sym_chamfer():
    sym = box((400, 500, 900))
    lshape = trimesh.util.concatenate([box((400, 100, 100)), box((100, 100, 600), centre=(150, 0, 350))])
    floor = metrics.sym_chamfer(sym)
    assert floor < 0.08
    assert metrics.sym_chamfer(lshape) > 3 * floor


def test_disjoint_boxes_are_two_components_touching_boxes_one():
    apart = trimesh.util.concatenate([box((1, 1, 1)), box((1, 1, 1), centre=(3, 0, 0))])
    touching = trimesh.util.concatenate([box((1, 1, 1)), box((1, 1, 1), centre=(1, 0, 0))])
    assert metrics.connected_components(apart) == 2
    assert metrics.connected_components(touching) == 1


def test_segmentation_scores_of_a_perfect_and_a_swapped_labelling():
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=float)
    labels = np.array([0, 0, 1, 1])
    assert metrics.segmentation_scores(pts, labels, pts, labels, 3) == (1.0, 1.0)
    acc, miou = metrics.segmentation_scores(pts, labels, pts, np.array([0, 1, 1, 1]), 2)
    assert acc == 0.75
    assert miou == pytest.approx((0.5 + 2 / 3) / 2)
