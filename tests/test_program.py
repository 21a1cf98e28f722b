"""The program format: round trips, transforms, and one malformed program per defect class.

Every malformed program must be rejected with its path-qualified reason, by the library,
by `img2cad validate` and by `img2cad build` (non-zero exit, nothing written).
"""

import glob
import json
import math
import os
import subprocess
import sys

import pytest

from freecad_img2cad import frames, planar, program as P

from conftest import EXAMPLES, REPO

IMG2CAD = os.path.join(REPO, ".venv", "bin", "img2cad")


def rect(w, h, cx=0.0, cy=0.0):
    x0, x1, y0, y1 = cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2
    return {"start": [x0, y0], "curves": [
        {"type": "line", "end": [x1, y0]}, {"type": "line", "end": [x1, y1]},
        {"type": "line", "end": [x0, y1]}, {"type": "line", "end": [x0, y0]}]}


def circle(r, cx=0.0, cy=0.0):
    return {"curves": [{"type": "circle", "center": [cx, cy], "radius": r}]}


def slot(length, r):
    """A stadium: two lines and two CCW half-circle arcs."""
    a = length / 2
    return {"start": [-a, -r], "curves": [
        {"type": "line", "end": [a, -r]}, {"type": "arc", "end": [a, r], "sweep": 180.0},
        {"type": "line", "end": [-a, r]}, {"type": "arc", "end": [-a, -r], "sweep": 180.0}]}


def extrusion(outer, holes=(), origin=(0, 0, 0), rotation=(0, 0, 0), extent=None, op="new"):
    return {"plane": {"origin": list(origin), "rotation": list(rotation)},
            "profile": {"outer": outer, "holes": list(holes)},
            "extent": extent or {"type": "one_sided", "distance": 20.0}, "operation": op}


def table():
    """A small valid table: a top with a slot cut and four round legs."""
    legs = [{"label": "leg", "instance": i, "extrusions": [
        extrusion(circle(20), origin=(sx * 400, sy * 250, 0), extent={"type": "one_sided", "distance": 700.0})]}
        for i, (sx, sy) in enumerate([(-1, -1), (1, -1), (1, 1), (-1, 1)])]
    top = {"label": "top", "instance": 0, "extrusions": [
        extrusion(rect(1000, 600), origin=(0, 0, 700), extent={"type": "one_sided", "distance": 25.0}),
        extrusion(slot(200, 15), origin=(0, 0, 700), extent={"type": "one_sided", "distance": 25.0}, op="cut")]}
    return {"format": "img2cad-program", "version": 1, "category": "table", "units": "mm",
            "symmetry": {"type": "reflection", "origin": [0, 0, 0], "normal": [1, 0, 0]},
            "metadata": {"source_image": "table.png", "models": {"structure": "gt"},
                         "uncertainty": {"parts[0].extrusions[0].extent.distance": 0.5}},
            "parts": [top] + legs}


def test_valid_program_round_trips_through_json(tmp_path):
    prog = P.from_dict(table())
    path = tmp_path / "t.img2cad.json"
    P.save(prog, str(path))
    again = P.load(str(path))
    assert again == prog
    assert again.metadata == prog.metadata
    assert P.to_dict(again) == P.to_dict(prog)
    assert [p.name for p in prog.parts] == ["top_0", "leg_0", "leg_1", "leg_2", "leg_3"]


def test_bounding_box_matches_the_described_table():
    lo, hi = P.bounding_box(P.from_dict(table()))
    assert lo == pytest.approx((-500, -300, 0), abs=1e-6)
    assert hi == pytest.approx((500, 300, 725), abs=1e-6)


def test_scaled_program_scales_lengths_not_angles():
    prog = P.scaled(P.from_dict(table()), 2.0)
    top = prog.part("top").extrusions[0]
    assert top.plane.origin == (0.0, 0.0, 1400.0)
    assert top.extent.distance == 50.0
    slot_arc = prog.part("top").extrusions[1].profile.outer.curves[1]
    assert slot_arc.sweep == 180.0 and slot_arc.end == (200.0, 30.0)
    assert prog.part("leg", 2).extrusions[0].profile.outer.curves[0].radius == 40.0


