"""Every method on every test object: per object a plain dict of scores (see scoring), in the
order of the records, the same for any number of worker processes (each object's sampling
is seeded by the plan alone)."""

import contextlib
import logging
import sys

from freecad_img2cad import program, structure

from .. import metrics, scoring
from ..data import dataset
from . import methods

VIEW_KINDS = ("frontal", "arbitrary")
CLUTTERED = ("room", "clutter")  # backgrounds of the photo-like cluttered views (data.photo.BACKGROUNDS)


def _view_kind(record, view):
    """frontal or arbitrary, as the renderer recorded it (view 0 is the frontal one when nothing is)."""
    camera = record.camera(view) or {}
    kind = camera.get("view", VIEW_KINDS[min(view, 1)])
    if kind not in VIEW_KINDS:
        raise ValueError("%s: view %d has an unknown kind %r" % (record.id, view, kind))
    return kind


@contextlib.contextmanager
def _quiet_assembler():
    """Dropped samples are recorded in each row's note; their log lines would break the progress bar."""
    log = logging.getLogger("img2cad.stage2.assembler")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def run_object(record, models):
    with _quiet_assembler():
        return _run_object(record, models)


def _run_object(record, models):
    plan = models.plan
    truth = structure.structure_of(record.program())
    ref = scoring.reference(record)
    out = {"id": record.id, "category": record.category, "style": record.style, "heldout": dataset.is_heldout(record),
           "gt_parts": len(truth.parts),
           "gt_symmetry": truth.symmetry, "gt_sym_chamfer": scoring.sym_chamfer_lr(ref.mesh), "rows": {},
           "programs": {}}
    predictor = methods.Predictor(record, truth, models)
    img2cad_meshes = {}
    for method in plan.methods:
        if not methods.available(method, record.category, plan):
            continue
        for view in methods.views_of(method, plan, len(record.images)):
            programs, struct, seconds, predicted, note = predictor.predict(method, view)
            prog, row, part_mesh, unbuilt = _first_that_builds(programs, ref)
            if unbuilt:
                struct = structure.structure_of(prog)  # a later candidate built: score its structure
                note = "; ".join(filter(None, [note, "%d candidate(s) ranked before it did not build" % unbuilt]))
            row["seconds"] = round(seconds, 4)
            meta = prog.metadata if prog is not None else {}
            if "iou" in meta.get("fit", {}):
                row["fit_iou"] = meta["fit"]["iou"]
            if "source" in meta.get("candidate", {}):
                row["source"] = meta["candidate"]["source"]
            if predicted:
                row["structure_exact"] = struct == truth  # no structure (nothing built) is never right
                row["part_count"] = struct is not None and len(struct.parts) == len(truth.parts)
            if note:
                row["note"] = note
            out["rows"].setdefault(method, {})[_view_kind(record, view)] = row
            if record.look(view).get("background") in CLUTTERED:  # also counted among the cluttered views
                out["rows"][method].setdefault("cluttered", dict(row, view=view))
            if method == "img2cad" and part_mesh is not None:
                img2cad_meshes[view] = part_mesh.mesh
            if record.id in plan.keep_programs and view == 0 and prog is not None:
                out["programs"][method] = program.to_dict(prog)
    if len(img2cad_meshes) == 2:
        out["view_cd"] = metrics.chamfer_paper(img2cad_meshes[0], img2cad_meshes[1], scoring.SEED)
    return out


def _first_that_builds(programs, ref):
    """(program, scores, part mesh, how many before it did not build): the first of `programs`
    that builds, else the first's failure (no program: scored as such)."""
    first = None
    for k, prog in enumerate(programs):
        row, part_mesh = scoring.score(prog, ref)
        if row["ok"]:
            return prog, row, part_mesh, k
        first = first or (prog, row, part_mesh, 0)
    return first or (None,) + scoring.score(None, ref) + (0,)


_MODELS = None


def _start_worker(plan):
    global _MODELS
    _MODELS = methods.Models(plan)


def _work(record):
    return run_object(record, _MODELS)


def run(records, plan, workers=1, progress=True):
    """Per-object results in record order; a progress bar on stderr."""
    from tqdm import tqdm

    bar = tqdm(total=len(records), desc="evaluate", unit="object", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)
    out = []
    try:
        if workers <= 1:
            models = methods.Models(plan)
            for record in records:
                out.append(run_object(record, models))
                bar.update()
        else:
            import multiprocessing

            with multiprocessing.get_context("spawn").Pool(workers, _start_worker, (plan,)) as pool:
                for result in pool.imap(_work, records):
                    out.append(result)
                    bar.update()
    finally:
        bar.close()
    return out
