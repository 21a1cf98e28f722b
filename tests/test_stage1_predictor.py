"""The built-in structure predictor: training command, weights files, prediction interface."""
import json
import os

import numpy as np
import pytest
import torch

from cli_runner import generate_dataset
from cli_runner import run_cli as run
from freecad_img2cad import program, structure
from img2cad.stage1 import predictor

TINY = ["--width", "32", "--layers", "1", "--ffn", "32", "--batch", "4", "--size", "32"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("stage1")
    for category in ("chair", "table"):
        generate_dataset(str(root / "data" / category), category, 8, seed=3, views=2)
    out = root / "run"
    assert run(["train", "structure", "--data", str(root / "data"), "--out", str(out), "--steps", "12",
                "--eval-every", "12"] + TINY) == 0
    return root, out


def test_training_writes_selected_weights_and_a_reproducible_record(trained):
    _, out = trained
    config = json.loads((out / "structure-builtin.json").read_text())
    assert config["config_hash"] == predictor.config_hash(config)
    record = config["training"]
    assert record["history"][0]["command"].startswith("img2cad train structure")
    assert [d["seed"] for d in record["history"][0]["data"]] == [3, 3]
    assert record["selected"]["step"] == 12
    assert os.path.getsize(out / "structure-builtin.safetensors") < 5e6


def test_resume_continues_from_the_checkpoint(trained, capfd):
    root, out = trained
    weights = str(out / "structure-builtin.safetensors")
    before = predictor.BuiltinPredictor(weights).id
    assert run(["train", "structure", "--data", str(root / "data"), "--out", str(out), "--steps", "14",
                "--eval-every", "7", "--resume"] + TINY) == 0
    # same config, new tensors: the weights id must tell the two apart
    after = predictor.BuiltinPredictor(weights).id
    assert before.startswith("structure-builtin@") and after != before
    err = capfd.readouterr().err
    assert "resumed from" in err and "at step 12" in err and "step 14/14" in err
    assert torch.load(out / "checkpoint.pt", weights_only=False)["step"] == 14


def test_init_carries_trained_weights_to_a_larger_image_and_refuses_another_decoder(trained, tmp_path, capfd):
    root, out = trained
    weights = str(out / "structure-builtin.safetensors")
    larger = [a if a != "32" or i != TINY.index("--size") + 1 else "48" for i, a in enumerate(TINY)]
    assert run(["train", "structure", "--data", str(root / "data"), "--out", str(tmp_path / "big"), "--steps", "2",
                "--eval-every", "2", "--init", weights, "--precision", "bf16"] + larger) == 0
    assert "position grid 4x4 -> 6x6" in capfd.readouterr().err
    record = json.loads((tmp_path / "big" / "structure-builtin.json").read_text())
    assert record["model"]["image_size"] == 48
    start = record["training"]["history"][0]
    assert start["init"]["image_size"] == 32 and start["init"]["history"][0]["command"].startswith("img2cad train")
    assert "--init" in start["command"] and "--precision bf16" in start["command"]
    model, _, _, _ = predictor.load_model(str(tmp_path / "big" / "structure-builtin.safetensors"))
    source, _, _, _ = predictor.load_model(weights)
    assert model.encoder.position.shape[1] == 36
    # the decoder itself is carried over unchanged (the run is 2 steps: close, not equal)
    assert torch.allclose(model.head.weight, source.head.weight, atol=0.02)
    wider = [a if a != "32" or i != TINY.index("--width") + 1 else "64" for i, a in enumerate(TINY)]
    assert run(["train", "structure", "--data", str(root / "data"), "--out", str(tmp_path / "wide"), "--steps", "1",
                "--init", weights] + wider) == 1
    assert "their model differs (width 32 there, 64 here)" in capfd.readouterr().err


def test_predictions_parse_are_ranked_and_respect_the_category(trained):
    _, out = trained
    pred = predictor.load_predictor("builtin", str(out / "structure-builtin.safetensors"))
    image = np.random.default_rng(0).integers(0, 256, (50, 70, 3), dtype=np.uint8)
    [one] = pred.predict(image)
    assert one.source == "builtin" and one.structure.category in ("chair", "table", "storagefurniture")
    assert structure.parse(structure.to_text(one.structure)) == one.structure
    ranked = pred.predict(image, "table", n=3)
    assert len(ranked) == 3 and all(p.structure.category == "table" for p in ranked)
    assert ranked[0].score >= ranked[1].score >= ranked[2].score
    with pytest.raises(ValueError, match="unknown category"):
        pred.predict(image, "sofa")
    with pytest.raises(ValueError, match="uint8 RGB"):
        pred.predict(image[..., 0])


def test_missing_and_mismatched_weights_name_the_file(trained, tmp_path):
    _, out = trained
    with pytest.raises(predictor.WeightsError, match="nothing.safetensors: missing"):
        predictor.load_predictor("builtin", str(tmp_path / "nothing.safetensors"))
    config = json.loads((out / "structure-builtin.json").read_text())
    weights = tmp_path / "w.safetensors"
    weights.write_bytes((out / "structure-builtin.safetensors").read_bytes())

    def write(cfg):
        (tmp_path / "w.json").write_text(json.dumps(cfg))

    write(dict(config, tokens=config["tokens"][:-1]))
    with pytest.raises(predictor.WeightsError, match="w.json: the tokens the weights were trained with differ"):
        predictor.load_predictor("builtin", str(weights))
    wider = dict(config, model=dict(config["model"], width=48))
    write(wider)
    with pytest.raises(predictor.WeightsError, match="config_hash"):
        predictor.load_predictor("builtin", str(weights))
    wider["config_hash"] = predictor.config_hash(wider)
    write(wider)
    with pytest.raises(predictor.WeightsError, match="w.safetensors: tensors do not match.*wrong shape"):
        predictor.load_predictor("builtin", str(weights))


def test_train_refuses_a_folder_without_datasets(tmp_path, capsys):
    assert run(["train", "structure", "--data", str(tmp_path), "--out", str(tmp_path / "o"), "--steps", "1"]) == 1
    assert "no manifest.json" in capsys.readouterr().err


def test_evaluate_reports_every_category_and_view_kind(trained, tmp_path):
    root, out = trained
    report_file = tmp_path / "report.json"
    assert run(["evaluate", "structure", "--data", str(root / "data"), "--weights",
                str(out / "structure-builtin.safetensors"), "--split", "train",
                "--threads", "1", "--timing", "2", "--out", str(report_file)]) == 0
    report = json.loads(report_file.read_text())
    assert set(report["groups"]) == {"chair/frontal", "chair/arbitrary", "table/frontal", "table/arbitrary",
                                     "all/frontal", "all/arbitrary"}
    assert report["groups"]["all/frontal"]["n"] == report["groups"]["all/arbitrary"]["n"]
    assert 0.0 <= report["groups"]["all/frontal"]["exact"] <= 1.0 and report["single_image_median_seconds"] > 0
    # beside every group, the same metrics on the objects whose every part that view shows
    assert set(report["observable"]) == set(report["groups"])
    for group, seen in report["observable"].items():
        assert seen["n"] == round(seen["share"] * report["groups"][group]["n"])


def test_shipped_weights_refuse_a_vocabulary_with_two_labels_swapped(monkeypatch):
    if not os.path.exists(predictor.DEFAULT_WEIGHTS):
        pytest.skip("no shipped structure weights in this checkout")
    chair = list(program.VOCABULARY["chair"])
    seat, leg = chair.index("seat"), chair.index("leg")
    chair[seat], chair[leg] = "leg", "seat"  # the probe of issue 19: every seat would be predicted as a leg
    monkeypatch.setitem(program.VOCABULARY, "chair", tuple(chair))
    with pytest.raises(predictor.WeightsError) as err:
        predictor.load_predictor("builtin")
    message = str(err.value)
    assert message.startswith(predictor.config_path(predictor.DEFAULT_WEIGHTS) + ": the tokens the weights")
    assert "is 'label:seat' in the file, 'label:leg' here" in message