def test_transformed_program_rotates_planes_and_positions():
    prog = P.transformed(P.from_dict(table()), rotation=(90, 0, 0), translation=(0, 0, 10))
    leg = prog.part("leg", 1).extrusions[0]  # was at (400, -250, 0)
    assert leg.plane.origin == pytest.approx((250, 400, 10), abs=1e-9)
    assert leg.plane.rotation == pytest.approx((90, 0, 0))
    assert prog.symmetry.vector == pytest.approx((0, 1, 0), abs=1e-12)


def test_yaw_pitch_roll_round_trip_matches_freecad_convention():
    # App.Rotation(90, 0, 0) turns x into y; pitch 90 turns z into x.
    assert frames.apply(frames.ypr_matrix(90, 0, 0), (1, 0, 0)) == pytest.approx((0, 1, 0), abs=1e-12)
    assert frames.apply(frames.ypr_matrix(0, 90, 0), (0, 0, 1)) == pytest.approx((1, 0, 0), abs=1e-12)
    for ypr in [(30, 45, 60), (-170, 10, 100), (0, -89, 0), (12, 0, 180)]:
        m = frames.ypr_matrix(*ypr)
        back = frames.ypr_matrix(*frames.matrix_ypr(m))
        assert sum(back, ()) == pytest.approx(sum(m, ()), abs=1e-9)


def test_arc_geometry_matches_hand_computation():
    assert planar.arc_center((1, 0), (0, 1), 90) == pytest.approx((0, 0), abs=1e-12)
    assert planar.arc_mid((1, 0), (0, 1), 90) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)))
    assert planar.arc_center((1, 0), (0, 1), -270) == pytest.approx((0, 0), abs=1e-12)
    assert planar.arc_mid((1, 0), (-1, 0), -180) == pytest.approx((0, -1), abs=1e-12)
    assert planar.arc_radius((0, 0), (2, 0), 180) == pytest.approx(1.0)


def test_slot_area_is_exact_enough():
    loop = P.from_dict(table()).part("top").extrusions[1].profile.outer
    area = planar.signed_area(loop.polygon(step_deg=0.5))
    assert area == pytest.approx(200 * 30 + math.pi * 15 ** 2, rel=1e-4)


def test_stem_strips_every_suffix():
    assert P.stem("/a/b/chair.img2cad.json") == "chair"
    assert P.stem("IMG_1.png") == "IMG_1"


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(EXAMPLES, "*.img2cad.json"))))
def test_examples_are_valid_and_stable_on_disk(path):
    prog = P.load(path)
    with open(path) as f:
        assert P.to_dict(P.from_dict(json.load(f))) == P.to_dict(prog)


# ----------------------------------------------------------------------------- malformed programs


def _set(d, path, value):
    keys = path.split("/")
    for k in keys[:-1]:
        d = d[int(k)] if k.isdigit() else d[k]
    last = keys[-1]
    if value is _DELETE:
        del d[int(last) if last.isdigit() else last]
    elif last.isdigit():
        d[int(last)] = value
    else:
        d[last] = value


_DELETE = object()
E0 = "parts/0/extrusions/0"
OUTER = E0 + "/profile/outer"


def mutate(*edits):
    def make():
        d = table()
        for path, value in edits:
            _set(d, path, value)
        return d
    return make


def raw(text):
    return lambda: text


BOWTIE = {"start": [0, 0], "curves": [{"type": "line", "end": [100, 100]}, {"type": "line", "end": [100, 0]},
                                       {"type": "line", "end": [0, 100]}, {"type": "line", "end": [0, 0]}]}
CLOCKWISE = {"start": [0, 0], "curves": [{"type": "line", "end": [0, 100]}, {"type": "line", "end": [100, 100]},
                                          {"type": "line", "end": [100, 0]}, {"type": "line", "end": [0, 0]}]}
OPEN = {"start": [0, 0], "curves": [{"type": "line", "end": [100, 0]}, {"type": "line", "end": [100, 100]},
                                     {"type": "line", "end": [0, 100]}]}

