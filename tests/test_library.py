"""The retrieval library: built from generated data without the held-out styles, saved and
loaded intact, its nearest program found by embedding, and a library of other image
features refused."""

import numpy as np
import pytest

from freecad_img2cad import program
from img2cad import library
from img2cad.data import dataset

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
        (prog, ident, similarity), *_ = lib.nearest(encoder.embed([library.framed(r)])[0], k=3)
        assert ident == r.id and similarity == pytest.approx(1.0, abs=1e-2)
        assert prog.metadata["candidate"] == {"source": "library", "id": r.id}


def test_a_library_of_other_features_or_no_file_is_a_clear_error(chairs, tmp_path):
    path = str(tmp_path / "lib.npz")
    library.build(dataset.records(chairs), ColourEncoder(), "chair").save(path)
    with pytest.raises(library.LibraryError, match="rebuild it"):
        library.load_checked(path, "efficientnet@ffffffffffffffff")
    with pytest.raises(library.LibraryError, match="no retrieval library"):
        library.load(str(tmp_path / "missing.npz"))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(library.LibraryError, match="unreadable"):
        library.load(str(tmp_path / "bad.npz"))


def test_the_build_command_refuses_mixed_categories(chairs, tmp_path, capsys):
    tables = generate_dataset(str(tmp_path / "table"), "table", 3, seed=1)
    assert run_cli(["library", "build", "--data", chairs, "--data", tables, "--out", str(tmp_path / "x.npz")]) == 1
    assert "one category" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()
