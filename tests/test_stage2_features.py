"""The TrAssembler on the frozen encoder's cached features (`--image-encoder efficientnet-lite0`):
training reads the cache and never runs the encoder, is reproducible for a seed and leaves the
held-out styles out; the weights sample valid programs from a photo with the encoder the caller
already has; a missing or stale cache, a CPU budget and weights of another encoder behave."""
import json
import os
import shutil

import numpy as np
import pytest
import torch

from cli_runner import run_cli as run
from freecad_img2cad import program, structure
from img2cad.data import dataset
from img2cad.features import cache, efficientnet
from img2cad.stage2 import weights
from img2cad.stage2.assembler import load_assembler

TINY = ["--category", "chair", "--variant", "nosem", "--row-depth", "1", "--global-depth", "1", "--batch", "2",
        "--threads", "1", "--image-encoder", "efficientnet-lite0"]


def train_command(data, out, *extra):
    return ["train", "assembler", "--data", str(data), "--out", str(out)] + TINY + list(extra)


@pytest.fixture(scope="module")
def chairs(feature_data):
    return feature_data / "data" / "chair"


@pytest.fixture(scope="module")
def trained(chairs, feature_data):
    """Two runs of the same seed, made while the encoder raises if anything builds or runs it."""
    runs = [feature_data / "stage2" / name for name in ("run", "again")]
    with pytest.MonkeyPatch.context() as patch:
        def never(*args, **kwargs):
            raise AssertionError("training ran the frozen encoder")

        patch.setattr(efficientnet.Encoder, "__init__", never)
        patch.setattr(efficientnet.Encoder, "_forward", never)
        for out in runs:
            assert run(train_command(chairs, out, "--steps", "3", "--val-every", "3")) == 0
    return [str(out / "assembler") for out in runs]


def test_training_reads_the_cache_records_the_encoder_and_repeats_for_a_seed(trained):
    first, again = (weights.load(stem) for stem in trained)
    config = first[0].config
    assert config.image_encoder == "efficientnet-lite0" and config.image_encoder_id == efficientnet.WEIGHTS_ID
    image_side = sorted({k.split(".")[1] for k in first[0].weights() if k.startswith("image.")})
    assert image_side == ["norm", "position16", "position32", "project16", "project32"]  # no frozen encoder
    a, b = first[0].weights(), again[0].weights()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_held_out_styles_never_reach_training(chairs, trained):
    records = dataset.records(str(chairs), "train")
    kept = [r for r in records if not dataset.is_heldout(r)]
    assert len(kept) == len(records) - 2
    meta = json.load(open(trained[0] + ".json"))["training"]
    assert meta["train_samples"] == len(kept) and meta["heldout_styles_excluded"] == ["bench", "bar_stool"]


def test_the_features_model_samples_valid_programs_with_the_callers_encoder(chairs, trained, monkeypatch):
    encoder = efficientnet.Encoder()
    assembler = load_assembler(trained[0], "chair", encoder=encoder)

    def second_copy(*args, **kwargs):
        raise AssertionError("the assembler loaded a second encoder")

    monkeypatch.setattr(efficientnet.Encoder, "__init__", second_copy)
    record = dataset.records(str(chairs), "val")[0]
    photo = np.ascontiguousarray(record.image(0)[:, 8:])  # not square: padded as the encoder's inputs are
    programs = assembler.sample(photo, structure.structure_of(record.program()), n=4, steps=4, build=False)
    assert programs
    for prog in programs:
        program.validate(prog)
        assert prog.metadata["models"]["assembler"] == assembler.meta["id"]


@pytest.mark.parametrize("fault, reason", [("missing", "no cached features"), ("stale", "stale features")])
def test_an_unusable_cache_is_an_error_naming_the_dataset_folder(chairs, tmp_path, capsys, fault, reason):
    copy = tmp_path / "chairs"
    shutil.copytree(chairs, copy)
    view = cache.path_of(dataset.records(str(copy), "train")[-1], 0)
    if fault == "missing":
        os.remove(view)
    else:
        arrays = dict(np.load(view))
        arrays["weights_id"] = np.array("other-weights@0123456789abcdef")
        np.savez(view, **arrays)
    assert run(train_command(copy, tmp_path / "run", "--steps", "1")) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: %s: the feature cache of this dataset is not usable" % copy)
    assert reason in err and "img2cad data features" in err


def test_a_cpu_budget_stops_training_and_is_recorded(chairs, tmp_path, capsys):
    out = tmp_path / "budget"
    assert run(train_command(chairs, out, "--steps", "100000", "--val-every", "100000", "--cpu-seconds", "0.5")) == 0
    assert "of training steps (the budget)" in capsys.readouterr().out
    meta = json.load(open(out / "assembler.json"))["training"]
    assert meta["cpu_seconds"] == 0.5
    assert 1 <= meta["best_step"] < 100000 and meta["best_cpu_seconds"] >= 0.5


def test_weights_trained_on_another_encoders_features_are_refused(trained, tmp_path, capsys):
    stem = str(tmp_path / "assembler")
    shutil.copy(trained[0] + ".safetensors", stem + ".safetensors")
    meta = json.load(open(trained[0] + ".json"))
    meta["model"]["image_encoder_id"] = "other-weights@0123456789abcdef"
    meta["config_hash"] = weights.config_hash(meta["model"], meta["standardiser"], meta["shift"])
    with open(stem + ".json", "w") as f:
        json.dump(meta, f)
    with pytest.raises(weights.WeightsError, match="trained on the features of encoder other-weights@0123456789abcdef"):
        load_assembler(stem, "chair")

    class OtherEncoder:
        id = "other-weights@0123456789abcdef"

    with pytest.raises(weights.WeightsError, match="not of other-weights@0123456789abcdef"):
        load_assembler(trained[0], "chair", encoder=OtherEncoder())


def test_evaluate_scores_the_features_model_on_a_style_selection(chairs, trained, tmp_path, capsys):
    report = tmp_path / "report.json"
    assert run(["evaluate", "assembler", "--data", str(chairs), "--category", "chair", "--weights", trained[0],
                "--split", "val", "--styles", "training", "--steps", "2", "--out", str(report)]) == 0
    assert "chair val training styles (nosem, guidance on" in capsys.readouterr().out
    r = json.load(open(report))
    assert r["image_encoder"] == "efficientnet-lite0" and r["styles"] == "training" and r["objects"] == 1
    assert run(["evaluate", "assembler", "--data", str(chairs), "--category", "chair", "--weights", trained[0],
                "--split", "val", "--styles", "heldout"]) == 1
    assert "no val objects of category chair in the heldout styles" in capsys.readouterr().err
