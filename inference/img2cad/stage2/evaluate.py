"""Stage 2 benchmark with ground-truth structure: CD (paper convention, against the ground-truth
mesh), OCC (share of objects with a valid solid), #SCC and SymChamfer, plus sampling time.

Every object gets `samples` draws; the first returned program is scored (the sampler never
sees the ground truth beyond the structure); an object whose program does not mesh counts
against OCC, with the reason in its row. CD, #SCC and SymChamfer are means over the
objects that produced a solid, so they are always reported with OCC; the scores are the
benchmark's (benchmark/scoring.py), so they match `img2cad evaluate`'s img2cad-gt row.
"""

import json
import statistics
import time

import numpy as np

from freecad_img2cad import files, program, structure

from .. import scoring
from . import TEMPERATURE, examples
from .assembler import load_assembler


def run(root, category, weights=None, split="test", limit=0, samples=1, steps=32, guidance="on", seed=0,
        temperature=TEMPERATURE, styles="all"):
    """The report of `weights` on the `split` objects of `category` in a style selection
    (data.dataset.wanted_style), the first `limit` of them (0: all)."""
    from ..data import dataset

    examples.check_category(category)
    assembler = load_assembler(weights, category)
    records = [r for r in dataset.records(root, split) if r.category == category and dataset.wanted_style(r, styles)]
    if limit:
        records = records[:limit]
    if not records:
        raise dataset.DatasetError(root, "no %s objects of category %s%s" % (
            split, category, "" if styles == "all" else " in the %s styles" % styles))
    rows, seconds = [], []
    for r in records:
        struct = structure.structure_of(r.program())
        start = time.perf_counter()
        progs = assembler.sample(r.image(0), struct, n=samples, steps=steps, guidance=guidance == "on", seed=seed,
                                 temperature=temperature)
        seconds.append(time.perf_counter() - start)
        ref_mesh, _ = r.mesh()
        row = {"id": r.id, "symmetry": struct.symmetry, "ok": False, "seconds": round(seconds[-1], 3),
               "gt_sym_chamfer": scoring.sym_chamfer_lr(ref_mesh)}
        if not progs:
            row["error"] = "no valid sample"
        else:
            try:
                row.update(scoring.shape_scores(scoring.mesh_of(progs[0]).mesh, ref_mesh), ok=True)
            except (program.ProgramError, ValueError) as e:  # built, but OCCT could not mesh it
                row["error"] = str(e)
        rows.append(row)
    ok = [r for r in rows if r["ok"]]
    return {
        "category": category, "split": split, "styles": styles, "weights": assembler.meta["id"],
        "variant": assembler.model.config.variant, "image_encoder": assembler.model.config.image_encoder,
        "objects": len(rows), "samples": samples, "steps": steps, "guidance": guidance, "seed": seed,
        "temperature": temperature,
        "occ": len(ok) / len(rows),
        "cd": _mean(r["cd"] for r in ok), "scc": _mean(r["scc"] for r in ok),
        "sym_chamfer": _mean(r["sym_chamfer"] for r in ok),
        "gt_sym_chamfer": _mean(r["gt_sym_chamfer"] for r in rows),
        "median_seconds_per_object": statistics.median(seconds),
        "per_object": rows,
    }


def _mean(values):
    values = list(values)
    return float(np.mean(values)) if values else None


def format_report(report):
    def f(v, fmt="%.4f"):
        return "n/a" if v is None else fmt % v

    styles = "" if report["styles"] == "all" else " %s styles" % report["styles"]
    return ("%s %s%s (%s, guidance %s, temperature %g, %d objects, %d samples, %d steps): "
            "CD %s  OCC %.3f  #SCC %s  SymChamfer %s "
            "(ground truth %s)  median %.2f s/object" % (
                report["category"], report["split"], styles, report["variant"], report["guidance"],
                report["temperature"], report["objects"],
                report["samples"], report["steps"], f(report["cd"]), report["occ"], f(report["scc"], "%.2f"),
                f(report["sym_chamfer"]), f(report["gt_sym_chamfer"]), report["median_seconds_per_object"]))


def save_report(report, path):
    files.write_text(path, json.dumps(report, indent=1) + "\n")
