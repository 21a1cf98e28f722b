"""`img2cad build`: outputs, one-line errors per failed input, nothing left behind."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from conftest import EXAMPLES, REPO
from PIL import Image

from img2cad import builds, cli

CHAIR = os.path.join(EXAMPLES, "chair.img2cad.json")
TABLE = os.path.join(EXAMPLES, "pedestal_table.img2cad.json")


def run_cli(*argv):
    return subprocess.run([sys.executable, "-m", "img2cad.cli", *argv], cwd=REPO, capture_output=True, text=True,
                          timeout=300)


def build_in_process(capsys, *argv):
    code = builds.main(cli.parser().parse_args(["build", *argv]))
    out, err = capsys.readouterr()
    return code, out, err


def whole_part_cut(tmp_path):
    """A program whose second extrusion cuts away the whole part."""
    square = {"start": [0, 0], "curves": [{"type": "line", "end": p} for p in ([10, 0], [10, 10], [0, 10], [0, 0])]}
    big = {"start": [-5, -5], "curves": [{"type": "line", "end": p} for p in ([15, -5], [15, 15], [-5, 15], [-5, -5])]}
    plane = {"origin": [0, 0, 0], "rotation": [0, 0, 0]}
    doc = {"format": "img2cad-program", "version": 1, "category": "table", "parts": [{
        "label": "top", "instance": 0, "extrusions": [
            {"plane": plane, "profile": {"outer": square}, "extent": {"type": "one_sided", "distance": 5},
             "operation": "new"},
            {"plane": plane, "profile": {"outer": big}, "extent": {"type": "symmetric", "distance": 20},
             "operation": "cut"}]}]}
    path = tmp_path / "gone.img2cad.json"
    path.write_text(json.dumps(doc))
    return str(path)


def test_build_writes_stl_and_step(tmp_path):
    out = tmp_path / "out"
    done = run_cli("build", CHAIR, "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    lines = done.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith(CHAIR + ": 9 parts, 1 solid, volume ")
    assert "watertight mesh" in lines[0]
    assert sorted(os.listdir(out)) == ["chair.step", "chair.stl"]
    stl = trimesh.load(out / "chair.stl")
    assert stl.is_watertight
    assert set(stl.face_attributes["stl"].tolist()) == set(range(9))
    assert (out / "chair.step").read_text().startswith("ISO-10303-21;")


def test_failed_inputs_print_one_line_each_and_leave_nothing(tmp_path):
    broken = tmp_path / "broken.img2cad.json"
    broken.write_text("{not json")
    gone = whole_part_cut(tmp_path)
    missing = str(tmp_path / "missing.img2cad.json")
    out = tmp_path / "out"
    done = run_cli("build", str(broken), gone, missing, TABLE, "--out", str(out))
    assert done.returncode == 1
    errors = done.stderr.splitlines()
    assert len(errors) == 3
    assert errors[0].startswith("error: %s: not valid JSON" % broken)
    assert errors[1] == "error: %s: parts[0] (top_0).extrusions[1]: the cut removes the whole part" % gone
    assert errors[2].startswith("error: %s: cannot read" % missing)
    assert sorted(os.listdir(out)) == ["pedestal_table.step", "pedestal_table.stl"]  # the good input still builds


def test_other_formats_and_picture(tmp_path, capsys):
    code, out, err = build_in_process(capsys, TABLE, "--out", str(tmp_path), "--formats", "png, obj,glb")
    assert code == 0, err
    assert sorted(os.listdir(tmp_path)) == ["pedestal_table.glb", "pedestal_table.obj", "pedestal_table.png"]
    image = np.asarray(Image.open(tmp_path / "pedestal_table.png").convert("RGB"))
    assert image.shape == (600, 800, 3) and (image < 245).any(axis=2).mean() > 0.05
    glb = trimesh.load(tmp_path / "pedestal_table.glb")
    assert sorted(glb.geometry) == ["foot_0", "foot_1", "foot_2", "foot_3", "pedestal_0", "top_0"]


def test_timeout_is_a_one_line_error(tmp_path, capsys):
    code, out, err = build_in_process(capsys, CHAIR, "--out", str(tmp_path), "--timeout", "0.05")
    assert code == 1 and out == ""
    assert err == "error: %s: build timed out after 0.05 s and was killed\n" % CHAIR
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("option, message", [
    (("--formats", "stl,dwg"), "error: --formats: unknown format 'dwg' (choose from stl, step, obj, glb, png)\n"),
    (("--formats", ","), "error: --formats: no format given (choose from stl, step, obj, glb, png)\n"),
    (("--timeout", "0"), "error: --timeout: must be a positive number of seconds, got 0\n"),
])
def test_bad_options_exit_2_before_building(tmp_path, capsys, option, message):
    out = tmp_path / "out"
    code, _, err = build_in_process(capsys, CHAIR, "--out", str(out), *option)
    assert code == 2 and err == message
    assert not out.exists()


def test_inputs_with_the_same_stem_are_refused(tmp_path, capsys):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "x.img2cad.json").write_text("[]")
    first, second = (str(tmp_path / f / "x.img2cad.json") for f in ("a", "b"))
    code, _, err = build_in_process(capsys, first, second, "--out", str(tmp_path / "out"))
    assert code == 1
    lines = err.splitlines()
    assert lines[0].startswith("error: %s: " % first)
    assert lines[1] == "error: %s: same output name 'x' as %s" % (second, first)
