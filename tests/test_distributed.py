"""Data-parallel training under torchrun (img2cad.distributed): two gloo processes on CPU, with the
same command line as one process, write the same outputs from rank 0 alone, log a loss curve of
the same shape, resume, and fail with a non-zero exit instead of hanging."""

import json
import os
import re
import socket
import subprocess
import sys

import pytest

from cli_runner import generate_dataset, run_cli

STRUCTURE = ["--width", "32", "--layers", "1", "--ffn", "32", "--size", "32", "--batch", "4", "--steps", "100",
             "--eval-every", "100"]  # loss logged at steps 50 and 100
ASSEMBLER = ["--category", "table", "--variant", "nosem-regression", "--batch", "4", "--lr", "1e-3",
             "--val-every", "5", "--threads", "1"]  # regression: a train loss without flow noise to compare


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    # 10 tables: with the held-out styles left out of training, the train split still fills a batch
    # of 4, so both ranks get equal shares and the two-process loss is the one-process loss
    return generate_dataset(str(tmp_path_factory.mktemp("ddp-data") / "table"), "table", 10, views=2)


def torchrun(argv, processes=2):
    """`python -m torch.distributed.run … ARGV` on CPU (gloo) at a free port; the finished process."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, OMP_NUM_THREADS="1", CUDA_VISIBLE_DEVICES="", MASTER_PORT=str(port))
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", str(processes),
                           "--master-port", str(port)] + argv, env=env, capture_output=True, text=True,
                          timeout=120)


def img2cad_under_torchrun(argv):
    done = torchrun(["-m", "img2cad.cli"] + argv)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def assert_same_curve(one, two):
    """Same number of points, both falling from first to last, each near the one-process value."""
    assert len(one) == len(two) >= 2
    assert one[-1] < one[0] and two[-1] < two[0]
    assert two == pytest.approx(one, rel=0.2, abs=0.02)


def structure_losses(log):
    return [float(v) for v in re.findall(r"step \d+/\d+  loss ([\d.]+)", log)]


def test_structure_training_on_two_processes_matches_one(data, tmp_path, capfd):
    from img2cad.stage1 import predictor, train

    one, two = str(tmp_path / "one"), str(tmp_path / "two")
    assert run_cli(["train", "structure", "--data", data, "--out", one] + STRUCTURE) == 0
    single = capfd.readouterr().err
    done = img2cad_under_torchrun(["train", "structure", "--data", data, "--out", two] + STRUCTURE)
    assert "data-parallel: world size 2 (gloo on cpu)" in done.stderr
    assert_same_curve(structure_losses(single), structure_losses(done.stderr))
    assert done.stderr.count("val at step 100") == 1  # rank 0 alone validates and logs
    assert sorted(os.listdir(two)) == sorted(os.listdir(one))
    predictor.load_model(os.path.join(two, train.WEIGHTS))
    record = json.load(open(os.path.join(two, "structure-builtin.json")))["training"]
    assert record["history"][0]["world_size"] == 2 and record["batch"] == 4


def test_assembler_training_on_two_processes_matches_one_and_resumes(data, tmp_path):
    from img2cad.stage2 import weights

    one, two = str(tmp_path / "one"), str(tmp_path / "two")
    assert run_cli(["train", "assembler", "--data", data, "--out", one, "--steps", "20"] + ASSEMBLER) == 0
    done = img2cad_under_torchrun(["train", "assembler", "--data", data, "--out", two, "--steps", "20"] + ASSEMBLER)
    assert "data-parallel: world size 2 (gloo on cpu)" in done.stdout
    assert done.stdout.count("best val loss") == 1
    assert sorted(os.listdir(two)) == sorted(os.listdir(one))

    def logged(out):
        return [json.loads(line) for line in open(os.path.join(out, "train.log"))]

    assert [r["step"] for r in logged(two)] == [5, 10, 15, 20]  # one writer: no doubled lines
    assert_same_curve([r["train_loss"] for r in logged(one)], [r["train_loss"] for r in logged(two)])
    _, _, _, meta = weights.load(os.path.join(two, "assembler"))
    assert meta["training"]["world_size"] == 2

    resumed = img2cad_under_torchrun(["train", "assembler", "--data", data, "--out", two, "--steps", "25",
                                      "--resume"] + ASSEMBLER)
    assert resumed.stdout.count("resumed at step 20") == 1
    assert [r["step"] for r in logged(two)] == [5, 10, 15, 20, 25]


def test_an_error_on_one_rank_ends_every_rank_with_a_non_zero_exit(tmp_path):
    script = tmp_path / "fails_on_rank_1.py"
    script.write_text("from img2cad import distributed\n"
                      "with distributed.init() as context:\n"
                      "    if context.rank == 1:\n"
                      "        raise SystemExit('rank 1 fails')\n"
                      "    context.barrier()\n")
    done = torchrun([str(script)])
    assert done.returncode != 0 and "rank 1 fails" in done.stderr
