"""The retrieval library's metric learned from shapes: it ranks by the shape that the cosine
is fooled about, it is kept by the library file and refused when it does not fit, an untrained
one ranks as the cosine does, and `img2cad library metric` learns one from generated data."""

import numpy as np
import pytest

from img2cad import library, library_metric
from img2cad.data import dataset

from cli_runner import generate_dataset, run_cli
from test_library import ColourEncoder


def _unit(v):
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)


def _fooled_pairs(seed=0, n_lib=120, n_queries=150, dims=16, shape_dims=3, k=24):
    """Embeddings whose first `shape_dims` numbers are the shape and the rest loud noise (the
    look of the photo: its side, its background); CD is the distance of the shapes alone."""
    rng = np.random.default_rng(seed)
    noise = 3.0

    def embed(shape):
        return _unit(np.c_[shape, noise * rng.normal(size=(len(shape), dims - shape_dims))])

    lib_shapes = rng.normal(size=(n_lib, shape_dims))
    lib = embed(lib_shapes)
    query_shapes = rng.normal(size=(n_queries, shape_dims))
    z = np.concatenate([embed(query_shapes), embed(query_shapes)])  # two views of each object
    owner = np.r_[np.arange(n_queries), np.arange(n_queries)]
    view = np.r_[np.zeros(n_queries, int), np.ones(n_queries, int)]
    candidates = np.stack([rng.choice(n_lib, k, replace=False) for _ in range(n_queries)])
    cd = np.linalg.norm(query_shapes[:, None] - lib_shapes[candidates], axis=-1).astype(np.float32)
    return {"z": z, "owner": owner, "view": view, "candidates": candidates, "cd": cd}, lib


def test_a_learned_metric_ranks_by_the_shape_where_the_cosine_is_fooled_by_the_look():
    pairs, lib = _fooled_pairs()
    metric, report = library_metric.learn(pairs, lib, steps=400, seed=0, rank=8, tau=0.2)
    assert metric.shape == (8, lib.shape[1])
    assert report["val_objects"] == 45 and set(report["views"]) == {"0", "1"}
    for row in report["views"].values():
        assert row["cd_best_candidate"] <= row["cd_first_by_metric"] < 0.75 * row["cd_first_by_cosine"]
    again, _ = library_metric.learn(pairs, lib, steps=400, seed=0, rank=8, tau=0.2)
    assert np.array_equal(metric, again)  # the same seed, the same metric


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    return generate_dataset(str(tmp_path_factory.mktemp("metric") / "chair"), "chair", 10, seed=3)


def test_a_library_keeps_its_metric_and_refuses_one_that_does_not_fit(chairs, tmp_path):
    records = [r for r in dataset.records(chairs) if not dataset.is_heldout(r)]
    encoder = ColourEncoder()
    lib = library.build(records, encoder, "chair")
    query = encoder.embed([library.framed(records[1])])[0]
    cosine_order = [n.id for n in lib.nearest(query, k=len(lib))]
    lib.set_metric(np.eye(lib.embeddings.shape[1], dtype=np.float32))  # untrained: the cosine's order
    assert [n.id for n in lib.nearest(query, k=len(lib))] == cosine_order
    flipped = np.eye(lib.embeddings.shape[1], dtype=np.float32)[:2]
    lib.set_metric(flipped)
    path = str(tmp_path / "lib.npz")
    lib.save(path)
    loaded = library.load(path)
    assert np.array_equal(loaded.metric, flipped)
    assert [n.id for n in loaded.nearest(query, k=len(lib))] == [n.id for n in lib.nearest(query, k=len(lib))]
    with pytest.raises(ValueError, match="metric of shape"):
        lib.set_metric(np.eye(3, dtype=np.float32))
    z = dict(np.load(path))
    z["metric"] = np.eye(3, dtype=np.float32)
    np.savez(str(tmp_path / "bad-metric.npz"), **z)
    with pytest.raises(library.LibraryError, match="metric of shape"):
        library.load(str(tmp_path / "bad-metric.npz"))


def test_the_metric_command_learns_from_other_objects_seen_from_every_side(chairs, tmp_path, capsys):
    lib_path = str(tmp_path / "library-chair.npz")
    assert run_cli(["library", "build", "--data", chairs, "--split", "all", "--out", lib_path, "--threads", "1"]) == 0
    others = generate_dataset(str(tmp_path / "others"), "chair", 8, seed=4, views=2)
    out = str(tmp_path / "with-metric.npz")
    capsys.readouterr()
    assert run_cli(["library", "metric", "--library", lib_path, "--library-data", chairs, "--queries", others,
                    "--steps", "30", "--out", out, "--threads", "1"]) == 0
    assert "validation, CD of the first candidate" in capsys.readouterr().err
    lib = library.load(out)
    kept = [r for r in dataset.records(others) if not dataset.is_heldout(r)]
    meta = lib.meta["metric"]
    assert lib.metric.shape == (min(library_metric.RANK, lib.embeddings.shape[1]), lib.embeddings.shape[1])
    assert meta["queries"] == len(kept) and meta["query_views"] == 2 * len(kept) and set(meta["views"]) <= {"0", "1"}
    assert meta["command"].startswith("img2cad library metric --library ")
    assert library.load(lib_path).metric is None  # --out: the library itself is untouched
    # the library's own dataset as queries: every object is in the library, so none is left
    assert run_cli(["library", "metric", "--library", lib_path, "--library-data", chairs, "--queries", chairs,
                    "--out", str(tmp_path / "none.npz")]) == 1
    assert "no chair query objects outside the library" in capsys.readouterr().err
    assert not (tmp_path / "none.npz").exists()
