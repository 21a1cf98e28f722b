"""`img2cad train assembler` and `img2cad evaluate assembler` end to end on a tiny generated
dataset: weights, checkpoints, log, resume, the benchmark report, and one-line errors."""

import json
import os

import pytest
import torch

from cli_runner import generate_dataset
from cli_runner import run_cli as _run

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return generate_dataset(str(tmp_path_factory.mktemp("stage2-data") / "table"), "table", 6)


def test_train_writes_weights_log_and_checkpoint_then_resumes(data, tmp_path, capsys):
    out = str(tmp_path / "run")
    base = ["train", "assembler", "--data", data, "--category", "table", "--out", out, "--variant", "nosem",
            "--batch", "2", "--val-every", "2", "--threads", "1"]
    assert _run(base + ["--steps", "2"]) == 0
    for name in ("assembler.safetensors", "assembler.json", "last.pt", "train.log"):
        assert os.path.exists(os.path.join(out, name)), name
    meta = json.load(open(os.path.join(out, "assembler.json")))
    assert meta["training"]["data_seed"] == 0 and meta["training"]["train_samples"] == 4
    assert meta["shift"] == 0.5 and meta["model"]["variant"] == "nosem"
    assert _run(base + ["--steps", "4", "--resume"]) == 0
    assert "resumed at step 2" in capsys.readouterr().out
    steps = [json.loads(line)["step"] for line in open(os.path.join(out, "train.log"))]
    assert steps == [2, 4]
    assert _run(base[:-2] + ["--threads", "1", "--steps", "6", "--resume", "--lr", "0.1"]) == 1
    assert "trained with other settings" in capsys.readouterr().err

    report = str(tmp_path / "report.json")
    assert _run(["evaluate", "assembler", "--data", data, "--category", "table", "--weights",
                 os.path.join(out, "assembler"), "--split", "val", "--steps", "2", "--guidance", "off",
                 "--temperature", "0.5", "--out", report]) == 0
    printed = capsys.readouterr().out
    assert "table val (nosem, guidance off, temperature 0.5, 1 objects" in printed
    r = json.load(open(report))
    assert r["objects"] == 1 and 0.0 <= r["occ"] <= 1.0 and r["gt_sym_chamfer"] is not None


def test_bad_inputs_are_one_line_errors(data, tmp_path, capsys):
    assert _run(["train", "assembler", "--data", str(tmp_path / "none"), "--category", "table",
                 "--out", str(tmp_path / "o")]) == 1
    assert "no such dataset folder" in capsys.readouterr().err
    assert _run(["train", "assembler", "--data", data, "--category", "chair", "--out", str(tmp_path / "o"),
                 "--variant", "nosem", "--steps", "1"]) == 1
    assert "no train samples of category chair" in capsys.readouterr().err
    assert _run(["evaluate", "assembler", "--data", data, "--category", "table", "--weights",
                 str(tmp_path / "missing")]) == 1
    assert "assembler weights not found" in capsys.readouterr().err
    assert _run(["train", "assembler", "--data", data, "--category", "table", "--out", str(tmp_path / "o"),
                 "--pure-noise", "1.5", "--steps", "1"]) == 1
    assert "--pure-noise must be between 0 and 1, not 1.5" in capsys.readouterr().err


def test_the_learning_rate_warms_up_then_decays_to_a_tenth_at_the_last_step():
    from img2cad.stage2 import train

    cfg = train.TrainConfig(data="", category="chair", out="", steps=2000, lr=1e-3)
    rates = [train.learning_rate(cfg, s) for s in range(cfg.steps + 1)]
    assert rates[0] < rates[50] < rates[99] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(rates[100:], rates[101:]))
    assert rates[-1] == pytest.approx(1e-4)
