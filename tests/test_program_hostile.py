"""Hostile program input (issue 19): each defect a probe found, reproduced and refused with the
path of the field and the reason, never another exception.

- a 400-digit integer crashed the reader (OverflowError) and so the whole multi-file run;
- duplicate JSON keys were accepted, so two JSON readers could read two different programs;
- NaN and Infinity were refused without saying where;
- programs far larger than any builder finishes in its time limit validated;
- slivers thinner than the CAD kernels' tolerance validated, and the two kernels disagreed on them.
"""

import json
import math
import os
import shutil
import subprocess
import time

import pytest

from freecad_img2cad import program as P

from conftest import EXAMPLES, REPO

IMG2CAD = os.path.join(REPO, ".venv", "bin", "img2cad")
HUGE = 10 ** 400


def box(w, h, cx=0.0, cy=0.0):
    x0, x1, y0, y1 = cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2
    return polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


def polygon(points):
    return {"start": list(points[0]), "curves": [{"type": "line", "end": list(p)} for p in points[1:] + points[:1]]}


def extrusion(outer, distance=20.0, op="new", origin=(0.0, 0.0, 0.0)):
    return {"plane": {"origin": list(origin), "rotation": [0, 0, 0]}, "profile": {"outer": outer, "holes": []},
            "extent": {"type": "one_sided", "distance": distance}, "operation": op}


def table(*leg_extrusions):
    """A top and one leg; the leg's extrusions are the probe (a plain 40 mm square by default)."""
    leg = list(leg_extrusions) or [extrusion(box(40, 40), 700.0)]
    return {"format": "img2cad-program", "version": 1, "category": "table", "units": "mm",
            "parts": [{"label": "top", "instance": 0, "extrusions": [extrusion(box(800, 500), 25.0, origin=(0, 0, 700))]},
                      {"label": "leg", "instance": 0, "extrusions": leg}]}


def refused(data_or_text):
    text = data_or_text if isinstance(data_or_text, str) else json.dumps(data_or_text)
    with pytest.raises(P.ProgramError) as err:
        P.loads(text)
    return err.value


# ----------------------------------------------------------------------------- huge integers (item 4)


def test_a_400_digit_integer_is_a_program_error_naming_its_field():
    data = table()
    data["parts"][1]["extrusions"][0]["extent"]["distance"] = HUGE
    e = refused(data)
    assert e.path == "parts[1].extrusions[0].extent.distance"
    assert "401-digit integer is out of range" in e.reason


def test_huge_integers_anywhere_are_program_errors():
    for where in ("version", "instance", "origin"):
        data = table()
        if where == "version":
            data["version"] = HUGE
        elif where == "instance":
            data["parts"][1]["instance"] = HUGE
        else:
            data["parts"][1]["extrusions"][0]["plane"]["origin"][0] = -HUGE
        e = refused(data)
        assert e.path.endswith(where) or e.path.endswith("origin[0]"), str(e)
        assert "401-digit integer" in e.reason


def test_an_integer_of_5000_digits_is_read_without_the_int_conversion_limit():
    text = json.dumps(table()).replace('"distance": 700.0', '"distance": ' + "9" * 5000)
    e = refused(text)
    assert e.path == "parts[1].extrusions[0].extent.distance" and "must be finite" in e.reason


