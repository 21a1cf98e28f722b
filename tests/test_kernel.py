"""CadQuery kernel, meshes, writers, renders and the sandbox, on the examples and on small
programs whose volumes are known in closed form."""

import glob
import math
import os
import signal
import sys

import cadquery as cq
import numpy as np
import pytest
import trimesh
from conftest import EXAMPLES
from OCP.Bnd import Bnd_Box
from OCP.BRepBndLib import BRepBndLib
from PIL import Image

from freecad_img2cad import frames, program
from img2cad import kernel, meshes, render, sandbox

EXAMPLE_NAMES = ("chair", "office_chair", "pedestal_table", "cabinet")


# ----------------------------------------------------------------------------- helpers


def rect(u0, v0, u1, v1):
    pts = [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]
    return {"start": list(pts[0]), "curves": [{"type": "line", "end": list(p)} for p in pts[1:] + pts[:1]]}


def circle(r, centre=(0.0, 0.0)):
    return {"curves": [{"type": "circle", "center": list(centre), "radius": r}]}


def ext(outer, extent, op="new", origin=(0, 0, 0), rotation=(0, 0, 0), holes=()):
    if isinstance(extent, (int, float)):
        extent = {"type": "one_sided", "distance": extent}
    return {"plane": {"origin": list(origin), "rotation": list(rotation)},
            "profile": {"outer": outer, "holes": list(holes)}, "extent": extent, "operation": op}


def prog(*parts, category="table"):
    """parts: (label, [extrusion, ...]) with instances numbered per label."""
    seen = {}
    out = []
    for label, exts in parts:
        out.append({"label": label, "instance": seen.get(label, 0), "extrusions": exts})
        seen[label] = seen.get(label, 0) + 1
    return program.from_dict({"format": "img2cad-program", "version": 1, "category": category, "parts": out})


def exact_box(shape):
    """(xmin, ymin, zmin, xmax, ymax, zmax) from the B-rep, not from a mesh it may carry."""
    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(shape.wrapped, box, False, False)
    return box.Get()


@pytest.fixture(scope="module")
def examples():
    """name -> (program, Built, PartMesh), built once for the module."""
    out = {}
    for name in EXAMPLE_NAMES:
        p = program.load(os.path.join(EXAMPLES, name + program.SUFFIX))
        built = kernel.build(p)
        out[name] = (p, built, meshes.tessellate(built))
    return out


# ----------------------------------------------------------------------------- examples


def test_the_four_examples_exist_and_validate():
    found = sorted(program.stem(p) for p in glob.glob(os.path.join(EXAMPLES, "*" + program.SUFFIX)))
    assert set(EXAMPLE_NAMES) <= set(found)
    for name in EXAMPLE_NAMES:
        program.load(os.path.join(EXAMPLES, name + program.SUFFIX))


@pytest.mark.parametrize("name", EXAMPLE_NAMES)
def test_example_is_one_valid_watertight_solid(examples, name):
    p, built, part_mesh = examples[name]
    assert built.n_solids == 1 and built.solid.isValid()
    assert built.warnings == ()
    assert part_mesh.mesh.is_watertight and part_mesh.mesh.is_winding_consistent
    assert part_mesh.mesh.volume == pytest.approx(built.volume, rel=5e-3)
    box = exact_box(built.solid)
    low, high = program.bounding_box(p)
    assert box[:3] == pytest.approx(low, abs=0.05) and box[3:] == pytest.approx(high, abs=0.05)
    assert box[2] == pytest.approx(0.0, abs=1e-6)  # stands on the floor


@pytest.mark.parametrize("name", EXAMPLE_NAMES)
def test_every_triangle_lies_on_its_own_part(examples, name):
    p, built, part_mesh = examples[name]
    assert set(part_mesh.part_ids.tolist()) == set(range(len(p.parts)))
    for index, part in enumerate(p.parts):
        corners = np.array([c for e in part.extrusions if e.operation != "cut" for c in program.extrusion_corners(e)])
        pts = part_mesh.mesh.vertices[part_mesh.mesh.faces[part_mesh.part_ids == index]].reshape(-1, 3)
        assert (pts >= corners.min(axis=0) - 0.5).all() and (pts <= corners.max(axis=0) + 0.5).all(), part.name


