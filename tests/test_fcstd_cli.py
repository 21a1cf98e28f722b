"""`img2cad fcstd` end to end with the real FreeCADCmd: files, their contents, and failures
that freecadcmd's own exit code would hide."""

import glob
import json
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from conftest import EXAMPLES, REPO
from freecad_img2cad import program

IMG2CAD = os.path.join(os.path.dirname(sys.executable), "img2cad")
FREECADCMD = shutil.which("freecadcmd")
pytestmark = pytest.mark.skipif(FREECADCMD is None, reason="FreeCAD (freecadcmd) is not installed")

# Reopens each FCStd in a fresh freecadcmd: feature counts and states, the STEP's volume, and
# whether the reopened model still follows its spreadsheet (scale 1.1 -> volume x 1.331).
INSPECT = textwrap.dedent("""
    import json, os, FreeCAD, Part
    report = {}
    try:
        for stem, (fcstd, step) in json.loads(os.environ["INSPECT_FILES"]).items():
            doc = FreeCAD.openDocument(fcstd)
            bodies = [o for o in doc.Objects if o.TypeId == "PartDesign::Body"]
            volume = lambda: sum(b.Shape.Volume for b in bodies)
            before = volume()
            doc.getObject("Params_model").set("scale", "1.1")
            doc.recompute()
            report[stem] = {
                "pads": sum(o.TypeId == "PartDesign::Pad" for o in doc.Objects),
                "pockets": sum(o.TypeId == "PartDesign::Pocket" for o in doc.Objects),
                "invalid": [o.Name for o in doc.Objects if "Invalid" in o.State],
                "valid_bodies": all(b.Shape.isValid() and len(b.Shape.Solids) == 1 for b in bodies),
                "volume": before, "scaled_volume": volume(), "step_volume": Part.read(step).Volume,
            }
            FreeCAD.closeDocument(doc.Name)
    except Exception as e:
        report["error"] = repr(e)
    with open(os.environ["INSPECT_OUT"], "w") as f:
        json.dump(report, f)
    os._exit(0)
""")


def fcstd(*args, env=None):
    return subprocess.run([IMG2CAD, "fcstd", *args], capture_output=True, text=True, timeout=300,
                          env=env, cwd=REPO)


def inspect(tmp_path, files):
    script, out = tmp_path / "reopen_fcstd.py", tmp_path / "reopen_fcstd.json"
    script.write_text(INSPECT)
    env = dict(os.environ, INSPECT_FILES=json.dumps(files), INSPECT_OUT=str(out),
               FREECAD_USER_HOME=str(tmp_path / "fchome"))
    run = subprocess.run([FREECADCMD, str(script)], capture_output=True, text=True, timeout=300, env=env)
    assert out.exists(), "the inspection died (exit code %d): %s" % (run.returncode, run.stderr[-2000:])
    report = json.loads(out.read_text())
    assert "error" not in report, report
    return report


def expected_features(path):
    ops = [e.operation for p in program.load(path).parts for e in p.extrusions]
    return len(ops) - ops.count("cut"), ops.count("cut")


def test_examples_become_fcstd_and_step_files(tmp_path):
    examples = sorted(glob.glob(os.path.join(EXAMPLES, "*" + program.SUFFIX)))
    assert len(examples) == 4
    out = tmp_path / "out"
    run = fcstd(*examples, "--out", str(out))
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""
    stems = [program.stem(p) for p in examples]
    assert sorted(os.listdir(out)) == sorted(s + ext for s in stems for ext in (".FCStd", ".step"))
    assert len(run.stdout.splitlines()) == 4
    report = inspect(tmp_path, {s: [str(out / (s + ".FCStd")), str(out / (s + ".step"))] for s in stems})
    for path, stem in zip(examples, stems):
        r = report[stem]
        assert (r["pads"], r["pockets"]) == expected_features(path), stem
        assert r["invalid"] == [] and r["valid_bodies"], (stem, r)
        assert r["step_volume"] == pytest.approx(r["volume"], rel=1e-5), stem  # STEP keeps ~7 digits
        assert r["scaled_volume"] == pytest.approx(1.331 * r["volume"], rel=1e-6), stem


