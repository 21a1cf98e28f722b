"""The official Img2CAD layout read into dataset.Record, on a tiny dataset written in that layout."""

import os

import numpy as np
import pytest
from PIL import Image

from freecad_img2cad import program
from img2cad import deepcad_h5, kernel, meshes
from img2cad.data import official, sample
from img2cad.data.dataset import DatasetError

CODES = {"rotational": "1", "reflection": "2", "none": "3"}


def write_layout(root, category_folder, items, splits):
    """items: id -> program; splits: name -> ids. Renders are RGBA PNGs with a transparent background."""
    for identifier, prog in items.items():
        folder = root / "raw_annotated" / category_folder / identifier
        folder.mkdir(parents=True)
        deepcad_h5.write(prog, str(folder / "cad.h5"))
        meshes.write_obj(meshes.tessellate(kernel.build(prog)), str(folder / "raw.obj"))
        (root / "blender_renderings").mkdir(exist_ok=True)
        rgba = np.zeros((40, 40, 4), np.uint8)
        rgba[10:30, 12:28] = (120, 80, 40, 255)
        Image.fromarray(rgba).save(root / "blender_renderings" / (identifier + ".png"))
        (root / "sym_labels").mkdir(exist_ok=True)
        (root / "sym_labels" / (identifier + ".txt")).write_text(CODES[prog.symmetry.type] + "\n")
    (root / "splits").mkdir()
    for name, ids in splits.items():
        (root / "splits" / ("%s_%s_ids.txt" % (category_folder.lower(), name))).write_text("".join(i + "\n" for i in ids))


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    root = tmp_path_factory.mktemp("official")
    items = {}
    for seed in range(40):  # one object of each symmetry kind
        style, prog = sample.draw_program("table", seed)
        if prog.symmetry.type not in {p.symmetry.type for p in items.values()}:
            items["%05d" % (1000 + seed)] = prog
        if len(items) == 3:
            break
    ids = sorted(items)
    write_layout(root, "Table", items, {"train": ids[:2], "test": ids[2:]})
    return root, items


def test_records_follow_the_split_files(layout):
    root, items = layout
    ids = sorted(items)
    assert [r.id for r in official.records(str(root), "table")] == ids
    assert [r.id for r in official.records(str(root), "table", "train")] == ids[:2]
    test = official.records(str(root), "table", "test")
    assert [(r.id, r.split, r.style) for r in test] == [(ids[2], "test", "official")]


def test_a_record_gives_the_program_mesh_render_mask_and_symmetry(layout):
    root, items = layout
    for r in official.records(str(root), "table"):
        original = items[r.id]
        prog = r.program()
        assert {p.name for p in prog.parts} == {p.name for p in original.parts}
        lo, hi = program.bounding_box(prog)
        lo0, hi0 = program.bounding_box(original)
        assert np.allclose(lo, lo0, atol=1e-3) and np.allclose(hi, hi0, atol=1e-3)
        assert r.symmetry == original.symmetry.type
        assert r.structure().startswith("@category table")
        mesh, face_parts = r.mesh()
        assert face_parts is None and np.allclose(mesh.bounds, [lo0, hi0], atol=0.5)
        image, mask = r.image(), r.mask()
        assert image.shape == (40, 40, 3) and tuple(image[0, 0]) == (255, 255, 255)  # transparent -> white
        assert mask.sum() == 20 * 16 and mask[20, 20]
        assert r.points() is None and r.camera() is None


def test_storage_is_found_under_its_official_names(tmp_path):
    style, prog = sample.draw_program("storagefurniture", 5)
    write_layout(tmp_path, "StorageFurniture", {"a1": prog}, {"train": ["a1"], "test": []})
    (r,) = official.records(str(tmp_path), "storagefurniture")
    assert r.category == "storagefurniture" and r.program().category == "storagefurniture"


@pytest.mark.parametrize("damage,message", [
    ("cad", "cad.h5: missing (object 01000 is listed in the train split)"),
    ("sym", "symmetry label must be 1 (rotational), 2 (reflection) or 3 (none), got '7'"),
    ("split", "chair_test_ids.txt: missing split file"),
])
def test_a_broken_layout_names_the_file_and_the_problem(tmp_path, damage, message):
    style, prog = sample.draw_program("chair", 3)
    write_layout(tmp_path, "chair", {"01000": prog}, {"train": ["01000"], "test": []})
    if damage == "cad":
        os.unlink(tmp_path / "raw_annotated" / "chair" / "01000" / "cad.h5")
    elif damage == "sym":
        (tmp_path / "sym_labels" / "01000.txt").write_text("7\n")
    else:
        os.unlink(tmp_path / "splits" / "chair_test_ids.txt")
    with pytest.raises(DatasetError, match=message.replace("(", r"\(").replace(")", r"\)")):
        official.records(str(tmp_path), "chair")


def test_unknown_categories_and_splits_are_refused(layout):
    root, _ = layout
    with pytest.raises(DatasetError, match="only the splits train and test, not 'val'"):
        official.records(str(root), "table", "val")
    with pytest.raises(DatasetError, match="no folder for category chair"):
        official.records(str(root), "chair")