def test_examples_use_every_construct():
    progs = [program.load(os.path.join(EXAMPLES, n + program.SUFFIX)) for n in EXAMPLE_NAMES]
    exts = [e for p in progs for part in p.parts for e in part.extrusions]
    curves = [c for e in exts for loop in e.profile.loops for c in loop.curves]
    assert any(isinstance(c, program.Line) for c in curves) and any(isinstance(c, program.Circle) for c in curves)
    assert any(isinstance(c, program.Arc) and c.sweep > 0 for c in curves)
    assert any(isinstance(c, program.Arc) and c.sweep < 0 for c in curves)
    assert any(e.profile.holes for e in exts)
    assert {e.extent.type for e in exts} == set(program.EXTENT_TYPES)
    for p in (progs[0], progs[3]):
        assert any(e.operation == "cut" for part in p.parts for e in part.extrusions)


def test_office_chair_spokes_are_exact_72_degree_copies():
    p = program.load(os.path.join(EXAMPLES, "office_chair" + program.SUFFIX))
    first = p.part("spoke", 0).extrusions[0]
    for k in range(5):
        e = p.part("spoke", k).extrusions[0]
        expected = frames.matmul(frames.rot_z(72.0 * k), first.plane.matrix)
        assert np.allclose(e.plane.matrix, expected, atol=1e-9)
        assert np.allclose(e.plane.origin, frames.apply(frames.rot_z(72.0 * k), first.plane.origin), atol=1e-6)
        assert e.profile == first.profile and e.extent == first.extent


def test_chair_legs_mirror_about_both_axes(examples):
    p, built, _ = examples["chair"]
    legs = [p.part("leg", i).extrusions[0] for i in range(4)]
    origins = {tuple(round(v, 6) for v in e.plane.origin) for e in legs}
    assert origins == {(sx * 180.0, sy * 170.0, 0.0) for sx in (-1, 1) for sy in (-1, 1)}
    assert all(e.profile == legs[0].profile for e in legs)
    assert p.symmetry.type == "reflection" and p.symmetry.vector == (1.0, 0.0, 0.0)
    mirrored = built.solid.mirror("YZ")
    assert built.solid.intersect(mirrored).Volume() == pytest.approx(built.volume, rel=1e-6)


# ----------------------------------------------------------------------------- semantics


def test_extent_types_span_the_right_side_of_the_plane():
    for extent, (z0, z1) in (({"type": "one_sided", "distance": 10.0}, (5, 15)),
                             ({"type": "symmetric", "distance": 10.0}, (-5, 15)),
                             ({"type": "two_sided", "distance": 10.0, "distance2": 3.0}, (2, 15))):
        built = kernel.build(prog(("top", [ext(rect(-5, -5, 5, 5), extent, origin=(0, 0, 5))])))
        box = exact_box(built.solid)
        assert (box[2], box[5]) == pytest.approx((z0, z1), abs=1e-6)
        assert built.volume == pytest.approx(100.0 * (z1 - z0), rel=1e-9)


def test_sketch_plane_rotation_follows_freecad_yaw_pitch_roll():
    # rotation (90, 0, 90): u = +Y, v = +Z, normal = +X
    built = kernel.build(prog(("top", [ext(rect(0, 0, 20, 30), 7.0, origin=(1, 2, 3), rotation=(90, 0, 90))])))
    assert exact_box(built.solid) == pytest.approx((1, 2, 3, 8, 22, 33), abs=1e-6)