def test_malformed_program_fails_fast_with_file_and_field(tmp_path):
    data = json.loads(open(os.path.join(EXAMPLES, "chair" + program.SUFFIX)).read())
    data["parts"][1]["extrusions"][0]["extent"]["distance"] = -430.0
    bad = tmp_path / "bad.img2cad.json"
    bad.write_text(json.dumps(data))
    out = tmp_path / "out"
    run = fcstd(str(bad), "--out", str(out))
    assert run.returncode != 0
    (line,) = run.stderr.splitlines()
    assert line.startswith("error: %s: parts[1].extrusions[0].extent.distance: must be positive" % bad), line
    assert not out.exists() or os.listdir(out) == []


def test_build_failure_is_reported_although_freecadcmd_exits_0(tmp_path):
    # A valid program FreeCAD cannot build (the cut removes the whole slab), run through a
    # freecadcmd wrapper that always exits 0; and a "freecadcmd" that does nothing at all.
    data = json.loads(open(os.path.join(EXAMPLES, "chair" + program.SUFFIX)).read())
    box = lambda w, d: {"start": [-w, -d], "curves": [{"type": "line", "end": e} for e in
                                                      ([w, -d], [w, d], [-w, d], [-w, -d])]}
    data["parts"] = [{"label": "seat", "instance": 0, "extrusions": [
        {"plane": {"origin": [0, 0, 430], "rotation": [0, 0, 0]}, "profile": {"outer": box(300, 300)},
         "extent": {"type": "one_sided", "distance": 30}, "operation": "new"},
        {"plane": {"origin": [0, 0, 420], "rotation": [0, 0, 0]}, "profile": {"outer": box(400, 400)},
         "extent": {"type": "one_sided", "distance": 50}, "operation": "cut"}]}]
    emptied = tmp_path / "emptied.img2cad.json"
    emptied.write_text(json.dumps(data))
    liar = tmp_path / "liar.sh"
    liar.write_text('#!/bin/sh\n"%s" "$@"\nexit 0\n' % FREECADCMD)
    idle = tmp_path / "idle.sh"
    idle.write_text("#!/bin/sh\nexit 0\n")
    for script in (liar, idle):
        script.chmod(0o755)
    out = tmp_path / "out"

    run = fcstd(str(emptied), "--out", str(out), "--freecadcmd", str(liar))
    assert run.returncode == 1
    (line,) = run.stderr.splitlines()
    assert line.startswith("error: %s: " % emptied) and "seat_0" in line, line
    assert os.listdir(out) == []

    run = fcstd(os.path.join(EXAMPLES, "chair" + program.SUFFIX), "--out", str(out), "--freecadcmd", str(idle))
    assert run.returncode == 1
    assert "chair.img2cad.json: not built" in run.stderr, run.stderr
    assert os.listdir(out) == []


def test_missing_freecadcmd_timeout_and_unwritable_out_are_one_line_errors(tmp_path):
    chair = os.path.join(EXAMPLES, "chair" + program.SUFFIX)
    run = fcstd(chair, "--out", str(tmp_path / "out"), "--freecadcmd", str(tmp_path / "no-such-freecadcmd"))
    assert run.returncode == 2 and "FreeCADCmd not found" in run.stderr, run.stderr

    stuck = tmp_path / "stuck.sh"
    stuck.write_text("#!/bin/sh\nsleep 60\n")
    stuck.chmod(0o755)
    run = fcstd(chair, "--out", str(tmp_path / "out"), "--freecadcmd", str(stuck), "--timeout", "0.5")
    assert run.returncode == 1
    (line,) = run.stderr.splitlines()
    assert "chair.img2cad.json: not built (FreeCADCmd did not finish within 0.5 s" in line, line
    assert os.listdir(tmp_path / "out") == []

    (tmp_path / "taken").write_text("a file, not a folder")
    run = fcstd(chair, "--out", str(tmp_path / "taken"))
    assert run.returncode == 1
    assert run.stderr.startswith("error: --out %s: " % (tmp_path / "taken")), run.stderr
