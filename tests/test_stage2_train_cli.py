"""`img2cad train assembler` and `img2cad evaluate assembler` end to end on a tiny generated
dataset: weights, checkpoints, log, resume, the benchmark report, and one-line errors."""

import json
import os

import pytest
import torch

from cli_runner import generate_dataset
from cli_runner import run_cli as _run
from img2cad.data import dataset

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
    kept = [r for r in dataset.records(data, "train") if not dataset.is_heldout(r)]  # held-out styles left out
    assert meta["training"]["data_seed"] == 0 and meta["training"]["train_samples"] == len(kept) == 3
    assert meta["shift"] == 0.5 and meta["model"]["variant"] == "nosem"
    # the command that repeats the run, defaults spelled out, whatever started it (here: pytest)
    assert meta["training"]["command"].startswith("img2cad train assembler --data %s --category table --out %s "
                                                  "--steps 2 --seed 0 --batch 2" % (data, out))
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


def _two_steps(data):
    """A two-step table training command, without --out."""
    return ["train", "assembler", "--data", data, "--category", "table", "--batch", "2", "--val-every", "2",
            "--threads", "1", "--steps", "2"]


def test_regression_weights_start_a_flow_model(data, tmp_path, capsys):
    from img2cad.stage2 import weights

    base = _two_steps(data)
    regression = str(tmp_path / "regression")
    assert _run(base + ["--out", regression, "--variant", "regression"]) == 0
    stem = os.path.join(regression, "assembler")
    flow_out = str(tmp_path / "flow")
    assert _run(base + ["--out", flow_out, "--init", stem, "--lr", "1e-9"]) == 0
    assert "init: weights of assembler@" in capsys.readouterr().out
    source, _, _, _ = weights.load(stem)
    started, _, _, meta = weights.load(os.path.join(flow_out, "assembler"))
    init = meta["training"]["init"]
    assert init["path"] == stem and init["id"].startswith("assembler@") and started.config.output == "preconditioned"
    assert init["training"]["steps"] == 2 and init["training"]["seed"] == meta["training"]["seed"]
    for name in ("image.net.0.weight", "rows.blocks.0.attn.in_proj_weight", "label.0.weight"):
        assert torch.allclose(source.state_dict()[name], started.state_dict()[name], atol=1e-6), name
    components = started.state_dict()["head.2.bias"].reshape(started.config.components, -1)
    assert torch.allclose(components, source.state_dict()["head.2.bias"].expand_as(components), atol=0.05)
    assert _run(base + ["--out", str(tmp_path / "velocity"), "--init", stem, "--output", "velocity"]) == 1
    assert "only start a flow model with --output preconditioned" in capsys.readouterr().err


def test_a_flat_regression_head_starts_only_the_flat_flow_model(data, tmp_path, capsys):
    from img2cad.stage2 import weights

    base = _two_steps(data)
    head = str(tmp_path / "flat-regression")
    assert _run(base + ["--out", head, "--variant", "flat-regression"]) == 0
    stem = os.path.join(head, "assembler")
    source, _, _, _ = weights.load(stem)
    assert source.config.flat and source.config.regression and source.parts is None and source.components == 1
    assert _run(base + ["--out", str(tmp_path / "flat"), "--variant", "flat", "--init", stem]) == 0
    started, _, _, _ = weights.load(os.path.join(str(tmp_path / "flat"), "assembler"))
    assert started.config.flat and not started.config.regression and started.components == 16
    assert _run(base + ["--out", str(tmp_path / "full"), "--init", stem]) == 1
    assert "a flat-regression model cannot start a full model: their flat differ" in capsys.readouterr().err
    assert _run(base + ["--out", str(tmp_path / "back"), "--variant", "regression",
                        "--init", os.path.join(str(tmp_path / "flat"), "assembler")]) == 1
    assert "cannot start" in capsys.readouterr().err


def test_a_regression_head_with_part_code_in_rows_starts_only_a_flow_model_like_it(data, tmp_path, capsys):
    from img2cad.stage2 import weights

    base = _two_steps(data) + ["--global-depth", "1"]
    head = str(tmp_path / "regression")
    assert _run(base + ["--out", head, "--variant", "regression", "--part-code-in-rows"]) == 0
    stem = os.path.join(head, "assembler")
    assert _run(base + ["--out", str(tmp_path / "plain"), "--init", stem]) == 1
    assert "their part_code_in_rows differ" in capsys.readouterr().err
    assert _run(base + ["--out", str(tmp_path / "flow"), "--init", stem, "--part-code-in-rows", "--lr", "1e-9"]) == 0
    started, _, _, _ = weights.load(os.path.join(str(tmp_path / "flow"), "assembler"))
    assert started.config.part_code_in_rows and started.config.global_depth == 1 and len(started.parts.blocks) == 1
    assert _run(base + ["--out", str(tmp_path / "flat"), "--variant", "flat", "--part-code-in-rows"]) == 1
    assert "a flat model's rows always carry their part's code" in capsys.readouterr().err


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
                 "--global-depth", "0"]) == 1
    assert "--row-depth and --global-depth must be at least 1" in capsys.readouterr().err


def test_the_learning_rate_warms_up_then_decays_to_a_tenth_at_the_last_step():
    from img2cad.stage2 import train

    cfg = train.TrainConfig(data="", category="chair", out="", steps=2000, lr=1e-3)
    rates = [train.learning_rate(cfg, s) for s in range(cfg.steps + 1)]
    assert rates[0] < rates[50] < rates[99] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(rates[100:], rates[101:]))
    assert rates[-1] == pytest.approx(1e-4)
