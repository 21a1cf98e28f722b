"""The structure model on the frozen encoder's cached features (`--encoder efficientnet-lite0`):
training reads the cache and never runs the encoder, the weights round-trip and predict from a
photo through the same preprocessing the cache used, held-out styles stay out of training, and
a CPU-time budget stops a run."""
import json
import shutil

import numpy as np
import pytest
import torch

from cli_runner import run_cli as run
from freecad_img2cad import structure
from img2cad.data import dataset
from img2cad.features import cache, efficientnet
from img2cad.stage1 import predictor, tokens, train

TINY = ["--width", "32", "--layers", "1", "--ffn", "32", "--batch", "4"]
FEATURES = ["--encoder", "efficientnet-lite0"]


@pytest.fixture(scope="module")
def trained(feature_data):
    """Weights of the features kind, trained while the encoder raises if anything builds or runs it."""
    out = feature_data / "run"
    with pytest.MonkeyPatch.context() as patch:
        def never(*args, **kwargs):
            raise AssertionError("training ran the frozen encoder")

        patch.setattr(efficientnet.Encoder, "__init__", never)
        patch.setattr(efficientnet.Encoder, "_forward", never)
        assert run(["train", "structure", "--data", str(feature_data / "data"), "--out", str(out), "--steps", "6",
                    "--eval-every", "3"] + FEATURES + TINY) == 0
    return out


def test_training_reads_the_cache_and_records_how(trained):
    config = json.loads((trained / "structure-builtin.json").read_text())
    assert config["model"]["encoder"] == "efficientnet-lite0" and config["model"]["image_size"] == efficientnet.SIDE
    record = config["training"]
    assert record["feature_weights_id"] == efficientnet.WEIGHTS_ID
    assert "--encoder efficientnet-lite0 --size 224" in record["history"][0]["command"]
    assert record["heldout_styles_excluded"]["chair"] == list(dataset.HELDOUT_STYLES["chair"])


def test_held_out_styles_never_reach_training(feature_data, capfd):
    roots = train.dataset_roots([str(feature_data / "data")])
    vocab, image = tokens.Vocabulary(), dataset.Record.image
    everything = train.load_examples(roots, "train", vocab, image)
    kept = train.load_examples(roots, "train", vocab, image, styles="training")
    held = train.load_examples(roots, "train", vocab, image, styles="heldout")
    assert len(held.ids) == 3 and all(dataset.is_heldout(r) for r, _ in held.records)
    assert not any(dataset.is_heldout(r) for r, _ in kept.records)
    assert len(kept.ids) + len(held.ids) == len(everything.ids)
    assert run(["train", "structure", "--data", str(feature_data / "data"), "--out", str(feature_data / "cnn"),
                "--steps", "1", "--size", "32"] + TINY) == 0
    assert "data: %d train examples" % len(kept.ids) in capfd.readouterr().err


def test_weights_round_trip_and_predict_from_a_photo(feature_data, trained):
    path = str(trained / "structure-builtin.safetensors")
    model, _, _, _ = predictor.load_model(path)
    assert model.cfg.encoder == "efficientnet-lite0"
    image_side = sorted({k.split(".")[1] for k in model.state_dict() if k.startswith("encoder.")})
    assert image_side == ["norm", "position16", "position32", "project16", "project32"]  # no frozen encoder
    pred = predictor.load_predictor("builtin", path)
    photo = np.random.default_rng(0).integers(0, 256, (50, 70, 3), dtype=np.uint8)
    [one] = pred.predict(photo, "table")
    assert one.structure.category == "table"
    assert structure.parse(structure.to_text(one.structure)) == one.structure
    record = dataset.records(str(feature_data / "data" / "chair"), "train")[0]
    batched = pred.predict_batch([photo, record.image(0)], ["table", "chair"])  # what `evaluate structure` calls
    assert [p.structure.category for p in batched] == ["table", "chair"]
    # a dataset view through the predictor gives the maps training read from its cache
    maps, cached = pred.tensor([record.image(0)]), cache.load(record, 0)
    assert torch.allclose(maps.s16[0], torch.from_numpy(cached["s16"]).float(), atol=2e-2)
    assert torch.allclose(maps.s32[0], torch.from_numpy(cached["s32"]).float(), atol=2e-2)


def test_a_cpu_budget_stops_the_run_and_is_recorded(feature_data, capfd):
    out = feature_data / "budget"
    assert run(["train", "structure", "--data", str(feature_data / "data"), "--out", str(out), "--steps", "100000",
                "--cpu-seconds", "0.5"] + FEATURES + TINY) == 0
    err = capfd.readouterr().err
    assert "of training steps (the budget)" in err
    record = json.loads((out / "structure-builtin.json").read_text())["training"]
    assert record["cpu_seconds"] == 0.5 and "--cpu-seconds 0.5" in record["history"][0]["command"]
    assert 1 <= record["selected"]["step"] < 100000 and record["selected"]["cpu_seconds"] >= 0.5


def test_features_kind_refuses_another_image_size_and_the_shipped_weights_stay_cnn(feature_data, capfd):
    assert run(["train", "structure", "--data", str(feature_data / "data"), "--out", str(feature_data / "bad"),
                "--steps", "1", "--size", "64"] + FEATURES) == 2
    assert "sees 224 px images" in capfd.readouterr().err
    model, _, _, _ = predictor.load_model(predictor.DEFAULT_WEIGHTS)
    assert model.cfg.encoder == "cnn"


def test_weights_trained_on_another_encoders_features_are_refused(trained, tmp_path):
    """The decoder reads the maps channel by channel: weights made on other encoder weights' maps
    are refused at load, naming the file and the encoder they were made with."""
    shutil.copy(trained / train.WEIGHTS, tmp_path / train.WEIGHTS)
    config = json.loads((trained / "structure-builtin.json").read_text())
    config["training"]["feature_weights_id"] = "other-weights@0123456789abcdef"
    (tmp_path / "structure-builtin.json").write_text(json.dumps(config))
    with pytest.raises(predictor.WeightsError, match="trained on the features of encoder other-weights@0123456789abcdef"):
        predictor.load_model(str(tmp_path / train.WEIGHTS))
