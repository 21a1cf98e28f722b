"""The retrieval library: built from generated data without the held-out styles, saved and
loaded intact, its nearest program found by embedding and by silhouette, and a library of
other image features or another silhouette bank refused."""

import numpy as np
import pytest

from freecad_img2cad import program
from img2cad import library
from img2cad.data import dataset
from img2cad.fit import bank, raster, viewpoint
from img2cad.server import camera

from cli_runner import generate_dataset, run_cli


class ColourEncoder:
    """A stand-in for the frozen encoder: the embedding is the image's mean colour and its
    2 x 2 grid of mean brightness, so different renders embed differently."""

    id = "colour@0000000000000000"

    def embed(self, images):
        out = []
        for im in images:
            im = np.asarray(im, np.float32) / 255.0
            h, w = im.shape[:2]
            grid = [im[y:y + h // 2, x:x + w // 2].mean() for y in (0, h // 2) for x in (0, w // 2)]
            out.append(np.r_[im.mean(axis=(0, 1)), grid])
        v = np.array(out)
        return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    return generate_dataset(str(tmp_path_factory.mktemp("lib") / "chair"), "chair", 12, seed=3)


def test_a_library_keeps_every_program_but_the_held_out_styles(chairs, tmp_path):
    records = dataset.records(chairs)
    lib = library.build(records, ColourEncoder(), "chair")
    kept = [r for r in records if not dataset.is_heldout(r)]
    assert lib.ids == [r.id for r in kept] and 0 < len(kept) < len(records)
    assert not set(lib.styles) & set(dataset.HELDOUT_STYLES["chair"])
    path = str(tmp_path / "library-chair.npz")
    lib.save(path)
    loaded = library.load_checked(path, ColourEncoder.id)
    assert loaded.ids == lib.ids
    for i, r in enumerate(kept):
        assert program.to_dict(loaded.program(i))["parts"] == program.to_dict(r.program())["parts"]


def test_the_nearest_program_of_a_library_view_is_its_own(chairs):
    records = [r for r in dataset.records(chairs) if not dataset.is_heldout(r)]
    encoder = ColourEncoder()
    lib = library.build(records, encoder, "chair")
    for r in records[:4]:
        nearest, *_ = lib.nearest(encoder.embed([library.framed(r)])[0], k=3)
        assert nearest.id == r.id and nearest.similarity == pytest.approx(1.0, abs=1e-2) and nearest.view is None
        assert nearest.program.metadata["candidate"] == {"source": "library", "id": r.id}


def test_the_silhouette_finds_the_program_whose_outline_the_mask_has(chairs):
    """A blank embedding ties every program; the mask of one program's view then picks it,
    with a bank view near the one it was drawn from."""
    records = [r for r in dataset.records(chairs) if not dataset.is_heldout(r)]
    lib = library.build(records, ColourEncoder(), "chair")
    blank = np.zeros(lib.mean.shape, np.float32) + lib.mean
    for r in records[:4]:
        azimuth = 40.0
        mask = raster.rasterize(raster.Scene.of(r.program()), _look(r.program(), azimuth), 128)
        nearest, *_ = lib.nearest(blank, k=2, mask=mask)
        assert nearest.id == r.id
        assert abs((nearest.view[0] - azimuth + 180) % 360 - 180) <= 40 or \
            abs((nearest.view[0] - azimuth) % 360 - 180) <= 40  # a mirror-symmetric object looks the same from behind


def _look(prog, azimuth):
    scene = raster.Scene.of(prog)
    centre, radius = camera.sphere(scene.vertices)
    return viewpoint.look(centre, radius, viewpoint.start(azimuth, 22.0), 128)


def test_a_library_of_other_features_or_no_file_is_a_clear_error(chairs, tmp_path):
    path = str(tmp_path / "lib.npz")
    library.build(dataset.records(chairs), ColourEncoder(), "chair").save(path)
    with pytest.raises(library.LibraryError, match="rebuild it"):
        library.load_checked(path, "efficientnet@ffffffffffffffff")
    with pytest.raises(library.LibraryError, match="no retrieval library"):
        library.load(str(tmp_path / "missing.npz"))
    z = dict(np.load(path))
    z["silhouettes_shape"] = z["silhouettes_shape"] - (0, 1, 0)
    np.savez(str(tmp_path / "other-bank.npz"), **z)
    with pytest.raises(library.LibraryError, match="another bank"):
        library.load(str(tmp_path / "other-bank.npz"))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(library.LibraryError, match="unreadable"):
        library.load(str(tmp_path / "bad.npz"))


def test_the_build_command_refuses_mixed_categories(chairs, tmp_path, capsys):
    tables = generate_dataset(str(tmp_path / "table"), "table", 3, seed=1)
    assert run_cli(["library", "build", "--data", chairs, "--data", tables, "--out", str(tmp_path / "x.npz")]) == 1
    assert "one category" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_the_silhouette_compare_ignores_where_and_how_large_the_object_is_in_the_photo():
    """The photo's crop and zoom are unknown: the same outline, moved and scaled, matches
    itself (IoU near 1), and a different aspect ratio does not."""
    tall = np.zeros((200, 200), bool)
    tall[20:180, 60:120] = True
    moved = np.zeros((300, 300), bool)
    moved[150:230, 10:40] = True  # half the size, elsewhere
    wide = np.zeros((200, 200), bool)
    wide[60:120, 20:180] = True
    packed = np.packbits(bank.normalised(tall).ravel())[None, None]
    assert bank.ious(packed, moved)[0, 0] > 0.9
    assert bank.ious(packed, wide)[0, 0] < 0.5
    assert not bank.normalised(np.zeros((10, 10), bool)).any()


def test_a_library_larger_than_one_chunk_ranks_by_each_silhouettes_own_iou():
    """Thousands of programs are compared in chunks of 64-bit words: every program's IoU is
    still its own (the chunk borders and the precomputed counts change nothing)."""
    rng = np.random.default_rng(0)
    masks = rng.random((bank.CHUNK + 7, 2, bank.SIDE, bank.SIDE)) < rng.random((bank.CHUNK + 7, 2, 1, 1))
    packed = np.packbits(masks.reshape(len(masks), 2, -1), axis=2)
    photo = np.zeros((bank.SIDE, bank.SIDE), bool)
    photo[5:40, 10:30] = True
    query = bank.normalised(photo)
    inter = (masks & query).sum(axis=(2, 3))
    union = (masks | query).sum(axis=(2, 3))
    expected = inter / np.maximum(union, 1)
    assert np.allclose(bank.ious(packed, photo), expected)
    assert np.allclose(bank.ious(packed, photo, bank.counts(packed)), expected)


def test_a_library_is_built_from_the_finished_samples_of_a_dataset_still_being_made_in_shards(tmp_path):
    """Shard 1 of 2 done, no manifest yet: `--finished` takes the samples made so far."""
    root = str(tmp_path / "chair")
    assert run_cli(["data", "generate", "--category", "chair", "-n", "4", "--seed", "5", "--views", "1",
                    "--size", "64", "--styles", "training", "--shard", "1/2", "--out", root]) == 0
    with pytest.raises(dataset.DatasetError, match="manifest"):
        dataset.records(root)
    finished = dataset.records(root, finished=True)
    assert [r.id for r in finished] == [dataset.sample_id("chair", 5, i) for i in (0, 2)]
    assert [r.split for r in finished] == [dataset.split_of(r.id) for r in finished]
    out = str(tmp_path / "lib.npz")
    assert run_cli(["library", "build", "--data", root, "--split", "all", "--out", out]) == 1
    assert run_cli(["library", "build", "--data", root, "--split", "all", "--finished", "--out", out]) == 0
    built = library.load(out)
    assert built.ids == [r.id for r in finished]
    assert built.meta["command"].endswith("--finished")


def test_a_grown_library_keeps_the_embedding_space_and_metric_of_its_basis(chairs):
    """`--basis`: a library built from more data ranks the programs they share exactly as the
    old one did (same PCA space, same learned metric); without it, its own PCA is fitted."""
    records = [r for r in dataset.records(chairs) if not dataset.is_heldout(r)]
    encoder = ColourEncoder()
    small = library.build(records[:5], encoder, "chair")
    small.set_metric(np.random.default_rng(0).normal(size=(3, small.embeddings.shape[1])))
    small.meta["metric"] = {"seed": 0}
    grown = library.build(records, encoder, "chair", basis=small)
    assert len(grown) > len(small)
    assert np.array_equal(grown.mean, small.mean) and np.array_equal(grown.axes, small.axes)
    assert np.array_equal(grown.metric, small.metric) and grown.meta["metric"] == {"seed": 0}
    query = small.project(encoder.embed([library.framed(records[-1])]))[0]
    shared = [grown.ids.index(i) for i in small.ids]
    assert np.allclose(grown.similarity(query)[shared], small.similarity(query))
    assert library.build(records, encoder, "chair").metric is None


def test_a_basis_of_another_category_or_none_at_all_is_refused(chairs, tmp_path, capsys):
    from img2cad.features.efficientnet import Encoder

    tables = library.build([r for r in dataset.records(chairs) if not dataset.is_heldout(r)], ColourEncoder(), "chair")
    tables.category, tables.encoder_id = "table", Encoder(threads=1).id
    basis = str(tmp_path / "library-table.npz")
    tables.save(basis)
    out = tmp_path / "grown.npz"
    assert run_cli(["library", "build", "--data", chairs, "--basis", basis, "--out", str(out)]) == 1
    assert "a table library, not chair" in capsys.readouterr().err
    assert run_cli(["library", "build", "--data", chairs, "--basis", str(tmp_path / "none.npz"), "--out", str(out)]) == 1
    assert "no retrieval library" in capsys.readouterr().err
    assert not out.exists()


def test_a_program_is_as_near_as_its_nearest_view(tmp_path):
    """--views all: a photo that looks like one program's second view finds that program, through
    a save and a load, with the metric as without it; the frontal-only library has no such rows."""
    root = generate_dataset(str(tmp_path / "chair"), "chair", 6, seed=4, views=2)
    records = [r for r in dataset.records(root) if not dataset.is_heldout(r)]
    encoder = ColourEncoder()
    lib = library.build(records, encoder, "chair", views="all")
    assert lib.view_owners.tolist() == list(range(len(records))) and lib.meta["other_views"] == len(records)
    assert library.build(records, encoder, "chair").view_embeddings is None
    path = str(tmp_path / "library-chair.npz")
    lib.save(path)
    loaded = library.load(path)
    assert np.array_equal(loaded.view_owners, lib.view_owners)
    side = [encoder.embed([library.framed(r, 1)])[0] for r in records]
    for k, vector in enumerate(side):
        assert loaded.nearest(vector, k=1)[0].id == records[k].id
        z = loaded.project(vector[None])[0]
        assert loaded.similarity(z)[k] == pytest.approx(1.0, abs=1e-2)  # the cosine of the view itself
    loaded.set_metric(np.eye(loaded.embeddings.shape[1])[:3])
    for k, vector in enumerate(side):
        z = loaded.project(vector[None])[0]
        assert loaded.similarity(z)[k] == pytest.approx(0.0, abs=1e-3)  # its own view: distance zero


def test_the_build_command_embeds_every_view_and_grows_in_its_basis(tmp_path):
    root = generate_dataset(str(tmp_path / "chair"), "chair", 4, seed=6, views=2)
    first, grown = str(tmp_path / "first.npz"), str(tmp_path / "grown.npz")
    assert run_cli(["library", "build", "--data", root, "--split", "all", "--views", "all", "--out", first]) == 0
    lib = library.load(first)
    assert len(lib.view_owners) == len(lib) and lib.meta["command"].endswith("--views all")
    assert run_cli(["library", "build", "--data", root, "--split", "all", "--basis", first, "--out", grown]) == 0
    again = library.load(grown)
    assert np.array_equal(again.axes, lib.axes) and again.view_embeddings is None
    assert np.allclose(again.embeddings.astype(np.float32), lib.embeddings.astype(np.float32))
    assert again.meta["command"].endswith("--basis %s" % first)