# (name, program factory, expected path in the message, expected words of the reason)
MALFORMED = [
    ("nan", mutate((E0 + "/extent/distance", float("nan"))), "parts[0].extrusions[0].extent.distance", "must be finite, got NaN"),
    ("infinity", mutate((E0 + "/plane/origin/2", float("inf"))), "parts[0].extrusions[0].plane.origin[2]",
     "must be finite, got Infinity"),
    ("absurd_coordinate", mutate((E0 + "/plane/origin/0", 3e9)), "parts[0].extrusions[0].plane.origin[0]", "out of range"),
    ("absurd_angle", mutate((E0 + "/plane/rotation/1", 7200)), "parts[0].extrusions[0].plane.rotation[1]", "out of range"),
    ("open_loop", mutate((OUTER, OPEN)), "parts[0].extrusions[0].profile.outer", "open loop"),
    ("self_intersecting_loop", mutate((OUTER, BOWTIE)), "parts[0].extrusions[0].profile.outer", "intersects itself"),
    ("clockwise_loop", mutate((OUTER, CLOCKWISE)), "parts[0].extrusions[0].profile.outer", "clockwise"),
    ("zero_length_line", mutate((OUTER + "/curves/0/end", [-500, -300])), "parts[0].extrusions[0].profile.outer.curves[0]", "zero-length"),
    ("zero_length_arc", mutate(("parts/0/extrusions/1/profile/outer/curves/1/end", [100, -15])),
     "parts[0].extrusions[1].profile.outer.curves[1]", "zero-length arc"),
    ("zero_sweep_arc", mutate(("parts/0/extrusions/1/profile/outer/curves/1/sweep", 0.0)),
     "parts[0].extrusions[1].profile.outer.curves[1].sweep", "degenerate arc"),
    ("full_turn_arc", mutate(("parts/0/extrusions/1/profile/outer/curves/1/sweep", 360.0)),
     "parts[0].extrusions[1].profile.outer.curves[1].sweep", "degenerate arc"),
    ("zero_radius_circle", mutate(("parts/1/extrusions/0/profile/outer/curves/0/radius", 0.0)),
     "parts[1].extrusions[0].profile.outer.curves[0].radius", "must be positive"),
    ("zero_extent", mutate((E0 + "/extent/distance", 0)), "parts[0].extrusions[0].extent.distance", "must be positive"),
    ("negative_extent", mutate((E0 + "/extent/distance", -5)), "parts[0].extrusions[0].extent.distance", "must be positive"),
    ("two_sided_without_distance2", mutate((E0 + "/extent/type", "two_sided")), "parts[0].extrusions[0].extent.distance2", "missing"),
    ("negative_second_distance", mutate((E0 + "/extent", {"type": "two_sided", "distance": 5, "distance2": -1})),
     "parts[0].extrusions[0].extent.distance2", "must be positive"),
    ("hole_outside_outer", mutate((E0 + "/profile/holes", [circle(10, 2000, 0)])), "parts[0].extrusions[0].profile.holes[0]", "not strictly inside"),
    ("hole_crossing_outer", mutate((E0 + "/profile/holes", [circle(50, 480, 0)])), "parts[0].extrusions[0].profile.holes[0]", "not strictly inside"),
    ("overlapping_holes", mutate((E0 + "/profile/holes", [circle(50, 0, 0), circle(50, 60, 0)])),
     "parts[0].extrusions[0].profile.holes[1]", "overlaps holes[0]"),
    ("unknown_top_level_field", mutate(("colour", "red")), "colour", "unknown field"),
    ("unknown_curve_field", mutate((OUTER + "/curves/0/bulge", 1)), "parts[0].extrusions[0].profile.outer.curves[0].bulge", "unknown field"),
    ("unknown_label", mutate(("parts/0/label", "tabletop")), "parts[0].label", "unknown label"),
    ("label_from_another_category", mutate(("parts/0/label", "seat")), "parts[0].label", "unknown label"),
    ("unknown_operation", mutate(("parts/0/extrusions/1/operation", "intersect")), "parts[0].extrusions[1].operation", "unknown value"),
    ("unknown_extent_type", mutate((E0 + "/extent/type", "up_to_face")), "parts[0].extrusions[0].extent.type", "unknown value"),
    ("unknown_curve_type", mutate((OUTER + "/curves/0/type", "spline")), "parts[0].extrusions[0].profile.outer.curves[0].type", "unknown curve type"),
    ("unknown_category", mutate(("category", "lamp")), "category", "unknown value"),
    ("unsupported_version", mutate(("version", 7)), "version", "unsupported version"),
    ("missing_field", mutate((E0 + "/extent", _DELETE)), "parts[0].extrusions[0].extent", "missing field"),
    ("string_for_number", mutate((E0 + "/extent/distance", "20")), "parts[0].extrusions[0].extent.distance", "must be a number"),
    ("circle_mixed_with_lines", mutate((OUTER + "/curves/0", {"type": "circle", "center": [0, 0], "radius": 5})),
     "parts[0].extrusions[0].profile.outer.curves", "only curve"),
    ("first_extrusion_is_a_cut", mutate((E0 + "/operation", "cut")), "parts[0].extrusions[0].operation", "must be 'new'"),
    ("duplicate_part", mutate(("parts/2/instance", 0)), "parts[2].instance", "duplicate part leg_0"),
    ("symmetry_order_one", mutate(("symmetry", {"type": "rotational", "origin": [0, 0, 0], "axis": [0, 0, 1], "order": 1})),
     "symmetry.order", "integer from 2"),
    ("zero_symmetry_normal", mutate(("symmetry/normal", [0, 0, 0])), "symmetry.normal", "non-zero"),
    ("too_many_parts", mutate(("parts", [table()["parts"][1]] * (P.MAX_PARTS + 1))), "parts", "limit is"),
    ("too_many_curves", mutate((OUTER + "/curves", [{"type": "line", "end": [0, 0]}] * (P.MAX_CURVES_PER_LOOP + 1))),
     "parts[0].extrusions[0].profile.outer.curves", "limit is"),
    ("oversized_file", raw(json.dumps(table()) + " " * (P.MAX_FILE_BYTES + 1)), "", "bytes"),
    ("not_json", raw('{"format": "img2cad-program", "version": 1,'), "", "not valid JSON"),
    ("not_an_object", raw("[1, 2, 3]"), "", "must be an object"),
]


