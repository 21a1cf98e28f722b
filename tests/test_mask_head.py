"""The object-mask head: the shipped weights find a plain object, bad weight files are named in
the error and pre-processing falls back to GrabCut, and `img2cad train mask` writes loadable
weights or refuses bad input with one line."""

import os
import shutil

import numpy as np
import pytest

from img2cad.features import efficientnet, mask_head
from img2cad.server import preprocess
from img2cad.weightfiles import WeightsError

from cli_runner import generate_dataset, run_cli


@pytest.fixture(scope="module")
def encoder():
    return efficientnet.Encoder()


def box_scene():
    """A dark cabinet-sized box on a light plain backdrop, and its true mask."""
    image = np.full((240, 320, 3), (228, 226, 220), np.uint8)
    image[50:210, 110:210] = (110, 70, 40)
    truth = np.zeros(image.shape[:2], bool)
    truth[50:210, 110:210] = True
    return image, truth


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_shipped_head_finds_a_box_on_a_plain_backdrop(encoder):
    head = mask_head.load(encoder=encoder)
    assert head.id.startswith("mask-head@")
    image, truth = box_scene()
    probability = head.predict(image)
    assert probability.shape == truth.shape and probability.dtype == np.float32
    assert iou(probability > 0.5, truth) > 0.8


def test_missing_and_corrupt_weights_name_the_file(tmp_path, encoder):
    with pytest.raises(WeightsError, match="nothing.safetensors"):
        mask_head.load(str(tmp_path / "nothing"), encoder=encoder)
    meta, tensors = mask_head.paths(mask_head.DEFAULT_STEM)
    shutil.copy(meta, tmp_path / "broken.json")
    (tmp_path / "broken.safetensors").write_bytes(b"not tensors")
    with pytest.raises(WeightsError, match="broken.safetensors"):
        mask_head.load(str(tmp_path / "broken"), encoder=encoder)


def test_preprocess_falls_back_to_grabcut_without_weights(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(mask_head, "DEFAULT_STEM", str(tmp_path / "absent"))
    assert preprocess.mask_head() is None
    assert "absent" in capsys.readouterr().err
    image, truth = box_scene()
    assert iou(preprocess.object_mask(image), truth) > 0.8


def test_train_two_steps_writes_loadable_weights(tmp_path, encoder):
    data = generate_dataset(str(tmp_path / "chairs"), "chair", 3, size=64)
    stem = str(tmp_path / "weights" / "head")
    assert run_cli(["train", "mask", "--data", data, "--out", stem, "--steps", "2", "--seed", "1"]) == 0
    head = mask_head.load(stem, encoder=encoder)
    assert head.meta["training"]["steps"] == 2 and head.meta["training"]["seed"] == 1
    assert head.predict(np.zeros((30, 40, 3), np.uint8)).shape == (30, 40)
    assert not [name for name in os.listdir(tmp_path / "weights") if name.endswith(".tmp")]


def test_train_refuses_a_folder_that_is_no_dataset(tmp_path, capsys):
    assert run_cli(["train", "mask", "--data", str(tmp_path), "--out", str(tmp_path / "w"), "--steps", "2"]) != 0
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "manifest.json" in err
    assert not os.path.exists(tmp_path / "w.json")
