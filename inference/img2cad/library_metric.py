"""A distance for the retrieval library learned from shapes: the frozen encoder's cosine
similarity ranks library programs by how their frontal renders look, and the same chair seen
from its side or in a room looks far from its own frontal render. A linear map A is learned so
that ||A (q - c)||² ranks the library's programs as their Chamfer distance to the photographed
object does, for photos from any side.

Training pairs come from objects the library does not hold (another generated dataset, held-out
styles left out), every view each has (frontal, arbitrary, cluttered), each against CANDIDATES
library programs: the nearest by cosine for each of its views, and random others. The target is
the Chamfer distance of the two objects' surface points (unit radius, POINTS of them); the loss
is the cross-entropy between the softmax of the learned scores and the softmax of -CD / TAU
(listwise). A starts as the identity's first RANK rows, so an untrained metric ranks as the
cosine does; a small penalty keeps A A^T near the identity. `img2cad library metric` learns it
and stores it in the library file with what it measured on its validation objects.
"""

import numpy as np

from . import metrics
from .data import dataset

CANDIDATES = 96
NEAREST_PER_VIEW = 32
POINTS = 512
RANK = 64
TAU = 0.02
SCORE_SCALE = 0.05
ORTHO_PENALTY = 1e-3
VAL_FRACTION = 0.3


def surface(record):
    """POINTS of a record's surface points, centred at unit radius (the Chamfer convention of metrics)."""
    points = record.points()
    if points is None:
        raise ValueError("%s has no surface points (points.npz)" % record.id)
    pts = points["points"]
    pick = np.random.default_rng(1).choice(len(pts), min(POINTS, len(pts)), replace=False)
    return metrics.unit_radius(pts[pick].astype(np.float64))


def collect(lib, library_records, queries, encoder, seed=0, progress=None):
    """Training pairs: for each query record, its views' embeddings in the library's space and
    the Chamfer distance to CANDIDATES library programs. Returns a dict of arrays: z (M, D) one row
    per view, owner (M,) its query's index, view (M,) its view's number, candidates (Q, K)
    library indices, cd (Q, K)."""
    from .library import framed

    by_id = {r.id: r for r in library_records}
    missing = [i for i in lib.ids if i not in by_id]
    if missing:
        raise ValueError("the library's program %s is not in the --library-data datasets (%d missing)"
                         % (missing[0], len(missing)))
    held = set(lib.ids)
    queries = [r for r in queries if r.category == lib.category and not dataset.is_heldout(r)
               and r.images and r.id not in held]
    if not queries:
        raise ValueError("no %s query objects outside the library and the held-out styles" % lib.category)
    clouds = {}
    rng = np.random.default_rng(seed)
    z, owner, view, candidates, cd = [], [], [], [], []
    library_embeddings = lib.embeddings.astype(np.float32)
    for q, record in enumerate(queries):
        views = lib.project(encoder.embed([framed(record, v) for v in range(len(record.images))]))
        similarity = library_embeddings @ views.T
        chosen = list(dict.fromkeys(int(j) for v in range(len(views))
                                    for j in np.argsort(-similarity[:, v], kind="stable")[:NEAREST_PER_VIEW]))
        taken = set(chosen)
        chosen += [int(j) for j in rng.permutation(len(lib)) if int(j) not in taken][:CANDIDATES - len(chosen)]
        target = surface(record)
        for j in chosen:
            if j not in clouds:
                clouds[j] = surface(by_id[lib.ids[j]])
        z.extend(views)
        owner.extend([q] * len(views))
        view.extend(range(len(views)))
        candidates.append(chosen[:CANDIDATES])
        cd.append([metrics.chamfer_points(target, clouds[j]) for j in chosen[:CANDIDATES]])
        if progress:
            progress(q + 1, len(queries))
    return {"z": np.asarray(z, np.float32), "owner": np.asarray(owner, np.int64), "view": np.asarray(view, np.int64),
            "candidates": np.asarray(candidates, np.int64), "cd": np.asarray(cd, np.float32)}


def learn(pairs, library_embeddings, steps=1500, seed=0, rank=RANK, tau=TAU, batch=64, lr=3e-3):
    """(A (rank, D) float32, report): the metric from `collect`'s pairs, its queries split into
    train and validation objects (VAL_FRACTION); the report has the validation objects' mean
    Chamfer distance of the first-ranked candidate by cosine and by the metric, per view."""
    import torch

    generator = torch.Generator().manual_seed(seed)
    z, owner = torch.from_numpy(pairs["z"]), torch.from_numpy(pairs["owner"])
    cand, cd = torch.from_numpy(pairs["candidates"]), torch.from_numpy(pairs["cd"])
    lib = torch.from_numpy(np.asarray(library_embeddings, np.float32))
    n_queries = len(cand)
    order = torch.randperm(n_queries, generator=generator)
    is_val = torch.zeros(n_queries, dtype=torch.bool)
    is_val[order[:max(1, int(round(n_queries * VAL_FRACTION)))]] = True
    train_rows = torch.nonzero(~is_val[owner]).flatten()
    if len(train_rows) == 0:
        raise ValueError("too few query objects to learn a metric (%d)" % n_queries)
    dims = lib.shape[1]
    a = torch.nn.Parameter(torch.eye(dims)[:min(rank, dims)].clone())
    optimiser = torch.optim.Adam([a], lr=lr)
    eye = torch.eye(a.shape[0])
    for _ in range(steps):
        rows = train_rows[torch.randint(len(train_rows), (batch,), generator=generator)]
        queries = owner[rows]
        scores = _scores(a, z[rows], lib[cand[queries]]) / SCORE_SCALE
        target = torch.softmax(-cd[queries] / tau, -1)
        loss = -(target * torch.log_softmax(scores, -1)).sum(-1).mean() + ORTHO_PENALTY * ((a @ a.T - eye) ** 2).sum()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        report = _validation(a, z, owner, torch.from_numpy(pairs["view"]), cand, cd, lib, is_val)
    return a.detach().numpy().astype(np.float32), report


def _scores(a, queries, candidates):
    """-||A (c - q)||² of (B, D) queries against their (B, K, D) candidates."""
    return -(((candidates - queries[:, None]) @ a.T) ** 2).sum(-1)


def _validation(a, z, owner, view, cand, cd, lib, is_val):
    import torch

    report = {"val_objects": int(is_val.sum()), "views": {}}
    for v in sorted(set(view[is_val[owner]].tolist())):
        rows = torch.nonzero(is_val[owner] & (view == v)).flatten()
        queries = owner[rows]
        candidates, distances = lib[cand[queries]], cd[queries]
        cosine = (candidates * z[rows][:, None]).sum(-1)
        learned = _scores(a, z[rows], candidates)
        report["views"][str(v)] = {
            "objects": int(len(rows)),
            "cd_first_by_cosine": round(float(distances.gather(1, cosine.argmax(1, keepdim=True)).mean()), 4),
            "cd_first_by_metric": round(float(distances.gather(1, learned.argmax(1, keepdim=True)).mean()), 4),
            "cd_best_candidate": round(float(distances.min(1).values.mean()), 4)}
    return report
