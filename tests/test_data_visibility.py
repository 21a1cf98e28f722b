"""Part visibility: which parts a view shows, from a z-buffer of the object's own triangles."""

import numpy as np

from cli_runner import generate_dataset
from img2cad.data import dataset, renders, visibility


def _square(x0, x1, y, z0, z1):
    """Two triangles of an axis-aligned square facing -y at depth y."""
    v = np.array([(x0, y, z0), (x1, y, z0), (x1, y, z1), (x0, y, z1)], float)
    return v, np.array([(0, 1, 2), (0, 2, 3)])


def _camera(y=-2000.0, size=64):
    """A camera on the y axis looking at the origin (from the front for negative y)."""
    pose = {"azimuth_deg": 0.0, "elevation_deg": 0.0, "fov_deg": 40.0, "distance_mm": abs(y),
            "position": np.array((0.0, y, 0.0)), "focal_point": np.zeros(3)}
    return renders.camera_dict(pose, size, frontal=True)


def test_a_part_behind_another_shows_no_pixels_and_the_front_one_its_area():
    front_v, front_f = _square(-200, 200, -100, -200, 200)
    back_v, back_f = _square(-150, 150, 100, -150, 150)  # smaller and farther: fully covered
    side_v, side_f = _square(300, 500, 100, -100, 100)  # off to the side: seen
    vertices = np.concatenate([front_v, back_v, side_v])
    faces = np.concatenate([front_f, back_f + 4, side_f + 8])
    parts = np.repeat([0, 1, 2], 2)
    camera = _camera()
    pixels = visibility.part_pixels(vertices, faces, parts, 3, camera)
    assert pixels[1] == 0 and pixels[2] > 0
    corners = renders.project(camera, front_v)
    area = np.ptp(corners[:, 0]) * np.ptp(corners[:, 1])
    assert abs(pixels[0] - area) < 0.1 * area
    # seen from behind, the back square is in front
    assert visibility.part_pixels(vertices, faces, parts, 3, _camera(y=2000.0))[1] > 0


def test_the_part_map_matches_the_rendered_silhouette_and_names_hidden_parts(tmp_path):
    generate_dataset(str(tmp_path / "d"), "storagefurniture", 3, seed=5, views=2, size=64)
    overlaps = []
    for record in dataset.records(str(tmp_path / "d")):
        for view in (0, 1):
            with np.load(record.mesh_path) as z:
                names = list(z["part_names"])
                drawn = visibility.part_map(z["vertices"], z["faces"], z["face_parts"], record.camera(view)) >= 0
            mask = record.mask(view)
            overlaps.append((drawn & mask).sum() / (drawn | mask).sum())
            hidden = visibility.hidden_parts(record, view)
            assert set(hidden) <= set(names) and len(hidden) < len(names)
    # 64 px: thin panels lose their anti-aliased edge pixels; a wrong camera would overlap ~0
    assert min(overlaps) > 0.6 and np.mean(overlaps) > 0.85
    assert visibility.hidden_parts(dataset.Record("x", "chair", "test", "", "none", "p.json"), 0) is None
