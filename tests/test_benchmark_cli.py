"""`img2cad evaluate` end to end on a tiny generated dataset (8 tables, 2 views, 64 px): the report
files, the baselines, determinism over worker processes, and one-line errors for bad inputs."""

import json
import os

import pytest
import torch
from PIL import Image

from cli_runner import generate_dataset
from cli_runner import run_cli as _run
from img2cad import pipeline
from img2cad.data import dataset
from img2cad.benchmark import report as report_module

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    # seed 0: 4 train, 2 val, 2 test objects
    return generate_dataset(str(tmp_path_factory.mktemp("benchmark-data") / "table"), "table", 8, views=2)


@pytest.fixture(scope="module")
def report(data, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("results"))
    assert _run(["evaluate", "--data", data, "--methods",
                 "img2cad,img2cad-fit,img2cad-gt,flat,retrieval,retrieval-fit,template,template-fit,ground-truth",
                 "--steps", "2",
                 "--grid", "1", "--out", out]) == 0
    return out


def test_the_report_files_are_written_and_parse(report):
    assert sorted(os.listdir(report)) == ["README.md", "cd_histograms.png", "grid.jpg", "results.json"]
    r = json.load(open(os.path.join(report, "results.json")))
    assert len(r["objects"]) == 2 and r["categories"] == ["table"]
    assert {"frontal", "arbitrary"} <= set(r["summary"]["img2cad"]) <= {"frontal", "arbitrary", "cluttered"}
    for method in ("img2cad", "img2cad-fit", "img2cad-gt", "retrieval", "retrieval-fit", "template", "template-fit"):
        stats = r["summary"][method]["frontal"]["table"]
        assert stats["objects"] == 2 and 0.0 <= stats["occ"] <= 1.0
        assert r["summary"][method]["frontal"]["mean"]["occ"] == stats["occ"]
    assert r["summary"]["template"]["frontal"]["table"]["occ"] == 1.0
    floor = r["summary"]["ground-truth"]["frontal"]["table"]  # the ground truth scored against itself
    assert floor["cd"] < 0.09 and floor["seg_acc"] > 0.9 and floor["scc"] == 1.0
    assert any(s.startswith("flat: no weights for table") for s in r["skipped"]) or "flat" in r["summary"]
    assert r["view_consistency"]["table"]["objects"] <= 2
    assert r["command"].startswith("img2cad evaluate --data ") and r["weights"]["assembler-table"].startswith("assembler-table@")
    text = open(os.path.join(report, "README.md"), encoding="utf-8").read()
    for heading in ("## Main results", "## Ablation", "## Structure", "## View robustness", "## Time per object"):
        assert heading in text
    main = text.split("## Main results")[1].split("##")[0]
    assert all("| %s |" % m in main for m in ("retrieval", "retrieval-fit", "template", "template-fit", "img2cad",
                                               "img2cad-fit", "img2cad-gt"))
    fitted = [o["rows"]["img2cad-fit"]["frontal"] for o in r["objects"]]
    assert all(0.0 < row["fit_iou"] <= 1.0 and row["source"] in pipeline.SOURCES for row in fitted)
    assert 0.0 < r["summary"]["img2cad-fit"]["frontal"]["table"]["fit_iou"] <= 1.0
    assert "Structure accuracy of the rows" in text
    # rows that all take the ground-truth structure choose none: no empty accuracy table
    only_gt = dict(r, summary={"img2cad-gt": r["summary"]["img2cad-gt"]})
    assert "Structure accuracy" not in report_module.markdown(only_gt)
    with Image.open(os.path.join(report, "grid.jpg")) as grid:
        assert grid.size[0] == 160 * 7 and grid.size[1] > 160  # input, ground truth, 5 methods; 1 object
    with Image.open(os.path.join(report, "cd_histograms.png")) as hist:
        assert hist.size[0] > 0


def test_retrieval_finds_the_training_object_itself_and_the_template_is_constant(data, tmp_path):
    out = str(tmp_path / "r")
    assert _run(["evaluate", "--data", data, "--split", "train", "--methods", "retrieval,template", "--grid", "0",
                 "--out", out]) == 0
    r = json.load(open(os.path.join(out, "results.json")))
    # the query is framed by the estimated object mask, the stored view by its exact one: most find themselves
    found = [o for o in r["objects"] if o["rows"]["retrieval"]["frontal"]["structure_exact"]
             and o["rows"]["retrieval"]["frontal"]["cd"] < 0.09 and o["rows"]["retrieval"]["frontal"]["seg_acc"] > 0.9]
    assert len(found) >= len(r["objects"]) - 1 >= 3
    assert len({o["rows"]["template"]["frontal"]["parts"] for o in r["objects"]}) == 1  # one program for all
    kept = [t for t in dataset.records(data, "train") if not dataset.is_heldout(t)]  # held-out styles never used
    assert r["template"]["table"]["training_programs"] == len(kept) >= 3
    assert "grid.jpg" not in os.listdir(out)


def test_results_do_not_depend_on_the_number_of_workers(data, tmp_path):
    rows = []
    for workers in (1, 2):
        out = str(tmp_path / str(workers))
        assert _run(["evaluate", "--data", data, "--methods", "img2cad-gt,retrieval", "--steps", "2", "--views", "1",
                     "--grid", "0", "--workers", str(workers), "--out", out]) == 0
        objects = json.load(open(os.path.join(out, "results.json")))["objects"]
        for o in objects:
            for views in o["rows"].values():
                for row in views.values():
                    row.pop("seconds")
        rows.append(objects)
    assert rows[0] == rows[1]


@pytest.mark.parametrize("argv, message", [
    (["--data", "{tmp}/none"], "no such dataset folder"),
    (["--data", "{data}", "--categories", "sofa"], "unknown category sofa"),
    (["--data", "{data}", "--categories", "chair"], "no test objects of category chair"),
    (["--data", "{data}", "--methods", "img2cad,magic"], "unknown method magic"),
    (["--data", "{data}", "--config", "{tmp}/none.json"], "none.json: cannot read"),
    (["--data", "{data}", "--train-data", "{tmp}/none"], "no such dataset folder"),
])
def test_bad_inputs_are_one_line_errors_and_write_nothing(data, tmp_path, capsys, argv, message):
    out = str(tmp_path / "out")
    argv = [a.format(tmp=tmp_path, data=data) for a in argv]
    extra = ["--out", out] + ([] if "--methods" in argv else ["--methods", "template"])
    assert _run(["evaluate"] + argv + extra) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and err.startswith("error: ")
    assert not os.path.exists(out)
