"""One predicted program scored against one ground-truth object.

Conventions (the same for every method, so rows compare):
- CD (paper): metrics.chamfer_paper against the ground-truth mesh; CD (CAD-Recode):
  metrics.chamfer_cadrecode. Both only for programs that build.
- Seg: 2048 points sampled on the predicted surface, each labelled with the semantic label
  of the part its triangle belongs to, as an index into the ground-truth category's
  vocabulary (a label outside it, e.g. a wrong category's, never matches). Both clouds are
  centred and scaled to unit radius independently (the CD frame, no alignment), the
  ground-truth labelled points (points.npz) give each predicted point the label of its
  nearest ground-truth point, and metrics.segmentation_scores gives the point accuracy and
  the per-shape mIoU over the labels present in the ground truth or the prediction (a foreign
  label is one more predicted label). Labels absent from both are left out rather than
  counted as 1: with 11-16-label vocabularies they would otherwise dominate the mean.
- #SCC: metrics.connected_components of the predicted mesh; SymChamfer: the mesh against its
  mirror across the vertical plane x = centre of its box (the paper's X convention).
"""

from dataclasses import dataclass

import numpy as np

from freecad_img2cad import program

from . import kernel, meshes, metrics

SEED = 0  # surface sampling seed of every score, so a rerun reproduces every number


@dataclass(frozen=True)
class Reference:
    """What a prediction is compared with: the ground-truth mesh and labelled points."""

    mesh: object  # trimesh.Trimesh
    points: np.ndarray  # (N, 3) labelled surface points
    label_ids: np.ndarray  # (N,) index into vocabulary
    vocabulary: tuple


def reference(record):
    mesh, _ = record.mesh()
    pts = record.points()
    if pts is None:
        raise ValueError("%s: the dataset has no labelled points (points.npz)" % record.id)
    return Reference(mesh, np.asarray(pts["points"], dtype=np.float64), np.asarray(pts["label_ids"]),
                     tuple(str(v) for v in pts["vocabulary"]))


def sym_chamfer_lr(mesh):
    lo, hi = mesh.bounds
    return metrics.sym_chamfer(mesh, origin=((lo[0] + hi[0]) / 2.0, 0.0, 0.0), normal=(1.0, 0.0, 0.0), seed=SEED)


def face_label_ids(part_mesh, vocabulary):
    """Per triangle the index of its part's label in `vocabulary`, -1 for a label not in it."""
    index = {label: k for k, label in enumerate(vocabulary)}
    per_part = np.array([index.get(label, -1) for label in part_mesh.part_labels], dtype=np.int64)
    return per_part[part_mesh.part_ids]


def segmentation(part_mesh, ref):
    """(accuracy, mIoU) of the predicted part labels after nearest-neighbour label transfer."""
    points, faces = metrics.sample_surface(part_mesh.mesh, metrics.PAPER_POINTS, SEED)
    predicted = face_label_ids(part_mesh, ref.vocabulary)[faces]
    present = np.union1d(ref.label_ids, predicted)  # IoU over these only: see the module's docstring
    return metrics.segmentation_scores(metrics.unit_radius(ref.points), np.searchsorted(present, ref.label_ids),
                                       metrics.unit_radius(points), np.searchsorted(present, predicted), len(present))


def shape_scores(mesh, ref_mesh):
    """The scores that need only the two meshes: CD (paper), #SCC, SymChamfer."""
    return {"cd": metrics.chamfer_paper(mesh, ref_mesh, SEED), "scc": metrics.connected_components(mesh),
            "sym_chamfer": sym_chamfer_lr(mesh)}


def mesh_of(prog):
    """The part mesh of a program, or raises ProgramError / ValueError when it does not build."""
    return meshes.tessellate(kernel.build(prog))


def score(prog, ref):
    """(scores dict, part mesh or None). A program that is missing or does not build scores
    ok=False with the reason; its CDs are then absent and its Seg counts 0 (see summary)."""
    if prog is None:
        return {"ok": False, "error": "no program"}, None
    try:
        part_mesh = mesh_of(prog)
    except (program.ProgramError, ValueError) as e:  # KernelError is a ProgramError
        return {"ok": False, "error": str(e)}, None
    accuracy, miou = segmentation(part_mesh, ref)
    row = {"ok": True, **shape_scores(part_mesh.mesh, ref.mesh),
           "cd_cadrecode": metrics.chamfer_cadrecode(part_mesh.mesh, ref.mesh, SEED),
           "seg_acc": accuracy, "seg_miou": miou, "parts": len(prog.parts)}
    return row, part_mesh
