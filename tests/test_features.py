"""The frozen EfficientNet-Lite0 encoder (golden outputs, strict loading, frozen state) and the
feature cache of `img2cad data features` (written, reused, invalidated, clear errors).

The golden numbers were recorded once with `.venv/bin/python tests/test_features.py`; rerun
that only when a change of the outputs is intended, and say why in the commit.
"""

import json
import os
import shutil

import numpy as np
import pytest

from img2cad import cli
from img2cad.features import cache, efficientnet
from img2cad.weightfiles import WeightsError

GOLDEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "efficientnet_lite0_golden.json")
GOLDEN_IMAGES = ((224, 0), (96, 90), (320, 170))  # (side, shift): one per resize path (none, bicubic, area)
SAMPLES = 16


def synthetic(side, shift):
    """A colourful test image from integer arithmetic only, identical on every machine."""
    y, x = np.mgrid[:side, :side]
    r = (x * 5 + y * 3 + shift) % 256
    g = ((x * 8 // side + y * 8 // side) % 2) * 180 + 40
    b = ((x - side // 2) ** 2 + (y - side // 2) ** 2) * 255 // (2 * (side // 2) ** 2)
    return np.stack([r, g, b], -1).astype(np.uint8)


def golden_numbers(encoder):
    """For each golden image: SAMPLES values spread through each output, and the ImageNet top 5."""
    images = [synthetic(side, shift) for side, shift in GOLDEN_IMAGES]
    out, logits = encoder.encode(images), encoder.classify(images)
    rows = []
    for i, (side, shift) in enumerate(GOLDEN_IMAGES):
        row = {"side": side, "shift": shift, "top5": np.argsort(-logits[i])[:5].tolist()}
        for name in cache.ARRAYS:
            flat = out[name][i].ravel()
            row[name] = flat[::flat.size // SAMPLES][:SAMPLES].tolist()
        rows.append(row)
    return {"weights_id": encoder.id, "images": rows}


@pytest.fixture(scope="module")
def encoder():
    import torch

    torch.set_num_threads(1)
    return efficientnet.Encoder()


def test_outputs_match_the_golden_numbers(encoder):
    with open(GOLDEN) as f:
        golden = json.load(f)
    got = golden_numbers(encoder)
    assert got["weights_id"] == golden["weights_id"] == efficientnet.WEIGHTS_ID
    for have, want in zip(got["images"], golden["images"]):
        assert have["top5"][0] == want["top5"][0] and set(have["top5"]) == set(want["top5"])
        for name in cache.ARRAYS:
            want_values = np.array(want[name])
            np.testing.assert_allclose(have[name], want_values, rtol=1e-4, atol=1e-4 * np.abs(want_values).max(),
                                       err_msg="%s of the %d px image" % (name, have["side"]))


def test_shapes_and_the_normalised_embedding(encoder):
    images = [synthetic(64, 0), synthetic(512, 7)]
    maps = encoder.feature_maps(images)
    assert tuple(maps["s16"].shape) == (2, 112, 14, 14) and tuple(maps["s32"].shape) == (2, 320, 7, 7)
    embedding = encoder.embed(images)
    assert embedding.shape == (2, 1280) and embedding.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(embedding, axis=1), 1.0, rtol=1e-5)
    assert not np.allclose(embedding[0], embedding[1])
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        encoder.embed([np.zeros((32, 32), np.uint8)])


def test_loading_is_strict_and_checks_the_file(tmp_path):
    state = efficientnet.read_weights(efficientnet.weights_path())
    efficientnet.build(state)
    missing = dict(state)
    missing.pop("_blocks.3._depthwise_conv.weight")
    with pytest.raises(RuntimeError, match="Missing key"):
        efficientnet.build(missing)
    with pytest.raises(RuntimeError, match="Unexpected key"):
        efficientnet.build(dict(state, **{"_blocks.0._se_reduce.weight": state["_bn0.weight"]}))
    other = tmp_path / efficientnet.WEIGHTS_FILE
    other.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match="is not the EfficientNet-Lite0 checkpoint"):
        efficientnet.read_weights(str(other))


def test_the_encoder_is_frozen(encoder):
    params = list(encoder.net.parameters())
    assert params and not any(p.requires_grad for p in params) and not encoder.net.training
    before = {k: v.clone() for k, v in encoder.net.state_dict().items()}
    encoder.embed([synthetic(224, 3)])
    assert all((v == before[k]).all() for k, v in encoder.net.state_dict().items())


# ----------------------------------------------------------------------------- the cache


def run(*argv):
    args = cli.parser().parse_args(list(argv))
    return args.run(args)


class Counting:
    """An encoder stand-in that counts forward passes, optionally claiming other weights."""

    def __init__(self, inner, weights_id=None):
        self.inner, self.id, self.calls = inner, weights_id or inner.id, 0

    def encode(self, images):
        self.calls += 1
        return self.inner.encode(images)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("chairs"))
    assert run("data", "generate", "--category", "chair", "-n", "3", "--seed", "1", "--views", "1", "--size", "64",
               "--out", root) == 0
    return root


@pytest.fixture
def data(made, tmp_path):
    """A fresh copy of the small dataset, so each test starts without a cache."""
    return shutil.copytree(made, str(tmp_path / "data"))


def test_the_command_caches_every_view_then_keeps_it(data, encoder, capsys):
    from img2cad.data import dataset

    assert run("data", "features", "--data", data) == 0
    assert "3 views by %s (3 made now)" % efficientnet.WEIGHTS_ID in capsys.readouterr().out
    records = dataset.records(data)
    for r in records:
        path = cache.path_of(r, 0)
        assert path == os.path.join(data, r.id, "view_00.features.npz")
        got = cache.load(r, 0)
        assert {k: (v.dtype, v.shape) for k, v in got.items()} == {
            "s16": (np.float16, (112, 14, 14)), "s32": (np.float16, (320, 7, 7)), "embedding": (np.float16, (1280,))}
        fresh = encoder.encode([r.image(0)])
        for name in cache.ARRAYS:
            np.testing.assert_allclose(got[name], fresh[name][0], rtol=2e-3, atol=2e-3 * np.abs(fresh[name]).max())
    stamps = {r.id: os.stat(cache.path_of(r, 0)).st_mtime_ns for r in records}
    assert run("data", "features", "--data", data) == 0
    assert "(0 made now)" in capsys.readouterr().out
    assert stamps == {r.id: os.stat(cache.path_of(r, 0)).st_mtime_ns for r in records}
    counting = Counting(encoder)
    cache.ensure(records, counting)
    assert counting.calls == 0
    assert not [n for r in records for n in os.listdir(os.path.dirname(r.images[0])) if n.startswith(".")]


def test_other_weights_make_the_cache_stale(data, encoder):
    from img2cad.data import dataset

    records = dataset.records(data)
    cache.ensure(records, encoder)
    other = Counting(encoder, "other-weights@0123456789abcdef")
    cache.ensure(records, other)
    assert other.calls == -(-len(records) // cache.BATCH)  # batches of BATCH views
    with pytest.raises(cache.CacheError, match="stale features made by encoder other-weights@0123456789abcdef") as e:
        cache.load(records[0], 0)
    assert e.value.path == cache.path_of(records[0], 0)
    assert cache.load(records[0], 0, weights_id=other.id)["embedding"].shape == (1280,)
    again = Counting(encoder)
    cache.ensure(records, again)
    assert again.calls == other.calls and cache.load(records[0], 0)["s16"].shape == (112, 14, 14)


def test_missing_or_broken_files_are_named(data, encoder):
    from img2cad.data import dataset

    records = dataset.records(data)
    with pytest.raises(cache.CacheError, match="no cached features") as e:
        cache.load(records[1], 0)
    assert e.value.path == cache.path_of(records[1], 0) and "view_00.features.npz" in str(e.value)
    cache.ensure(records, encoder)
    with open(cache.path_of(records[1], 0), "wb") as f:
        f.write(b"half a file")
    with pytest.raises(cache.CacheError, match="unreadable features file"):
        cache.load(records[1], 0)
    assert [(r.id, views) for r, views in cache.pending(records, encoder.id)] == [(records[1].id, [0])]


def test_a_bad_view_or_folder_gives_one_line_and_a_failing_exit(data, tmp_path, capsys):
    from img2cad.data import dataset

    records = dataset.records(data)
    with open(records[2].images[0], "wb") as f:
        f.write(b"not a jpeg")
    assert run("data", "features", "--data", data) == 1
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(errors) == 2 and records[2].images[0] in errors[0] and "1 of 3 views failed" in errors[1]
    assert os.path.exists(cache.path_of(records[0], 0)) and not os.path.exists(cache.path_of(records[2], 0))
    for bad in (str(tmp_path / "absent"), str(tmp_path)):
        assert run("data", "features", "--data", bad) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: ") and "manifest.json" in err


if __name__ == "__main__":
    import torch

    torch.set_num_threads(1)
    os.makedirs(os.path.dirname(GOLDEN), exist_ok=True)
    with open(GOLDEN, "w") as f:
        json.dump(golden_numbers(efficientnet.Encoder()), f, indent=1)
        f.write("\n")
    print("wrote", GOLDEN)
