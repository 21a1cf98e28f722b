"""The benchmark's scores on hand-computed cases: the CAD-Recode CD of a shifted copy, SymChamfer
about the object's own mid-plane, segmentation label transfer on a hand-made two-part object,
and the mean template's averaging."""

import numpy as np
import pytest
import trimesh

from freecad_img2cad import program
from img2cad import meshes
from img2cad import scoring
from img2cad.benchmark import baselines, summary


def box(extents, centre=(0, 0, 0)):
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


def plate(z=0.0):
    """A 1 x 1 square in the plane z (two triangles): its box is the unit square."""
    return trimesh.Trimesh([[0, 0, z], [1, 0, z], [1, 1, z], [0, 1, z]], [[0, 1, 2], [0, 2, 3]], process=False)


def test_a_copy_shifted_along_the_normal_has_the_expected_cadrecode_cd():
    # each direction: mean squared distance = shift^2 + the in-plane gap of 8192 random points (1 / (pi n));
    # both directions summed, x1000
    shift = 0.05
    expected = 1000 * 2 * (shift ** 2 + 1 / (np.pi * 8192))
    assert scoring.metrics.chamfer_cadrecode(plate(shift), plate()) == pytest.approx(expected, rel=0.05)
    assert scoring.metrics.chamfer_cadrecode(plate(), plate()) < 0.1


def test_sym_chamfer_mirrors_across_the_objects_own_mid_plane_not_the_world_origin():
    two_legs = trimesh.util.concatenate([box((40, 40, 400), (1000, 0, 200)), box((40, 40, 400), (1400, 0, 200)),
                                         box((500, 300, 30), (1200, 0, 415))])
    lopsided = trimesh.util.concatenate([two_legs, box((100, 300, 300), (1400, 0, 580))])
    floor = scoring.sym_chamfer_lr(two_legs)
    assert floor < 0.08
    assert scoring.sym_chamfer_lr(lopsided) > 2 * floor


def two_part_mesh(labels):
    """A seat slab 20 mm above a leg block, as a PartMesh with the given part labels."""
    seat, leg = box((400, 400, 40), (0, 0, 420)), box((60, 60, 360), (0, 0, 180))
    mesh = trimesh.util.concatenate([seat, leg])
    part_ids = np.array([0] * len(seat.faces) + [1] * len(leg.faces))
    return meshes.PartMesh(mesh, part_ids, tuple("%s_0" % x for x in labels), tuple(labels))


def reference(labels, vocabulary):
    pm = two_part_mesh(labels)
    points, faces = pm.mesh.sample(4000, return_index=True, seed=3)
    label_ids = np.array([vocabulary.index(labels[p]) for p in pm.part_ids[faces]])
    return scoring.Reference(pm.mesh, points, label_ids, tuple(vocabulary))


def test_segmentation_transfers_ground_truth_labels_by_nearest_neighbour():
    vocabulary = ["seat", "back", "leg", "arm"]
    ref = reference(("seat", "leg"), vocabulary)
    assert scoring.segmentation(two_part_mesh(("seat", "leg")), ref) == pytest.approx((1.0, 1.0), abs=0.01)
    # swapped labels: every point wrong, both labels' IoU 0
    assert scoring.segmentation(two_part_mesh(("leg", "seat")), ref) == pytest.approx((0.0, 0.0), abs=0.01)
    # the leg called an arm: the seat's points right; IoU: seat 1, leg 0, arm 0
    acc, miou = scoring.segmentation(two_part_mesh(("seat", "arm")), ref)
    seat_share = float(np.mean(ref.label_ids == 0))
    assert acc == pytest.approx(seat_share, abs=0.05) and miou == pytest.approx(1 / 3, abs=0.02)
    # a label of another category's vocabulary never matches
    assert scoring.face_label_ids(two_part_mesh(("seat", "drawer")), vocabulary).max() == 0


def test_seg_counts_a_failure_as_zero_and_cd_excludes_it():
    rows = [{"ok": True, "cd": 0.2, "cd_cadrecode": 5.0, "scc": 1, "sym_chamfer": 0.1, "seg_acc": 0.8, "seg_miou": 0.6,
             "seconds": 1.0, "structure_exact": True, "part_count": True},
            {"ok": False, "seconds": 3.0, "structure_exact": False, "part_count": True}]
    s = summary.group_stats(rows)
    assert s["cd"] == 0.2 and s["occ"] == 0.5 and s["failures"] == 1
    assert s["seg_acc"] == pytest.approx(0.4) and s["structure_exact"] == 0.5 and s["part_count"] == 1.0
    assert summary.category_mean({"chair": s}, ["chair", "table"]) is None


def slab_program(width, height):
    plane = program.Plane((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    w = width / 2.0
    loop = program.Loop((-w, -w), (program.Line((w, -w)), program.Line((w, w)), program.Line((-w, w)),
                                   program.Line((-w, -w))))
    ext = program.Extrusion(plane, program.Profile(loop, ()), program.Extent("one_sided", height), "new")
    return program.Program("table", (program.Part("top", 0, (ext,)),), program.Symmetry("none"), {"note": str(width)})


def test_the_mean_template_averages_the_programs_of_the_most_frequent_structure():
    progs = [slab_program(400, 20), slab_program(600, 40), slab_program(500, 30)]
    template, note = baselines.mean_template(progs)
    ext = template.parts[0].extrusions[0]
    assert note["source"] == "mean" and note["structure_members"] == 3
    assert ext.extent.distance == pytest.approx(30.0)
    assert ext.profile.outer.start == pytest.approx((-250.0, -250.0))
    with pytest.raises(ValueError, match="needs training programs"):
        baselines.mean_template([])


def test_the_benchmark_scores_the_first_candidate_that_builds_as_the_server_keeps(monkeypatch):
    from img2cad import kernel
    from img2cad.benchmark import run

    real_build = kernel.build

    def build(prog):
        if prog.metadata.get("note") == "broken":
            raise kernel.KernelError("object", "fusing the parts gave volume 0 mm^3")
        return real_build(prog)

    monkeypatch.setattr(kernel, "build", build)
    good, other = slab_program(400.0, 20.0), slab_program(300.0, 20.0)
    broken = program.Program("table", good.parts, good.symmetry, {"note": "broken"})
    mesh = meshes.tessellate(real_build(good)).mesh
    points = mesh.sample(2000)
    ref = scoring.Reference(mesh, points, np.zeros(len(points), int), ("top",))
    prog, row, _, unbuilt = run._first_that_builds([broken, good, other], ref)
    assert prog is good and row["ok"] and unbuilt == 1 and row["cd"] < scoring.score(other, ref)[0]["cd"]
    prog, row, part_mesh, unbuilt = run._first_that_builds([broken], ref)
    assert prog is broken and not row["ok"] and "fusing" in row["error"] and part_mesh is None and unbuilt == 0
    prog, row, _, _ = run._first_that_builds([], ref)
    assert prog is None and row == {"ok": False, "error": "no program"}