def test_through_hole_cut_removes_pi_r_squared_t():
    plate = ext(rect(-50, -50, 50, 50), 10.0)
    solid_plate = kernel.build(prog(("top", [plate])))
    cut = ext(circle(20.0, (10.0, 0.0)), {"type": "symmetric", "distance": 30.0}, "cut")
    holed = kernel.build(prog(("top", [plate, cut])))
    assert solid_plate.volume - holed.volume == pytest.approx(math.pi * 20.0 ** 2 * 10.0, rel=1e-6)
    # the same hole as an inner loop of the profile gives the same solid
    looped = kernel.build(prog(("top", [ext(rect(-50, -50, 50, 50), 10.0, holes=[circle(20.0, (10.0, 0.0))])])))
    assert looped.volume == pytest.approx(holed.volume, rel=1e-9)
    assert meshes.tessellate(holed).mesh.volume == pytest.approx(holed.volume, rel=5e-3)


def test_blind_pocket_removes_its_depth_only():
    plate = ext(rect(-50, -50, 50, 50), 10.0)
    pocket = ext(rect(-20, -20, 20, 20), 4.0, "cut", origin=(0, 0, 6))
    built = kernel.build(prog(("top", [plate, pocket])))
    assert built.volume == pytest.approx(100 * 100 * 10 - 40 * 40 * 4, rel=1e-9)


def test_cut_affects_only_its_own_part():
    plate = ext(rect(-50, -50, 50, 50), 10.0)
    hole = ext(circle(10.0), {"type": "symmetric", "distance": 50.0}, "cut")
    post = ext(circle(15.0), {"type": "two_sided", "distance": 30.0, "distance2": 20.0})
    built = kernel.build(prog(("top", [plate, hole]), ("pedestal", [post])))
    plate_volume = 100 * 100 * 10 - math.pi * 10 ** 2 * 10
    post_volume = math.pi * 15 ** 2 * 50
    overlap = (math.pi * 15 ** 2 - math.pi * 10 ** 2) * 10
    assert built.parts[1].shape.Volume() == pytest.approx(post_volume, rel=1e-6)  # the post keeps its core
    assert built.volume == pytest.approx(plate_volume + post_volume - overlap, rel=1e-6)
    assert built.n_solids == 1


def test_faces_are_traced_to_parts_where_parts_touch():
    built = kernel.build(prog(("top", [ext(rect(0, 0, 10, 10), 10.0)]),
                              ("leg", [ext(rect(10, 0, 20, 10), 10.0)])))
    assert built.n_solids == 1
    part_mesh = meshes.tessellate(built)
    xs = part_mesh.mesh.triangles_center[:, 0]
    assert (xs[part_mesh.part_ids == 0] <= 10 + 1e-9).all() and (xs[part_mesh.part_ids == 1] >= 10 - 1e-9).all()
    assert part_mesh.mesh.is_watertight


# ----------------------------------------------------------------------------- errors


def test_cut_that_removes_the_whole_part_names_part_and_extrusion():
    p = prog(("top", [ext(rect(0, 0, 10, 10), 5.0)]),
             ("leg", [ext(rect(0, 0, 5, 5), 5.0), ext(rect(-1, -1, 6, 6), 10.0, "cut", origin=(0, 0, -1))]))
    with pytest.raises(kernel.KernelError) as info:
        kernel.build(p)
    assert str(info.value) == "parts[1] (leg_0).extrusions[1]: the cut removes the whole part"


def test_disjoint_results_are_reported_with_their_solid_count():
    p = prog(("top", [ext(rect(0, 0, 10, 10), 5.0)]),
             ("leg", [ext(rect(0, 0, 5, 5), 5.0, origin=(100, 0, 0)),
                      ext(rect(0, 0, 5, 5), 5.0, "join", origin=(200, 0, 0))]))
    built = kernel.build(p)
    assert built.n_solids == 3
    assert "parts[1] (leg_0): made of 2 disjoint solids" in built.warnings
    assert "object: 3 disjoint solids: {top_0} | {leg_0} | {leg_0}" in built.warnings