def test_a_multi_file_build_reports_the_bad_file_and_builds_the_good_ones(tmp_path):
    good = table()
    bad = table()
    bad["parts"][1]["extrusions"][0]["extent"]["distance"] = HUGE
    files = []
    for name, data in (("good1", good), ("bad", bad), ("good2", good)):
        path = tmp_path / (name + ".img2cad.json")
        path.write_text(json.dumps(data))
        files.append(str(path))
    out = tmp_path / "out"
    res = subprocess.run([IMG2CAD, "build", *files, "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert res.returncode != 0
    errors = [line for line in res.stderr.splitlines() if line.startswith("error: ")]
    assert errors == ["error: %s: parts[1].extrusions[0].extent.distance: a 401-digit integer is out of range "
                      "(|value| <= 100000)" % files[1]], res.stderr
    assert sorted(os.listdir(out)) == ["good1.step", "good1.stl", "good2.step", "good2.stl"]


def test_the_server_answers_a_huge_integer_in_build_as_bad_input():
    from img2cad.server import pipeline, protocol

    data = table()
    data["parts"][0]["extrusions"][0]["plane"]["origin"][2] = HUGE
    with pytest.raises(protocol.RpcError) as err:
        pipeline.Pipeline(models=None, kernel=None).build({"program": data}, job=None)
    assert err.value.code == protocol.BAD_INPUT
    assert "parts[0].extrusions[0].plane.origin[2]: a 401-digit integer is out of range" in err.value.message


# ----------------------------------------------------------------------------- duplicate keys (item 14)


def test_a_duplicated_key_is_refused_with_its_path():
    text = json.dumps(table()).replace('"distance": 700.0', '"distance": -25, "distance": 25')
    e = refused(text)
    assert e.path == "parts[1].extrusions[0].extent.distance"
    assert "duplicate key" in e.reason


def test_duplicated_keys_at_the_top_and_in_metadata_are_refused_too():
    text = json.dumps(table())
    top = text.replace('"category": "table"', '"category": "chair", "category": "table"')
    assert refused(top).path == "category"
    meta = text[:-1] + ', "metadata": {"models": {"structure": "a", "structure": "b"}}}'
    assert refused(meta).path == "metadata.models.structure"


def test_a_duplicated_key_is_named_in_a_file_error(tmp_path):
    path = tmp_path / "twice.img2cad.json"
    path.write_text(json.dumps(table()).replace('"version": 1', '"version": 1, "version": 1'))
    with pytest.raises(P.ProgramError, match=r"twice.img2cad.json: version: duplicate key"):
        P.load(str(path))


# ----------------------------------------------------------------------------- NaN and Infinity


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_infinity_name_their_field(literal):
    e = refused(json.dumps(table()).replace('"distance": 700.0', '"distance": ' + literal))
    assert e.path == "parts[1].extrusions[0].extent.distance"
    assert e.reason == "must be finite, got %s" % literal


def test_a_non_object_document_names_its_source():
    with pytest.raises(P.ProgramError, match=r"^chair.json: must be an object, got float"):
        P.loads("NaN", source="chair.json")


# ----------------------------------------------------------------------------- size limits


def _many(parts, extrusions):
    ext = [extrusion(box(40, 40), 10.0, origin=(0, 0, 0))] + [
        extrusion(box(40, 40), 10.0, op="join", origin=(0, 0, 10.0 * k)) for k in range(1, extrusions)]
    data = table()
    data["category"] = "storagefurniture"
    data["parts"] = [{"label": "shelf", "instance": i, "extrusions": ext} for i in range(parts)]
    return data


def test_the_8192_extrusion_program_is_refused_at_once():
    started = time.monotonic()
    e = refused(_many(256, 32))
    assert time.monotonic() - started < 2.0
    assert e.path == "parts" and "limit is %d" % P.MAX_PARTS in e.reason


def test_limits_on_extrusions_per_part_and_in_all():
    e = refused(_many(1, P.MAX_EXTRUSIONS_PER_PART + 1))
    assert e.path == "parts[0].extrusions" and "limit is %d" % P.MAX_EXTRUSIONS_PER_PART in e.reason
    per_part = P.MAX_EXTRUSIONS_PER_PART
    parts = P.MAX_EXTRUSIONS_TOTAL // per_part
    P.from_dict(_many(parts, per_part))  # exactly at the limit: accepted
    e = refused(_many(parts + 1, per_part))
    assert e.path == "parts[%d].extrusions" % parts
    assert "more than %d extrusions" % P.MAX_EXTRUSIONS_TOTAL in e.reason


def test_a_loop_sampled_into_too_many_vertices_is_refused_before_the_quadratic_checks():
    arcs = 60  # 60 arcs of 300 degrees: 3600 vertices at 5 degrees each
    points = [(1000 * math.cos(2 * math.pi * k / arcs), 1000 * math.sin(2 * math.pi * k / arcs)) for k in range(arcs)]
    loop = {"start": list(points[0]), "curves": [{"type": "arc", "end": list(p), "sweep": 300.0}
                                                  for p in points[1:] + points[:1]]}
    e = refused(table(extrusion(loop)))
    assert e.path == "parts[1].extrusions[0].profile.outer"
    assert "3600 vertices" in e.reason and "limit is %d" % P.MAX_LOOP_VERTICES in e.reason


# ----------------------------------------------------------------------------- slivers

# Thinner than the kernels' 1e-7 mm tolerance: OCCT makes an invalid face of the needle and
# FreeCAD an invalid body of the pinch; FreeCAD's sketcher refuses the flat arc; each built in
# one kernel and not in the other before these rules.
NEEDLE = polygon([(0, 0), (100, 0), (50, 1e-7)])
PINCH = polygon([(0, 0), (10, 10 - 5e-9), (20, 0), (20, 20), (10, 10 + 5e-9), (0, 20)])
LENS = {"start": [0, 0], "curves": [{"type": "line", "end": [0.01, 0]}, {"type": "arc", "end": [0, 0], "sweep": 0.5}]}
FLAT_ARC = {"start": [0, 0], "curves": [{"type": "line", "end": [20, 0]}, {"type": "line", "end": [20, 50]},
                                        {"type": "arc", "end": [0, 50], "sweep": 0.02}, {"type": "line", "end": [0, 0]}]}


@pytest.mark.parametrize("loop,where,why", [
    (NEEDLE, "parts[1].extrusions[0].profile.outer", "sliver: the loop is 5e-08 mm thick"),
    (PINCH, "parts[1].extrusions[0].profile.outer.curves[3]", "sliver: it passes 1e-08 mm from the corner"),
    (LENS, "parts[1].extrusions[0].profile.outer", "sliver"),
    (FLAT_ARC, "parts[1].extrusions[0].profile.outer.curves[2].sweep", "degenerate arc"),
], ids=["needle", "pinch", "lens", "flat_arc"])
def test_slivers_are_refused_with_their_place(loop, where, why):
    e = refused(table(extrusion(loop)))
    assert e.path == where and why in e.reason, str(e)


def test_a_loop_closed_within_tolerance_is_closed_exactly():
    gap = 1e-4  # within 1e-6 of the loop's 20 m size; FreeCAD's wires do not close over it
    loop = polygon([(0, 0), (20000, 0), (20000, 20000), (0, 20000)])
    loop["curves"][-1]["end"] = [0, gap]
    prog = P.loads(json.dumps(table(extrusion(loop))))
    outer = prog.parts[1].extrusions[0].profile.outer
    assert outer.curves[-1].end == outer.start == (0.0, 0.0)


# Just inside the rules: what both kernels must build alike.
BORDERLINE = {
    "needle": polygon([(0, 0), (100, 0), (50, 2e-3)]),
    "pinch": polygon([(0, 0), (10, 10 - 6e-4), (20, 0), (20, 20), (10, 10 + 6e-4), (0, 20)]),
    "flat_arc": {"start": [0, 0], "curves": [{"type": "line", "end": [20, 0]}, {"type": "line", "end": [20, 50]},
                                             {"type": "arc", "end": [0, 50], "sweep": 0.26}, {"type": "line", "end": [0, 0]}]},
    "thin": box(20, 2e-3),
}


def test_borderline_loops_build_in_cadquery():
    from img2cad import kernel

    for name, loop in BORDERLINE.items():
        built = kernel.build(P.from_dict(table(extrusion(loop))))
        assert built.volume > 0, name


@pytest.mark.skipif(not (shutil.which("freecadcmd") or shutil.which("FreeCADCmd")), reason="no FreeCADCmd")
def test_borderline_loops_build_in_freecad_too(tmp_path):
    files = []
    for name, loop in BORDERLINE.items():
        path = tmp_path / (name + ".img2cad.json")
        path.write_text(json.dumps(table(extrusion(loop))))
        files.append(str(path))
    res = subprocess.run([IMG2CAD, "fcstd", *files, "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert sorted(n for n in os.listdir(tmp_path / "out") if n.endswith(".FCStd")) == sorted(
        name + ".FCStd" for name in BORDERLINE)


def test_every_example_still_validates():
    for name in ("chair", "office_chair", "pedestal_table", "cabinet"):
        P.load(os.path.join(EXAMPLES, name + ".img2cad.json"))
