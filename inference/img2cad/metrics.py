"""Shape metrics in the paper's conventions (see docs/program-format.md and the benchmark issue).

- `chamfer_paper`: 2048 surface points per mesh, each cloud centred on its centroid and
  scaled to unit max radius independently, Euclidean nearest-neighbour distances averaged
  in each direction and the two directions summed (Img2CAD's CD).
- `chamfer_cadrecode`: 8192 points, both meshes normalised into the unit cube by the
  reference's box, squared distances, both directions summed, x1000 (CAD-Recode's CD).
- `sym_chamfer`: CD between a shape and its mirror across a plane (0 for a symmetric shape).
- `connected_components`: #SCC, the number of pieces when vertices closer than 0.05
  (in the unit-radius frame) are linked.
- `segmentation_scores`: point accuracy and mean part IoU after nearest-neighbour label transfer.
"""

import numpy as np
from scipy.spatial import cKDTree

PAPER_POINTS = 2048
CADRECODE_POINTS = 8192
SCC_THRESHOLD = 0.05


def sample_surface(mesh, n, seed=0):
    """n points on the surface, area-weighted, deterministic for a seed; also the face ids."""
    import trimesh

    points, faces = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points, dtype=np.float64), np.asarray(faces)


def unit_radius(points):
    """Centre on the centroid and scale so the farthest point is at distance 1."""
    centred = points - points.mean(axis=0)
    radius = np.linalg.norm(centred, axis=1).max()
    return centred / radius if radius > 0 else centred


def _mean_nn(a, b, squared=False):
    d, _ = cKDTree(b).query(a, workers=-1)
    return float(np.mean(d * d if squared else d))


def chamfer_points(a, b, squared=False):
    """Both directions summed: mean over a of d(a, b) + mean over b of d(b, a)."""
    return _mean_nn(a, b, squared) + _mean_nn(b, a, squared)


def chamfer_paper(pred_mesh, ref_mesh, seed=0):
    a = unit_radius(sample_surface(pred_mesh, PAPER_POINTS, seed)[0])
    b = unit_radius(sample_surface(ref_mesh, PAPER_POINTS, seed + 1)[0])
    return chamfer_points(a, b)


def chamfer_cadrecode(pred_mesh, ref_mesh, seed=0):
    lo, hi = ref_mesh.bounds
    scale = float(np.max(hi - lo))
    a = (sample_surface(pred_mesh, CADRECODE_POINTS, seed)[0] - lo) / scale
    b = (sample_surface(ref_mesh, CADRECODE_POINTS, seed + 1)[0] - lo) / scale
    return 1000.0 * chamfer_points(a, b, squared=True)


def mirror(points, origin, normal):
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    d = (points - np.asarray(origin, dtype=np.float64)) @ n
    return points - 2.0 * d[:, None] * n[None, :]


def sym_chamfer(mesh, origin=(0.0, 0.0, 0.0), normal=(1.0, 0.0, 0.0), seed=0):
    """CD (paper convention) between a shape and its mirror image across a plane."""
    pts = sample_surface(mesh, PAPER_POINTS, seed)[0]
    centre = pts.mean(axis=0)
    radius = np.linalg.norm(pts - centre, axis=1).max()
    a = (pts - centre) / radius
    b = (mirror(pts, origin, normal) - centre) / radius
    return chamfer_points(a, b)


def connected_components(mesh, threshold=SCC_THRESHOLD):
    """#SCC: pieces of the mesh when vertices closer than `threshold` (unit-radius frame) join."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as graph_components

    verts = unit_radius(np.asarray(mesh.vertices, dtype=np.float64))
    faces = np.asarray(mesh.faces, dtype=np.int64)
    near = cKDTree(verts).query_pairs(threshold, output_type="ndarray").reshape(-1, 2)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], near])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(verts),) * 2)
    return int(graph_components(graph, directed=False)[0])


def segmentation_scores(ref_points, ref_labels, pred_points, pred_labels, n_labels):
    """(accuracy, mean IoU) of predicted part labels against reference labels.

    Reference labels are carried to the predicted points by nearest neighbour (both clouds
    in the same frame). IoU is averaged over the labels present in either; a label absent
    from both counts as 1, as in the paper's per-shape mIoU.
    """
    _, idx = cKDTree(ref_points).query(pred_points, workers=-1)
    truth = np.asarray(ref_labels)[idx]
    pred = np.asarray(pred_labels)
    accuracy = float(np.mean(truth == pred))
    ious = []
    for k in range(n_labels):
        t, p = truth == k, pred == k
        union = np.logical_or(t, p).sum()
        ious.append(1.0 if union == 0 else float(np.logical_and(t, p).sum() / union))
    return accuracy, float(np.mean(ious))