def test_cut_that_misses_is_a_warning():
    p = prog(("top", [ext(rect(0, 0, 10, 10), 5.0), ext(circle(1.0, (50, 50)), 5.0, "cut")]))
    built = kernel.build(p)
    assert built.warnings == ("parts[0] (top_0).extrusions[1]: the cut misses the part and removes nothing",)


def test_non_finite_numbers_are_rejected_before_occt():
    p = prog(("top", [ext(rect(0, 0, 10, 10), 5.0)]))
    e = p.parts[0].extrusions[0]
    bad = program.Program(p.category, (program.Part("top", 0, (program.Extrusion(
        e.plane, e.profile, program.Extent("one_sided", float("inf"))),)),))
    with pytest.raises(program.ProgramError, match=r"parts\[0\]\.extrusions\[0\]\.extent\.distance: must be finite"):
        kernel.build(bad)


# ----------------------------------------------------------------------------- files


def test_weld_closes_a_split_vertex():
    # a tetrahedron whose apex appears twice, 1e-6 apart, plus a sliver using both copies
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1 + 1e-6]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 4], [2, 0, 3], [3, 1, 4]])
    assert not trimesh.Trimesh(v, f, process=False).is_watertight
    vertices, faces, ids = meshes.weld(v, f, np.arange(5))
    assert len(vertices) == 4 and ids.tolist() == [0, 1, 2, 3]
    assert trimesh.Trimesh(vertices, faces, process=False).is_watertight


def test_writers_round_trip_part_ids(examples, tmp_path):
    p, built, part_mesh = examples["chair"]
    counts = {name: int((part_mesh.part_ids == i).sum()) for i, name in enumerate(part_mesh.part_names)}

    meshes.write_stl(part_mesh, tmp_path / "c.stl")
    stl = trimesh.load(tmp_path / "c.stl")
    assert len(stl.faces) == len(part_mesh.mesh.faces)
    assert stl.face_attributes["stl"].tolist() == part_mesh.part_ids.tolist()
    assert stl.volume == pytest.approx(part_mesh.mesh.volume, rel=1e-5)

    meshes.write_obj(part_mesh, tmp_path / "c.obj")
    obj = trimesh.load(tmp_path / "c.obj", split_groups=True, group_material=False)
    assert {name: len(g.faces) for name, g in obj.geometry.items()} == counts

    meshes.write_glb(part_mesh, tmp_path / "c.glb")
    glb = trimesh.load(tmp_path / "c.glb")
    assert {name: len(g.faces) for name, g in glb.geometry.items()} == counts

    meshes.write_step(built, tmp_path / "c.step", "chair")
    step = cq.importers.importStep(str(tmp_path / "c.step")).val()
    assert step.Volume() == pytest.approx(built.volume, rel=1e-5) and len(step.Solids()) == 1
    text = (tmp_path / "c.step").read_text()
    assert all("'%s'" % name in text for name in counts)
    assert sorted(os.listdir(tmp_path)) == ["c.glb", "c.obj", "c.step", "c.stl"]  # no temporary files left