def _text(factory):
    made = factory()
    return made if isinstance(made, str) else json.dumps(made)


@pytest.mark.parametrize("name,factory,where,why", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_program_is_rejected_with_its_path(name, factory, where, why):
    with pytest.raises(P.ProgramError) as err:
        P.loads(_text(factory))
    message = str(err.value)
    assert message.startswith(where), message
    assert why in message, message


def test_at_least_25_defect_classes_are_covered():
    assert len(MALFORMED) >= 25


@pytest.fixture(scope="module")
def malformed_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("malformed")
    for name, factory, _, _ in MALFORMED:
        (d / (name + ".img2cad.json")).write_text(_text(factory))
    return d


def _run(*args):
    return subprocess.run([IMG2CAD, *args], capture_output=True, text=True, timeout=600)


def _assert_one_error_line_per_file(res, files):
    assert res.returncode != 0
    errors = [line for line in res.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == len(files), res.stderr
    for name, _, where, why in MALFORMED:
        line = next(e for e in errors if (name + ".img2cad.json") in e)
        assert why in line and where in line, line


def test_validate_command_rejects_each_malformed_file(malformed_dir):
    files = sorted(str(p) for p in malformed_dir.iterdir())
    _assert_one_error_line_per_file(_run("validate", *files), files)


def test_build_command_rejects_each_malformed_file_and_writes_nothing(malformed_dir, tmp_path):
    out = tmp_path / "out"
    files = sorted(str(p) for p in malformed_dir.iterdir())
    _assert_one_error_line_per_file(_run("build", *files, "--out", str(out)), files)
    assert not out.exists() or list(out.iterdir()) == []


def test_save_refuses_an_invalid_program_and_leaves_no_file(tmp_path):
    prog = P.from_dict(table())
    bad = P.Program(prog.category, prog.parts + prog.parts[1:2], prog.symmetry)
    target = tmp_path / "bad.img2cad.json"
    with pytest.raises(P.ProgramError, match="duplicate part leg_0"):
        P.save(bad, str(target))
    assert list(tmp_path.iterdir()) == []


def test_program_module_uses_only_the_standard_library():
    code = ("import sys; sys.path.insert(0, %r); import freecad_img2cad.program, freecad_img2cad.structure; "
            "heavy = {'numpy', 'cadquery', 'torch', 'OCP', 'trimesh'} & set(sys.modules); print(sorted(heavy))" % REPO)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_validate_rejects_non_finite_numbers_in_programs_built_in_code():
    prog = P.from_dict(table())
    leg = prog.parts[1]
    bad_ext = P.Extrusion(leg.extrusions[0].plane, leg.extrusions[0].profile, P.Extent("one_sided", float("inf")))
    bad = P.Program(prog.category, prog.parts[:1] + (P.Part("leg", 0, (bad_ext,)),) + prog.parts[2:])
    with pytest.raises(P.ProgramError, match=r"parts\[1\].extrusions\[0\].extent.distance: must be finite"):
        P.validate(bad)