def test_render_is_a_coloured_three_quarter_view(examples, tmp_path):
    _, _, part_mesh = examples["chair"]
    render.render_png(part_mesh, tmp_path / "chair.png")
    image = np.asarray(Image.open(tmp_path / "chair.png").convert("RGB")).astype(int)
    assert image.shape == (600, 800, 3)
    assert (image[0, 0] == 255).all() and (image[-1, -1] == 255).all()  # white background
    drawn = (image < 245).any(axis=2)
    assert 0.05 < drawn.mean() < 0.8
    rows = np.flatnonzero(drawn.any(axis=1))
    # the back (top of the picture) is drawn in the back's hue, the legs (bottom) in the leg hue
    for label, band in (("back", rows[: len(rows) // 5]), ("leg", rows[-len(rows) // 10:])):
        target = np.array(render.label_colour(label))
        pixels = image[band][drawn[band]] / 255.0
        chroma = pixels / np.maximum(pixels.sum(axis=1, keepdims=True), 1e-6)
        want = target / target.sum()
        assert np.median(np.abs(chroma - want).sum(axis=1)) < 0.08, label


def test_label_colours_are_stable_and_distinct_per_category():
    assert render.label_colour("leg") == render.label_colour("leg")
    assert render.label_colour("some_new_label") == render.label_colour("some_new_label")
    for cat in program.CATEGORIES:
        colours = [tuple(round(c, 3) for c in render.label_colour(label)) for label in program.VOCABULARY[cat]]
        assert len(set(colours)) == len(colours), cat


# ----------------------------------------------------------------------------- sandbox


def test_sandbox_builds_in_a_child_and_moves_outputs_into_place(tmp_path):
    p = prog(("top", [ext(rect(-50, -50, 50, 50), 10.0)]))
    summary = sandbox.build_files(p, ["stl", "step"], str(tmp_path), "plate", timeout=120)
    assert summary["files"] == ["plate.stl", "plate.step"] and summary["solids"] == 1 and summary["watertight"]
    assert summary["volume"] == pytest.approx(100000.0, rel=1e-9)
    assert sorted(os.listdir(tmp_path)) == ["plate.step", "plate.stl"]


def test_sandbox_kernel_error_keeps_its_path_and_writes_nothing(tmp_path):
    p = prog(("top", [ext(rect(0, 0, 10, 10), 5.0), ext(rect(-1, -1, 11, 11), 7.0, "cut", origin=(0, 0, -1))]))
    with pytest.raises(sandbox.BuildError) as info:
        sandbox.build_files(p, ["stl"], str(tmp_path), "x", timeout=120)
    assert info.value.path == "parts[0] (top_0).extrusions[1]"
    assert os.listdir(tmp_path) == []


def test_sandbox_timeout_kills_the_build_writes_nothing_and_the_worker_recovers(tmp_path):
    slow = program.load(os.path.join(EXAMPLES, "office_chair.img2cad.json"))  # ~1 s to build and render
    quick = prog(("top", [ext(rect(0, 0, 10, 10), 5.0)]))
    with sandbox.Worker() as worker:
        assert worker.build_files(quick, ["stl"], str(tmp_path), "warm", timeout=120)["solids"] == 1
        with pytest.raises(sandbox.BuildError, match=r"^build timed out after 0\.05 s and was killed$"):
            worker.build_files(slow, ["stl", "step", "png"], str(tmp_path), "x", timeout=0.05)
        assert sorted(os.listdir(tmp_path)) == ["warm.stl"]
        assert worker.build_files(quick, ["stl"], str(tmp_path), "again", timeout=120)["solids"] == 1
    assert sorted(os.listdir(tmp_path)) == ["again.stl", "warm.stl"]


def test_a_warm_worker_keeps_its_child_between_builds(tmp_path):
    quick = prog(("top", [ext(rect(0, 0, 10, 10), 5.0)]))
    bad = prog(("top", [ext(rect(0, 0, 10, 10), 5.0), ext(rect(-1, -1, 11, 11), 7.0, "cut", origin=(0, 0, -1))]))
    with sandbox.Worker() as worker:
        worker.build_files(quick, ["stl"], str(tmp_path), "a", timeout=120)
        pid = worker.child.pid
        with pytest.raises(sandbox.BuildError, match="removes the whole part"):
            worker.build_files(bad, ["stl"], str(tmp_path), "b", timeout=120)
        worker.build_files(quick, ["stl"], str(tmp_path), "c", timeout=120)
        assert worker.child.pid == pid
    assert sorted(os.listdir(tmp_path)) == ["a.stl", "c.stl"]


def test_sandbox_reports_a_crashing_child(tmp_path):
    p = prog(("top", [ext(rect(0, 0, 10, 10), 5.0)]))
    crash = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"]
    with pytest.raises(sandbox.BuildError, match=r"^build crashed with signal %d \(SIGSEGV\)$" % signal.SIGSEGV):
        sandbox.build_files(p, ["stl"], str(tmp_path), "x", timeout=60, command=crash)
    assert os.listdir(tmp_path) == []

